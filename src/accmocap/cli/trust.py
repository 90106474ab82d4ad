"""``accmocap experiment trust``: the trust benchmark of issue 11 (``accmocap.experiments.trust``)."""

from __future__ import annotations

from pathlib import Path

import click

from .experiment import experiment


@experiment.command("trust", short_help="can the default be trusted: a faulty simulated family and real chains")
@click.option("--cases", type=click.IntRange(min=1), default=300, show_default=True,
              help="simulated cases (classes cycle: static-jumps, slow, fast, singular)")
@click.option("--seed", type=int, default=0, show_default=True, help="seed of the family (case i is the same for any --cases)")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=10.0, show_default=True,
              help="length of each simulated recording, s")
@click.option("--rate", type=click.FloatRange(min=0, min_open=True), default=100.0, show_default=True,
              help="sampling rate of the simulated recordings, Hz")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True, help="processes")
@click.option("--real/--no-real", default=True, show_default=True,
              help="also score the real recordings of ../shared/data (RepoIMU, DIODEM, OpenAXES, BROAD)")
@click.option("--data", "data_dir", type=click.Path(file_okay=False), default=None,
              help="real-data folder (default ../shared/data beside the repository)")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="write trust.json, trust_cases.csv (one row per case and method) and trust_real.csv here")
def trust_cmd(cases, seed, duration, rate, workers, real, data_dir, out_dir):
    """Per class of a randomised family with sensor faults, every method's worst-DOF RMSE, coverage
    of +-1.96 sd and resets; the same on the real recordings; and the verdicts of issue 11."""
    from ..experiments.trust import run_trust
    done = [0]

    def progress():
        done[0] += 1
        if done[0] % 25 == 0 or done[0] == cases:
            click.echo(f"  {done[0]}/{cases} cases", err=True)
    run_trust(Path(out_dir) if out_dir else None, cases=cases, seed=seed, duration_s=duration, rate_hz=rate,
              workers=workers, real=real, data_root=Path(data_dir) if data_dir else None, echo=click.echo,
              progress=progress)
