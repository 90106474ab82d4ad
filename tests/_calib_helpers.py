"""Shared simulation set-ups for the calibration tests (modest rates to stay fast)."""

from __future__ import annotations

import numpy as np

from accmocap import ErrorModel, load_model, simulate
from accmocap.experiments.fig6 import FIXTURE_POSES_DEG
from accmocap.simulate import PiecewiseStaticMotion

DONE_WHEN = ErrorModel(noise_mg=5, bias_mg=50, scale_pct=3, misalign_deg=3, attach_deg=0, position_error_mm=0,
                       range_g=5, adc_bits=12, time_offset_ms=0)
"""The issue's test conditions: misalignment +-3 deg per axis, bias +-50 mg, scale +-3 %, noise 5 mg."""


def bench_session(seed=0, rate_hz=50.0, hold_s=10.0, poses_deg=FIXTURE_POSES_DEG, errors=DONE_WHEN, units=None):
    """The link2dof fixture holding its two units in static poses; returns (model, simulation)."""
    model = load_model("link2dof")
    units = units if units is not None else errors.draw(len(model.units), np.random.default_rng(seed))
    sim = simulate(model, PiecewiseStaticMotion(np.radians(poses_deg), hold_s), rate_hz=rate_hz, errors=units,
                   seed=seed + 100)
    return model, sim
