"""Accuracy metrics against true angles, and the text summary printed by the CLI."""

from __future__ import annotations

import numpy as np

from ..angles.solve import wrap_pi
from ..io.tables import AnglesTable
from ..model.body import BodyModel

__all__ = ["angle_errors", "angle_error_rad", "error_stats_deg", "format_summary", "resample_truth"]


def resample_truth(estimate: AnglesTable, truth: AnglesTable) -> np.ndarray:
    """True angles (N, D) radians at the estimate's times (linear interpolation of the unwrapped truth).

    NaN in the truth (a reference with gaps, e.g. optical markers lost) stays a gap: an estimate time
    whose bracketing truth samples include a NaN gets NaN (an exact hit on a finite sample keeps it),
    so such samples are left out of every score and counted."""
    idx = [truth.dof_names.index(n) for n in estimate.dof_names]
    tt = np.asarray(truth.time_s, float)
    t = np.asarray(estimate.time_s, float)
    out = np.empty((len(t), len(idx)))
    j = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, len(tt) - 1)
    j1 = np.minimum(j + 1, len(tt) - 1)
    exact = tt[j] == t
    for c, i in enumerate(idx):
        q = np.asarray(truth.q_rad[:, i], float)
        ok = np.isfinite(q)
        if ok.all():
            out[:, c] = np.interp(t, tt, np.unwrap(q))
            continue
        if not ok.any():
            out[:, c] = np.nan
            continue
        qu = q.copy()
        qu[ok] = np.unwrap(q[ok])
        v = np.interp(t, tt[ok], qu[ok])
        gap = ~ok[j] | (~exact & ~ok[j1])
        out[:, c] = np.where(gap, np.nan, v)
    return out


def angle_error_rad(estimate_rad: np.ndarray, true_rad: np.ndarray) -> np.ndarray:
    """``estimate - truth`` wrapped into [-pi, pi) rad (an angle and the same angle + 2 pi are the
    same pose); any shape, NaN stays NaN."""
    return wrap_pi(np.asarray(estimate_rad) - true_rad)


def error_stats_deg(err_deg: np.ndarray) -> dict:
    """RMSE, maximum absolute error and mean error of one DOF's errors (N,), degrees; NaN samples
    are skipped and counted (``skipped``); with no finite sample the statistics are None."""
    e = np.asarray(err_deg, float)
    ok = np.isfinite(e)
    if not ok.any():
        return {"rmse": None, "max": None, "mean": None, "samples": 0, "skipped": int((~ok).sum())}
    return {"rmse": float(np.sqrt(np.mean(e[ok] ** 2))), "max": float(np.max(np.abs(e[ok]))),
            "mean": float(np.mean(e[ok])), "samples": int(ok.sum()), "skipped": int((~ok).sum())}


def angle_errors(estimate: AnglesTable, truth: AnglesTable) -> dict:
    """Per DOF: RMSE, maximum absolute error and mean error, degrees.  Samples where the estimate or
    the truth is NaN are left out and counted: ``skipped`` (either), ``truth_missing`` (the truth's)."""
    true = resample_truth(estimate, truth)
    err = np.degrees(angle_error_rad(estimate.q_rad, true))
    out = {}
    for k, name in enumerate(estimate.dof_names):
        out[name] = error_stats_deg(err[:, k]) | {"truth_missing": int(np.isnan(true[:, k]).sum())}
    return out


def format_summary(summary: dict, model: BodyModel) -> str:
    lines = [f"method {summary.get('method', '?')}: {summary['frames_in']} frames in, "
             f"{summary['frames_out']} out"]
    for u, c in summary.get("units_excluded", {}).items():
        if any(c.values()):
            lines.append(f"  unit {u}: left out in " + ", ".join(f"{v} samples ({k})" for k, v in c.items() if v))
    for j, c in summary.get("joint_flags", {}).items():
        if any(c.values()):
            lines.append(f"  joint {j}: flagged " + ", ".join(f"{k} {v}" for k, v in c.items() if v))
    noise = summary.get("noise")
    if noise and noise.get("units"):
        lines.append(f"  unit noise ({noise['source']}):")
        for u, c in noise["units"].items():
            n_static = c.get("static_samples")
            lines.append(f"    {u}: sd " + ", ".join(f"{x:.2f}" for x in c["sd_mg"]) + " mg (x, y, z)"
                         + (f" from {n_static} static samples" if c.get("source") == "static" else
                            f" [{c.get('source')}]"))
        for note in noise.get("notes", []):
            lines.append(f"    note: {note}")
    errs = summary.get("errors_deg")
    if errs:
        lines.append(f"  {'DOF':14s} {'RMSE deg':>9s} {'max deg':>9s}")
        for name, e in errs.items():
            if e["rmse"] is None:
                lines.append(f"  {name:14s} {'n/a':>9s} {'n/a':>9s}")
            else:
                lines.append(f"  {name:14s} {e['rmse']:9.3f} {e['max']:9.3f}")
    return "\n".join(lines)
