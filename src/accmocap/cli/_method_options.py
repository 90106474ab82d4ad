"""The capture method's options, shared by ``capture``, ``stream`` and ``batch``
(``accmocap.capture.options``; ``docs/model-based.md``, "Options")."""

from __future__ import annotations

import click

from ..capture.options import MethodSettings


def method_option_flags(f):
    """Add --noise-mg, --noise, --process-noise, --moving-root, --mounting-sd, --root-prior, --translation-tau,
    --translation-sd, --smooth and --dtype to a command; the command
    receives one ``settings`` argument (a :class:`MethodSettings`; bad values raise
    :class:`accmocap.capture.options.MethodOptionError`: one line, exit 2)."""
    opts = [
        click.option("--noise-mg", type=float, default=None,
                     help="measurement noise: white noise per axis of every unit, mg (default: capture/batch "
                          "estimate it from static stretches, else 5)"),
        click.option("--noise", "noise_file", type=click.Path(dir_okay=False), default=None,
                     help="measurement noise per unit from a noise.json (capture writes the one it used as "
                          "OUT/noise.json: pass it to stream for the same angles)"),
        click.option("--process-noise", type=float, default=None,
                     help="model method: white-jerk PSD per DOF, rad^2/s^5 (default 2000); larger follows "
                          "faster motion, smaller smooths more"),
        click.option("--moving-root", is_flag=True, help="model method: estimate the root's linear acceleration"),
        click.option("--mounting-sd", "mounting_sd_deg", type=float, default=None,
                     help="gravity, hybrid, dual and rigid: sd of each unit's residual mounting error, deg, in the "
                          "reported sd (default 2; lower it after a mounting calibration)"),
        click.option("--root-prior", type=click.Choice(["random-walk", "centred"]), default=None,
                     help="model method, with --moving-root: the root's acceleration prior; 'random-walk' "
                          "(default) or 'centred' for a body that goes nowhere on average (walking, running, "
                          "swaying in place)"),
        click.option("--translation-tau", "translation_tau_s", type=float, default=None,
                     help="model method, free root: the leak of the translation's double integration, s "
                          "(default 2): the output is the displacement from a centre that moves over this time"),
        click.option("--translation-sd", "translation_sd_m", type=float, default=None,
                     help="model method, free root: how far the root strays from its centre, m (default 0.1), "
                          "in its acceleration prior"),
        click.option("--smooth", is_flag=True,
                     help="model/hybrid method: offline Rauch-Tung-Striebel smoother over the whole recording; "
                          "imu method: the inclination filter forward and backward (zero phase); capture and "
                          "batch only"),
        click.option("--dtype", type=click.Choice(["float64", "float32"]), default=None,
                     help="gravity method: precision of the readings taken and of the angles and sd given (default "
                          "float64; float32 rounds them, about 1e-5 deg, and halves the memory in and out; "
                          "docs/fusion.md)"),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def settings_from(kwargs: dict) -> MethodSettings:
    """Pop the ten options from a command's keyword arguments into a :class:`MethodSettings`."""
    return MethodSettings(noise_mg=kwargs.pop("noise_mg"), noise_file=kwargs.pop("noise_file"),
                          process_noise=kwargs.pop("process_noise"), moving_root=kwargs.pop("moving_root"),
                          smooth=kwargs.pop("smooth"), mounting_sd_deg=kwargs.pop("mounting_sd_deg"),
                          translation_tau_s=kwargs.pop("translation_tau_s"),
                          translation_sd_m=kwargs.pop("translation_sd_m"), root_prior=kwargs.pop("root_prior"),
                          dtype=kwargs.pop("dtype"))
