"""``accmocap inspect MODEL`` (the separation's error analysis, seed eq. 33-37) and the experiments
``fig10``, ``fig12`` and ``broad``."""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from ..model.load import load_model
from . import cli
from .experiment import experiment


@cli.command()
@click.argument("model")
@click.option("--mode", type=click.Choice(["dual", "rigid"]), default="dual", show_default=True,
              help="dual: one pair per segment (seed eq. 29-32); rigid: every unit of a segment")
@click.option("--noise-mg", type=float, default=5.0, show_default=True, help="unit noise per axis, mg")
@click.option("--rate-dps", type=float, default=180.0, show_default=True,
              help="typical angular rate, deg/s, for the cost of offsets and length errors")
@click.option("--accel-dps2", type=float, default=720.0, show_default=True, help="typical angular acceleration, deg/s^2")
@click.option("--length-error-mm", type=float, default=1.0, show_default=True, help="assumed-position error to price, mm")
@click.option("--json", "as_json", is_flag=True, help="print the report as JSON")
def inspect(model, mode, noise_mg, rate_dps, accel_dps2, length_error_mm, as_json):
    """Per segment of MODEL: units, pairing, k, noise amplification, collinearity offset and what it
    costs, and the bias of a length error (seed eq. 33-37)."""
    from ..separate import format_report, separation_report
    m = load_model(model)
    rep = separation_report(m, mode=mode, noise_g=noise_mg / 1000.0, rate_radps=np.radians(rate_dps),
                            accel_radps2=np.radians(accel_dps2), length_error_mm=length_error_mm)
    from ..capture.methods import METHODS
    rep["methods"] = {n: bool(applies(m)) for n, (_f, _d, applies, _r) in METHODS.items()}
    from ..capture.options import model_method_defaults
    rep["method_option_defaults"] = model_method_defaults()
    if as_json:
        click.echo(json.dumps(rep, indent=2))
        return
    click.echo(format_report(rep))
    click.echo("capture methods that apply: " + ", ".join(n for n, ok in rep["methods"].items() if ok))
    d = rep["method_option_defaults"]
    click.echo("method options of capture, stream and batch (defaults):")
    click.echo(f"  --noise-mg {d['noise_mg']:g}   measurement noise per axis, mg (capture/batch estimate it from "
               "static stretches when neither it nor --noise FILE is given)")
    click.echo(f"  --process-noise {d['process_noise_rad2ps5']:g}   model method: white-jerk PSD per DOF, rad^2/s^5")
    click.echo(f"  --moving-root   model method: {'on' if d['moving_root'] else 'off'} by default")
    click.echo(f"  --mounting-sd {d['mounting_sd_deg']:g}   gravity, hybrid, dual and rigid: sd of each unit's residual "
               "mounting error in the reported sd, deg")
    click.echo(f"  --root-prior {d['root_prior']}   model method, with --moving-root: the root's acceleration prior "
               "(random-walk or centred)")
    click.echo(f"  --translation-tau {d['translation_tau_s']:g}   model method, free root: leak of the translation's "
               "double integration, s")
    click.echo(f"  --translation-sd {d['translation_sd_m']:g}   model method, free root: how far the root strays from "
               "its centre, m")
    click.echo(f"  --smooth   model, hybrid and imu methods, capture/batch only: {'on' if d['smooth'] else 'off'} by default")
    click.echo(f"  --dtype {d['dtype']}   gravity method: precision of the readings taken and of the angles and sd "
               "given (float32: rounded once each way, float64 arithmetic between; docs/fusion.md)")


def _simulated_experiment(name: str, short_help: str, duration_s: float):
    """``experiment NAME`` with the options every simulated figure takes: --out (default
    ``accmocap-NAME``), --seed, --noise-mg and --duration (default ``duration_s``)."""
    def decorate(fn):
        for option in reversed([
                click.option("--out", "out_dir", default=f"accmocap-{name}", show_default=True,
                             type=click.Path(file_okay=False)),
                click.option("--seed", type=int, default=0, show_default=True),
                click.option("--noise-mg", type=float, default=5.0, show_default=True, help="white noise per axis, mg"),
                click.option("--duration", type=float, default=duration_s, show_default=True, help="seconds")]):
            fn = option(fn)
        return experiment.command(name, short_help=short_help)(fn)
    return decorate


@_simulated_experiment("fig10", "pendulum (seed Fig. 8/10): single-unit angles vs dual separation", 5.0)
def fig10(out_dir, seed, noise_mg, duration):
    """Seed Fig. 8/10: pendulum; raw single-unit angles against the dual-unit separation (eq. 32)."""
    from ..experiments.fig10 import run_fig10
    run_fig10(Path(out_dir), seed=seed, noise_mg=noise_mg, duration_s=duration, echo=click.echo)


@_simulated_experiment("fig12", "arm swing (seed Fig. 12): gravity only vs the dual-unit chain", 10.0)
def fig12(out_dir, seed, noise_mg, duration):
    """Seed Fig. 12: arm swing with calibrated units, gravity only against the dual-unit chain."""
    from ..experiments.fig12 import run_fig12
    run_fig12(Path(out_dir), seed=seed, noise_mg=noise_mg, duration_s=duration, echo=click.echo)


@experiment.command("broad", short_help="real BROAD data: one-unit inclination error at rest and in motion")
@click.option("--data", "data_dir", default=None, type=click.Path(file_okay=False),
              help="folder with the BROAD .npz trials (default ../shared/data/broad)")
@click.option("--out", "out_dir", default="accmocap-broad", show_default=True, type=click.Path(file_okay=False))
@click.option("--trial", "trials", multiple=True, help="trial name or prefix (e.g. 15); repeat; default all")
@click.option("--stride", type=int, default=1, show_default=True, help="use every n-th sample")
@click.option("--lowpass-hz", type=float, default=1.0, show_default=True, help="cut-off of the low-pass variant, Hz")
@click.option("--gate-g", type=float, default=0.05, show_default=True, help="| |a| - 1 g | gate of the gated variant, g")
def broad(data_dir, out_dir, trials, stride, lowpass_hz, gate_g):
    """Single-unit honesty: accelerometer-only inclination error at rest and in motion on real BROAD data."""
    from ..experiments.broad import run_broad
    run_broad(data_dir, Path(out_dir), list(trials) or None, stride=stride, lowpass_hz=lowpass_hz, gate_g=gate_g,
              echo=click.echo)
