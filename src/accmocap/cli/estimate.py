"""Commands of the model-based estimation stage: ``experiment methods`` and ``convert-motion``."""

from __future__ import annotations

from pathlib import Path

import click

from . import cli
from .experiment import experiment


@experiment.command("methods")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="output folder")
@click.option("--duration", type=float, default=10.0, show_default=True,
              help="cap on each motion's length, s (0: each motion's full length)")
@click.option("--rate", type=float, default=100.0, show_default=True, help="sampling rate, Hz")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--data", "data_dir", type=click.Path(file_okay=False), default=None,
              help="real-data folder with cmu_bvh/ and opensim_opensense/ (default: $ACCMOCAP_DATA or ../shared/data)")
@click.option("--condition", "conditions", multiple=True, type=click.Choice(["noise", "realistic"]),
              help="sensor conditions to run (default: both)")
@click.option("--method", "methods", multiple=True, help="methods to run (default: every registered one)")
@click.option("--gyro", is_flag=True, default=False,
              help="every unit also carries a gyroscope (noise only, or a consumer MEMS gyroscope under 'realistic')")
def methods_cmd(out_dir, duration, rate, seed, data_dir, conditions, methods, gyro):
    """Joint-angle RMSE per capture method on the seed's motions and on real human arm motion.

    Writes OUT/methods.csv (one row per DOF), OUT/methods.json and OUT/methods.md.
    """
    from ..experiments.methods_table import format_markdown, run_methods_table, write_outputs
    dur = None if not duration else duration
    rows = run_methods_table(duration_s=dur, rate_hz=rate, seed=seed, data_dir=data_dir,
                             conditions=list(conditions) or None, methods=list(methods) or None, echo=click.echo,
                             gyro=gyro)
    paths = write_outputs(rows, Path(out_dir), {"duration_s": dur, "rate_hz": rate, "seed": seed, "gyro": gyro})
    click.echo("")
    click.echo(format_markdown(rows))
    for k, p in paths.items():
        click.echo(f"  {k:9s} {p}")


@cli.command("convert-motion")
@click.argument("source")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="angles CSV to write")
@click.option("--side", type=click.Choice(["right", "left"]), default="right", show_default=True)
@click.option("--rate", type=float, default=100.0, show_default=True, help="rate of the written table, Hz")
@click.option("--lowpass-hz", type=float, default=6.0, show_default=True,
              help="zero-phase low-pass of the angles before the spline, Hz (0: none)")
@click.option("--data", "data_dir", type=click.Path(file_okay=False), default=None,
              help="real-data folder for named motions (cmu:131_01, opensense:running, opensim:arm26)")
def convert_motion(source, out_path, side, rate, lowpass_hz, data_dir):
    """Map a person's arm motion (SOURCE: a .bvh/.mot file or a name) onto the arm preset.

    Writes an angles CSV (degrees) for `accmocap simulate arm --motion OUT`.
    """
    import numpy as np

    from ..humanmotion import ARM_DOFS, human_motion
    from ..io.tables import AnglesTable, write_angles_csv
    motion = human_motion(source, side=side, lowpass_hz=lowpass_hz or None, data_dir=data_dir)
    t = np.arange(int(np.floor(motion.default_duration_s * rate)) + 1) / rate
    q, _, _ = motion.evaluate(t)
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    write_angles_csv(out_path, AnglesTable(t, q, list(ARM_DOFS)))
    click.echo(f"wrote {len(t)} frames ({t[-1]:.2f} s at {rate:g} Hz) of the {side} arm of {source} to {out_path}")
