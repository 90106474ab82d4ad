"""Seed Fig. 12 in simulation: the arm swing (``arm`` preset, ``arm-swing`` motion), gravity only
against the dual-unit chain method, with calibrated units (white noise only).

Writes ``fig12.png`` (angles against truth, with the dual method's 95 % band) and ``fig12.json``
(RMSE, maximum error, the predicted sd and how often the truth lies in the 95 % band, per DOF).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..capture.pipeline import CapturePipeline
from ..model.load import load_model
from ..report.metrics import angle_errors
from ..report.plots import plot_angles
from ..simulate.errors import IDEAL, REALISTIC
from ..motions import make_motion
from ..simulate.simulator import simulate

__all__ = ["run_fig12", "FIG12_METHODS"]

FIG12_METHODS = {"gravity": ("gravity", {}), "dual": ("dual", {}),
                 "dual-per-sample": ("dual", {"track_jerk_g_ps3": None})}
"""label -> (registered method, options): the seed's comparison, plus the dual method without tracking."""


def run_fig12(out: Path | None, seed: int = 0, noise_mg: float = 5.0, duration_s: float = 10.0,
              rate_hz: float = 100.0, echo=print) -> dict:
    model = load_model("arm")
    sim = simulate(model, make_motion("arm-swing", model), duration_s=duration_s, rate_hz=rate_hz,
                   errors=replace(IDEAL, noise_mg=noise_mg), seed=seed)
    estimates, table = {}, {}
    for label, (meth, opts) in FIG12_METHODS.items():
        res = CapturePipeline(model, method=meth, **opts).run(sim.recording)
        est = res.angles
        estimates[label] = est
        errs = angle_errors(est, sim.truth)
        if est.sd_rad is not None:
            err = est.q_rad - sim.truth.q_rad
            for k, dof in enumerate(est.dof_names):
                errs[dof]["predicted_sd"] = float(np.degrees(np.sqrt(np.nanmean(est.sd_rad[:, k] ** 2))))
                errs[dof]["in_95pct_band"] = float(np.mean(np.abs(err[:, k]) <= 1.96 * est.sd_rad[:, k]))
        table[label] = errs
    # contrast: the same motion with uncalibrated realistic units (bias, scale, misalignment): the near
    # unit's errors are amplified by k/(k-1) (seed eq. 33-37), so separation needs calibrated units
    sim_r = simulate(model, make_motion("arm-swing", model), duration_s=duration_s, rate_hz=rate_hz,
                     errors=REALISTIC, seed=seed)
    uncal = {label: angle_errors(CapturePipeline(model, method=meth, **opts).run(sim_r.recording).angles, sim_r.truth)
             for label, (meth, opts) in FIG12_METHODS.items()}
    report = {"experiment": "fig12", "model": "arm", "motion": "arm-swing", "duration_s": duration_s,
              "rate_hz": rate_hz, "seed": seed, "noise_mg": noise_mg,
              "errors": "noise only (calibrated units: no bias, scale, misalignment)",
              "methods": {k: {"method": v[0], "options": v[1]} for k, v in FIG12_METHODS.items()},
              "angle_errors_deg": table,
              "uncalibrated_realistic_errors_deg": uncal,
              "uncalibrated_errors": "REALISTIC: 5 mg noise, +-20 mg bias, +-2 % scale, +-1 deg misalignment, +-5 g 12-bit"}
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        plot_angles(out / "fig12.png", {k: estimates[k] for k in ("gravity", "dual")}, sim.truth,
                    title=f"seed Fig. 12: arm swing, {noise_mg:g} mg noise: gravity only vs dual-unit chain")
        (out / "fig12.json").write_text(json.dumps(report, indent=2))
    echo(f"fig12: arm swing, {len(sim.recording)} frames, {noise_mg:g} mg noise, calibrated units (seed {seed})")
    echo(f"  {'DOF':12s}" + "".join(f"{lab:>22s}" for lab in table) + "   RMSE / max [deg]")
    for dof in model.dof_names:
        echo(f"  {dof:12s}" + "".join(f"{table[lab][dof]['rmse']:13.3f} /{table[lab][dof]['max']:6.2f}" for lab in table))
    echo("  for contrast, uncalibrated units (bias, scale, misalignment; RMSE deg): " + "; ".join(
        f"{lab} " + "/".join(f"{uncal[lab][d]['rmse']:.2f}" for d in model.dof_names) for lab in uncal))
    if out is not None:
        echo(f"wrote {out / 'fig12.png'} and {out / 'fig12.json'}")
    return report
