"""Separation of whole recordings, and the error analysis of seed eq. 33-37 as numbers for a model."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.body import BodyModel
from .geometry import (DEFAULT_NOISE_G, TYPICAL_ACCEL_RADPS2, TYPICAL_RATE_RADPS, SeparationError,
                       length_error_bias_g, offset_bias_g, plan_segments)

__all__ = ["split_pair", "separate", "SeparationResult", "separation_report", "format_report"]


def split_pair(f_A_g: np.ndarray, f_B_g: np.ndarray, k: float):
    """Seed eq. 32 for two readings in one frame, unit B ``k`` times as far from the joint as A.

    ``f_A_g, f_B_g`` : (N, 3) g, both in the same frame.  Returns ``(theta_g, a_A)``: the gravity
    (plus joint acceleration) part ``(k f_A - f_B)/(k - 1)`` and A's motion part
    ``(f_B - f_A)/(k - 1)`` (B's motion part is ``k a_A``).
    """
    k = float(k)
    if not np.isfinite(k) or abs(k - 1.0) < 1e-9:
        raise SeparationError(f"lever ratio k must be finite and differ from 1 (units at different distances "
                              f"from the joint), got k = {k}")
    fA, fB = np.asarray(f_A_g, float), np.asarray(f_B_g, float)
    return (k * fA - fB) / (k - 1.0), (fB - fA) / (k - 1.0)


@dataclass
class SeparationResult:
    """Separated readings of a recording (time first).

    joint_g : segment -> (N, 3) joint acceleration plus gravity at the segment's joint centre,
        segment frame, g (``a_joint/g0 - g_hat`` rotated into the segment; +1 g "up" at rest).
    at_child_g : child joint name -> (N, 3) the same for the child's joint centre, seen in the
        parent segment frame (what the chain carries to the child).
    motion_unit_g : (N, K, 3) the motion part of each unit's reading, in the unit's own frame
        (reading minus the joint part); NaN for units the separation does not use.
    """

    joint_g: dict
    at_child_g: dict
    motion_unit_g: np.ndarray


def separate(model: BodyModel, f_g: np.ndarray, mode: str = "dual", valid: np.ndarray | None = None) -> SeparationResult:
    """Split every reading of a recording ``f_g`` (N, K, 3) into its joint part and its motion part."""
    from .method import SeparationMethod
    meth = SeparationMethod(model, mode=mode, with_sd=False, warn_geometry=False, warn_unobservable=False)
    f = np.asarray(f_g, float)
    est = meth.segment_estimates(f, valid)
    joint_g, at_child = {}, {}
    motion = np.full(f.shape, np.nan)
    for (seg, key), (u, *_rest) in est.items():
        if key == "origin":
            joint_g[seg] = u
        else:
            at_child[key] = u
    for seg, plan in meth.plans.items():
        u0 = joint_g[seg]
        for i, k in enumerate(plan.unit_index):
            motion[:, k] = f[:, k] - u0 @ plan.R_segment_unit[i]     # R^T u0, per row
    return SeparationResult(joint_g, at_child, motion)


def separation_report(model: BodyModel, mode: str = "dual", noise_g: float = DEFAULT_NOISE_G,
                      rate_radps: float = TYPICAL_RATE_RADPS, accel_radps2: float = TYPICAL_ACCEL_RADPS2,
                      length_error_mm: float = 1.0, min_spread_m: float = 0.01) -> dict:
    """Seed eq. 33-37 as numbers: per segment the units used, the pairing, k, the weights (noise
    amplification ``k/(k-1)`` and ``1/(k-1)``), the noise of the separated vector, the offset of each
    query point from the units' line and what it costs, and the bias a length error leaves.

    Angle figures are small-angle equivalents for a 1 g reference vector: ``error_g / 1 g`` rad.
    """
    plans = plan_segments(model, mode, None, min_spread_m)
    segs = []
    for j in model.joints:
        seg = j.segment
        units_all = [u.name for u in model.units_on(seg)]
        plan = plans.get(seg)
        entry = {"segment": seg, "joint": j.name, "units": units_all}
        if plan is None:
            entry.update(mode="none", note="no units: the segment cannot be observed")
            segs.append(entry)
            continue
        entry.update(mode=plan.mode, used=list(plan.unit_names),
                     unused=[u for u in units_all if u not in plan.unit_names], k=plan.k,
                     line_angle_deg=plan.line_angle_deg)
        if plan.k is not None and np.isfinite(plan.k) and plan.k != 1:
            entry["amplification"] = {"near (k/(k-1))": plan.k / (plan.k - 1), "far (1/(k-1))": 1 / (plan.k - 1)}
        qs = []
        for key, qw in plan.queries.items():
            noise = qw.noise_gain * noise_g
            off_bias = offset_bias_g(qw.offset_m, rate_radps, accel_radps2)
            len_bias = length_error_bias_g(qw.weights, length_error_mm / 1000.0, rate_radps, accel_radps2)
            qs.append({"at": qw.what, "point_m": qw.point_m.tolist(),
                       "weights": dict(zip(plan.unit_names, map(float, qw.weights))),
                       "noise_gain": qw.noise_gain, "noise_sd_mg": noise * 1000.0,
                       "angle_sd_deg": float(np.degrees(noise)),
                       "offset_mm": qw.offset_m * 1000.0, "offset_bias_mg": off_bias * 1000.0,
                       "offset_bias_deg": float(np.degrees(off_bias)),
                       "length_error_bias_mg": len_bias * 1000.0,
                       "length_error_bias_deg": float(np.degrees(len_bias)),
                       "separates": qw.rank >= 1 and plan.mode != "single"})
        entry["queries"] = qs
        segs.append(entry)
    return {"model": model.name, "mode": mode, "noise_mg": noise_g * 1000.0,
            "typical_rate_dps": float(np.degrees(rate_radps)), "typical_accel_dps2": float(np.degrees(accel_radps2)),
            "length_error_mm": length_error_mm, "segments": segs}


def format_report(rep: dict) -> str:
    """The report of :func:`separation_report` as text (one block per segment)."""
    lines = [f"model '{rep['model']}', separation mode '{rep['mode']}': unit noise {rep['noise_mg']:g} mg per axis; "
             f"typical motion {rep['typical_rate_dps']:.0f} deg/s, {rep['typical_accel_dps2']:.0f} deg/s^2; "
             f"length error {rep['length_error_mm']:g} mm"]
    for s in rep["segments"]:
        lines.append(f"segment {s['segment']} (joint {s['joint']}): units {', '.join(s['units']) or 'none'}")
        if s["mode"] == "none":
            lines.append(f"  {s['note']}")
            continue
        if s["mode"] == "single":
            lines.append("  one usable unit: no separation (gravity and motion stay mixed)")
        else:
            pair = " + ".join(s["used"])
            lines.append(f"  {s['mode']}: {pair}" + (f", k = {s['k']:.3f}" if s.get("k") else "")
                         + (f", joint {s['line_angle_deg']:.2f} deg off the units' line"
                            if s.get("line_angle_deg") is not None else ""))
            if s.get("unused"):
                lines.append(f"  not used: {', '.join(s['unused'])}")
            if "amplification" in s:
                a = s["amplification"]
                lines.append(f"  error amplification (eq. 33-37): near unit x{a['near (k/(k-1))']:.3f}, "
                             f"far unit x{a['far (1/(k-1))']:.3f}")
        for q in s.get("queries", []):
            w = ", ".join(f"{n} {v:+.3f}" for n, v in q["weights"].items())
            lines.append(f"  at the {q['at']}: weights {w}; noise x{q['noise_gain']:.2f} = {q['noise_sd_mg']:.1f} mg "
                         f"(~{q['angle_sd_deg']:.2f} deg); offset {q['offset_mm']:.1f} mm -> "
                         f"{q['offset_bias_mg']:.1f} mg (~{q['offset_bias_deg']:.2f} deg); "
                         f"{rep['length_error_mm']:g} mm length error -> {q['length_error_bias_mg']:.1f} mg "
                         f"(~{q['length_error_bias_deg']:.2f} deg)")
    return "\n".join(lines)
