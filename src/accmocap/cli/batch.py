"""``accmocap batch`` (many recordings on a Dask cluster) and ``accmocap simulate-study``."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import click

from ..simulate import ErrorModel
from . import cli
from ._method_options import method_option_flags, settings_from


@cli.command()
@click.argument("input_path", metavar="INPUT", type=click.Path())
@click.option("--model", default=None, help="preset or TOML file, for rows/recordings without their own model")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="output folder")
@click.option("--calibration", "calibrations", multiple=True, type=click.Path(),
              help="calibration file(s) for recordings without their own; repeat to combine")
@click.option("--method", default="auto", show_default=True, help="capture method for rows without their own")
@click.option("--workers", type=click.IntRange(min=1), default=None, help="local cluster size (default: one worker per core)")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="use the existing Dask cluster at ADDRESS (tcp://HOST:PORT) instead of a local one")
@click.option("--progress/--no-progress", default=None, help="progress bar (default: when stderr is a terminal)")
@method_option_flags
@click.pass_context
def batch(ctx, input_path, model, out_dir, calibrations, method, workers, scheduler, progress, **options):
    """Capture every recording in INPUT (a folder or a manifest CSV) on a Dask cluster.

    Each recording gets OUT/<name>/angles.csv and summary.json, as `capture` writes them; the whole
    set gets OUT/batch_summary.csv and .parquet.  A failing recording is reported there and the others
    go on; run again to redo only what is missing or failed.  Exit status: 0 all ok, 1 some failed,
    2 bad usage or input.
    """
    from ..batch import discover_jobs, run_batch
    from ..model.load import load_model
    if scheduler and workers is not None:
        raise click.UsageError("--workers sizes a local cluster; with --scheduler the cluster's own workers are used "
                            "(leave one of them out)")
    if model is not None:
        load_model(model)   # a bad --model is bad usage (exit 2), not a failure of every row
    settings = settings_from(options)
    jobs, notes = discover_jobs(input_path, model=model, calibrations=calibrations, method=method, exclude=out_dir)
    # every job records the method options in its summary.json, as `capture` does (same bytes)
    jobs = [dataclasses.replace(j, settings=settings) for j in jobs]
    for note in notes:
        click.echo(f"note: {note}", err=True)
    from .._optional import require
    require("distributed", "dask[distributed]", "batch", "accmocap batch")
    require("pyarrow", "pyarrow", "batch", "the batch summary's Parquet file")
    click.echo(f"{len(jobs)} recording{'s' if len(jobs) != 1 else ''} from {input_path}")
    res = run_batch(jobs, out_dir, workers=workers, scheduler=scheduler, progress=progress,
                    echo=lambda s: click.echo(s))
    ok = len(res.rows) - res.n_failed
    click.echo(f"{ok} ok ({res.n_reused} already complete, reused), {res.n_failed} failed; "
               f"summary: {res.paths['csv']} and {res.paths['parquet'].name}")
    for r in res.rows:
        if r["status"] != "ok":
            click.echo(f"  failed {r['name']}: {r['error']}", err=True)
    ctx.exit(0 if res.ok else 1)


def _error_options(f):
    """One ``--<size>`` option per ErrorModel field (as `simulate` has), default: REALISTIC."""
    for fld in reversed(dataclasses.fields(ErrorModel)):
        f = click.option(f"--{fld.name.replace('_', '-')}", fld.name, type=type(fld.default), default=None,
                         help=f"sensor error size {fld.name} (default {fld.default})")(f)
    return f


@cli.command("simulate-study")
@click.option("--model", required=True, help="preset or TOML file")
@click.option("--n", "n", type=int, required=True, help="number of recordings")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="output folder")
@click.option("--duration", type=float, default=None, help="seconds per recording (default: the motion's own)")
@click.option("--rate", type=float, default=100.0, show_default=True, help="sampling rate, Hz")
@click.option("--seed", type=int, default=0, show_default=True, help="study seed (recording i uses [seed, i])")
@click.option("--motion", "motions", multiple=True, default=("swing",), show_default=True,
              help="built-in motion or angles CSV; repeat to cycle through several")
@click.option("--ideal", is_flag=True, help="turn every sensor error source off")
@_error_options
def simulate_study_cmd(model, n, out_dir, duration, rate, seed, motions, ideal, **sizes):
    """Simulate N recordings with truth (varied motions, error draws and noise) and a manifest.

    Feed the manifest to `accmocap batch OUT/manifest.csv --out RESULTS` to measure a whole pipeline.
    """
    from tqdm import tqdm
    from ..batch import simulate_study
    em = ErrorModel.from_options(ideal, **sizes)
    with tqdm(total=n, unit="rec", desc="simulate", file=sys.stderr, disable=not sys.stderr.isatty()) as bar:
        manifest = simulate_study(model, n, out_dir, motions=tuple(motions), duration_s=duration, rate_hz=rate,
                                  seed=seed, errors=em, progress=bar.update)
    click.echo(f"simulated {n} recordings of '{model}' ({', '.join(motions)}) into {Path(out_dir)}")
    click.echo(f"manifest: {manifest}")
