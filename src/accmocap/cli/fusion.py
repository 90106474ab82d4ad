"""``accmocap experiment table1``: the seed's Table 1 (fusion of two units, section III)."""

from __future__ import annotations

import click

from .experiment import experiment


@experiment.command("table1")
@click.option("--out", "out_dir", default="accmocap-table1", show_default=True, type=click.Path(file_okay=False),
              help="output folder for table1.csv and table1.json")
@click.option("--samples", type=click.IntRange(min=10), default=1000, show_default=True,
              help="static samples per pose (the paper: 1000; use 100000 to resolve 1 %% differences)")
@click.option("--seed", type=int, default=0, show_default=True, help="random seed of the simulated noise")
def table1(out_dir, samples, seed):
    """Seed Table 1: variance of alpha and beta for unit A, unit B, fused, and the bound 1/(1/vA+1/vB),
    at poses [0,0], [20,0], [50,0] deg of the link2dof preset, with the paper's numbers beside."""
    from ..experiments.table1 import format_table1, run_table1, write_table1
    result = run_table1(samples=samples, seed=seed)
    click.echo(format_table1(result))
    for kind, path in write_table1(result, out_dir).items():
        click.echo(f"wrote {path}")
