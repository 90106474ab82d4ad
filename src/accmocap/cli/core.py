"""Core commands: simulate, capture, demo."""

from __future__ import annotations

from pathlib import Path

import click

from .. import ErrorModel, load_model, make_motion, simulate as run_simulation
from ..capture import capture_files
from ._method_options import method_option_flags, settings_from
from ..report.metrics import format_summary
from . import cli
from ._progress import progress_bar


def _model(spec):
    return load_model(spec)


@cli.command()
@click.argument("model")
@click.option("--motion", default="swing", show_default=True,
              help="built-in motion (static, static:A,B.., swing, pendulum, table1, arm-swing) or an angles CSV")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="output folder")
@click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=None,
              help="seconds (default: the motion's own length)")
@click.option("--rate", type=click.FloatRange(min=0, min_open=True), default=100.0, show_default=True,
              help="sampling rate, Hz")
@click.option("--seed", type=int, default=0, show_default=True, help="random seed for every error source")
@click.option("--ideal", is_flag=True, help="turn every error source off")
@click.option("--noise-mg", type=float, default=None, help="white noise per axis, mg (default 5)")
@click.option("--bias-mg", type=float, default=None, help="bias up to +-this, mg (default 20)")
@click.option("--scale-pct", type=float, default=None, help="scale error up to +-this, %% (default 2)")
@click.option("--misalign-deg", type=float, default=None, help="axis misalignment angles up to +-this, deg (default 1)")
@click.option("--attach-deg", type=float, default=None, help="mounting rotation R_attach up to +-this per axis, deg (default 0)")
@click.option("--position-error-mm", type=float, default=None, help="error of the assumed unit positions, mm (default 0)")
@click.option("--range-g", type=float, default=None, help="measurement range, +-g; 0 = none (default 5)")
@click.option("--adc-bits", type=int, default=None, help="ADC bits over the range (needs a range); 0 = none (default 12)")
@click.option("--time-offset-ms", type=float, default=None, help="time offset between units up to +-this, ms (default 0)")
@click.option("--gyro", is_flag=True, help="units also carry gyroscopes: write <unit>_gx,_gy,_gz (rad/s)")
@click.option("--gyro-units", default=None, help="with --gyro: only these units (comma-separated) carry one")
@click.option("--gyro-noise-dps", type=float, default=None, help="gyroscope white noise per sample, deg/s (default 0.1)")
@click.option("--gyro-bias-dps", type=float, default=None, help="gyroscope bias up to +-this, deg/s (default 1)")
@click.option("--gyro-bias-rw", type=float, default=None,
              help="gyroscope bias random walk, deg/s/sqrt(s) (default 0.005)")
@click.option("--gyro-range-dps", type=float, default=None, help="gyroscope range, +-deg/s; 0 = none (default 2000)")
def simulate(model, motion, out_dir, duration, rate, seed, ideal, gyro, gyro_units, gyro_noise_dps, gyro_bias_dps,
             gyro_bias_rw, gyro_range_dps, **sizes):
    """Simulate what the units of MODEL record during a motion; writes recording.csv, truth.csv, errors.json."""
    m = _model(model)
    mot = make_motion(motion, m)
    em = ErrorModel.from_options(ideal, **sizes)
    gm = None
    if gyro:
        from ..simulate.gyro import GyroErrorModel
        gm = GyroErrorModel.from_options(ideal, noise_dps=gyro_noise_dps, bias_dps=gyro_bias_dps,
                                         bias_rw_dps_per_sqrt_s=gyro_bias_rw, range_dps=gyro_range_dps)
    elif gyro_units is not None:
        raise click.UsageError("--gyro-units needs --gyro")
    units = None if gyro_units is None else [u.strip() for u in gyro_units.split(",") if u.strip()]
    sim = run_simulation(m, mot, duration_s=duration, rate_hz=rate, errors=em, seed=seed, gyro=gm, gyro_units=units)
    paths = sim.write(out_dir)
    click.echo(f"simulated {len(sim.recording)} frames of '{m.name}' doing '{motion}' at {rate:g} Hz "
               f"({'ideal units' if ideal else 'with sensor errors, seed ' + str(seed)})")
    for k, p in paths.items():
        click.echo(f"  {k:10s} {p}")


@cli.command()
@click.argument("model")
@click.argument("recording", type=click.Path())
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="output folder")
@click.option("--method", default="auto", show_default=True, help="capture method (auto picks the best the units allow)")
@click.option("--calibration", "calibrations", multiple=True, type=click.Path(),
              help="calibration file(s); repeat to combine (intrinsics from a bench, mounting from the body)")
@click.option("--truth", type=click.Path(), default=None, help="true angles CSV: also report RMSE per DOF")
@click.option("--range-g", type=click.FloatRange(min=0, min_open=True), default=None,
              help="the units' range, +-g: readings at the range count as saturated and are left out")
@click.option("--fusion", type=click.Choice(["measurement", "information"]), default=None,
              help="how the gravity method fuses a segment's units: combine readings, then solve (measurement, "
                   "the default) or solve each unit and combine angles (information, seed eq. 18-19)")
@method_option_flags
def capture(model, recording, out_dir, method, calibrations, truth, range_g, fusion, **options):
    """Estimate joint angles of MODEL from RECORDING; writes OUT/angles.csv, OUT/summary.json and
    OUT/noise.json (the measurement noise used: pass it to `stream --noise` for the same angles)."""
    settings = settings_from(options)
    m = _model(model)
    with progress_bar() as bar:
        done = capture_files(m, recording, out_dir, method=method, calibrations=calibrations, truth=truth,
                             range_g=range_g, method_options={"fusion": fusion} if fusion else None,
                             progress=bar.update, settings=settings)
    click.echo(format_summary(done.summary, m))
    if settings.dtype == "float32":
        click.echo("  float32: readings taken and angles and sd given as float32 (docs/fusion.md, \"float32\")")
    click.echo(f"wrote {done.paths['angles']}")
    if "noise" in done.paths:
        click.echo(f"wrote {done.paths['noise']} (the noise used; `accmocap stream ... --noise {done.paths['noise']}` "
                   "uses the same)")


@cli.command()
@click.option("--out", "out_dir", default="accmocap-demo", show_default=True, type=click.Path(file_okay=False))
@click.option("--seed", type=int, default=0, show_default=True)
def demo(out_dir, seed):
    """Run the whole pipeline on the arm swing of the seed (Fig 12) and write a report.

    Units with realistic errors are calibrated on a bench fixture and on the body, the arm swing is
    simulated and captured with every applicable method, and OUT gets index.html, metrics.json, plots.
    """
    from ..experiments.demo import run_demo
    run_demo(Path(out_dir), seed=seed, echo=click.echo)
