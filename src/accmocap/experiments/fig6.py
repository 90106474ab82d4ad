"""Seed Fig. 6 in simulation: the joint angle at alpha = 30 deg before and after calibration.

1. Bench session: the ``link2dof`` fixture (the seed's PUMA robot) holds its two units in 12 static
   poses of known angles (10 s each); the units have a few degrees of axis misalignment (seed eq.
   21-24; optionally bias and scale errors too).  :func:`accmocap.calibrate.calibrate_reference_poses`
   identifies ``Psi_s`` (the seed's model) or the full ``K, b``.
2. Test session: the link is held at alpha = 30 deg, beta = 0 and captured with the gravity method,
   without and with the calibration (``CapturePipeline(calibration=...)``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..calibrate import CalibrationSet, calibrate_reference_poses
from ..capture import capture
from ..model import load_model
from ..simulate import ErrorModel, PiecewiseStaticMotion, StaticMotion, simulate

__all__ = ["run_fig6", "FIXTURE_POSES_DEG"]

FIXTURE_POSES_DEG = [[0, b] for b in (0, 90, 180, -90)] + [[a, b] for a in (-60, 60) for b in (45, 135, -135, -45)]
"""12 fixture poses [alpha, beta] (deg) that turn every axis up and down and mix them."""


def run_fig6(out_dir: str | Path, *, misalign_deg: float = 3.0, bias_mg: float = 0.0, scale_pct: float = 0.0,
             noise_mg: float = 5.0, params: str = "psi", seed: int = 0, rate_hz: float = 100.0,
             hold_s: float = 10.0, alpha_deg: float = 30.0) -> dict:
    """Run the experiment; write ``fig6.png``, ``fig6.json`` and the two simulated sessions
    (``bench/`` and ``test/``: recording.csv, truth.csv, errors.json) in ``out_dir``; return the summary."""
    from ..report.plots import plt       # pyplot on the Agg backend (set once, in report.plots)

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model = load_model("link2dof")
    em = ErrorModel(noise_mg=noise_mg, bias_mg=bias_mg, scale_pct=scale_pct, misalign_deg=misalign_deg,
                    attach_deg=0, position_error_mm=0, range_g=5.0, adc_bits=12, time_offset_ms=0)
    units = em.draw(len(model.units), np.random.default_rng(seed))
    bench = simulate(model, PiecewiseStaticMotion(np.radians(FIXTURE_POSES_DEG), hold_s), rate_hz=rate_hz,
                     errors=units, seed=seed + 1)
    cal_result = calibrate_reference_poses(model, bench.recording, bench.truth, params=params)
    cal = CalibrationSet(cal_result.units)
    pose = np.radians([alpha_deg, 0.0])
    test = simulate(model, StaticMotion(pose), duration_s=hold_s, rate_hz=rate_hz, errors=units, seed=seed + 2)
    bench.write(out / "bench")          # to try `accmocap calibrate link2dof bench/recording.csv --reference ...`
    test.write(out / "test")
    before = capture(model, test.recording, method="gravity").angles   # static: the exact estimator
    after = capture(model, test.recording, method="gravity", calibration=cal).angles
    err = {}
    for label, tab in (("before", before), ("after", after)):
        e = np.degrees(tab.q_rad - pose)
        err[label] = {d: {"mean_deg": float(e[:, i].mean()), "sd_deg": float(e[:, i].std(ddof=1))}
                      for i, d in enumerate(model.dof_names)}
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for i, (ax, d) in enumerate(zip(axes, model.dof_names)):
        ax.plot(before.time_s, np.degrees(before.q_rad[:, i]), "C3-", lw=0.8, label="before calibration")
        ax.plot(after.time_s, np.degrees(after.q_rad[:, i]), "C0-", lw=0.8, label=f"after calibration ({params})")
        ax.axhline(np.degrees(pose[i]), color="k", lw=1.5, alpha=0.6, label="true")
        ax.set_ylabel(f"{d} [deg]")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"seed Fig. 6 (simulated): link at alpha = {alpha_deg:g} deg, misalignment up to "
                      f"+-{misalign_deg:g} deg per axis", fontsize=10)
    axes[0].legend(fontsize=8, loc="best")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    png = out / "fig6.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    summary = {"experiment": "fig6", "params": params, "seed": seed, "misalign_deg": misalign_deg,
               "bias_mg": bias_mg, "scale_pct": scale_pct, "noise_mg": noise_mg, "alpha_deg": alpha_deg,
               "bench_poses": len(FIXTURE_POSES_DEG), "errors": err,
               "calibration_residual_rms_mg": {n: c.residuals["rms_mg"] for n, c in cal_result.units.items()},
               "plot": str(png)}
    (out / "fig6.json").write_text(json.dumps(summary, indent=2))
    return summary
