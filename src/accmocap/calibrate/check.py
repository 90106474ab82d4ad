"""``accmocap check``: catch the common unit mix-ups on a static stretch before they become wrong angles.

On the longest static stretch of a recording, each unit's mean reading is tested for:

* **m/s^2 instead of g**: ``|f|`` near 9.8 at rest (and any other gross scale error: ``|f|`` far from 1 g);
* **an axis with the wrong sign / swapped axes**: the reading's direction is compared with what is
  expected -- from the known pose (``pose_rad``, forward kinematics) or, without one, from the other
  units on the same segment -- and the 47 signed axis permutations are tried; the simplest one that
  explains the reading is reported (several when the pose cannot tell them apart, e.g. flipping an
  axis that is horizontal);
* **a unit on the wrong segment**: its reading disagrees with its own segment's expectation but agrees
  with another segment's.

Only what one static pose can show is checked: an axis perpendicular to gravity cannot show its sign.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from ..errors import CalibrationError
from ..io.tables import Recording
from ..kinematics.forward import G0_MPS2
from ..model.body import BodyModel
from .reference import ideal_static_readings
from .static import find_static_stretches

__all__ = ["CheckFinding", "check_recording", "SIGNED_PERMUTATIONS"]

_AX = "xyz"


@dataclass(frozen=True)
class CheckFinding:
    """kind: ``ok``, ``units``, ``scale``, ``axes``, ``segment``, ``unchecked``; severity: ``ok``, ``info`` or
    ``error``; unit: the unit name (or ``""``); message: what was found; fix: how to fix it."""

    kind: str
    severity: str
    unit: str
    message: str
    fix: str = ""


def _signed_permutations():
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            T = np.zeros((3, 3))
            for i in range(3):
                T[i, perm[i]] = signs[i]
            cost = sum(s < 0 for s in signs) + sum(perm[i] != i for i in range(3))
            out.append((cost, T))
    out.sort(key=lambda c: c[0])
    return out


SIGNED_PERMUTATIONS = _signed_permutations()
"""(cost, T) for the 48 signed permutations; the corrected reading is ``T @ raw``."""


def _describe(T) -> str:
    parts = []
    for i in range(3):
        j = int(np.flatnonzero(T[i])[0])
        s = "-" if T[i, j] < 0 else ""
        parts.append(f"{_AX[i]} = {s}raw_{_AX[j]}")
    perm = [int(np.flatnonzero(T[i])[0]) for i in range(3)]
    signs = [T[i, perm[i]] for i in range(3)]
    if perm == [0, 1, 2]:
        flipped = [_AX[i] for i in range(3) if signs[i] < 0]
        what = f"axis {' and '.join(flipped)} ha{'s' if len(flipped) == 1 else 've'} the wrong sign"
    elif sum(p != i for i, p in enumerate(perm)) == 2 and all(s > 0 for s in signs):
        i, j = [k for k in range(3) if perm[k] != k]
        what = f"axes {_AX[i]} and {_AX[j]} are swapped"
    else:
        what = "axes are permuted/flipped"
    return f"{what} ({', '.join(parts)})"


def _angle_deg(a, b):
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def check_recording(model: BodyModel, recording: Recording, pose_rad=None, *, tol_deg: float = 10.0,
                    window_s: float = 0.5, min_s: float = 1.0, tol_g: float | None = None) -> list[CheckFinding]:
    """Findings (see :class:`CheckFinding`) for the longest static stretch of ``recording``.

    pose_rad : optional (ndof,) joint angles of that static pose; without it, directions are checked
        only between units on the same segment and across segments.
    """
    recording.check_against(model, "recording")
    f = recording.f_g
    # first: scale, from the median norm (robust to motion), so that m/s2 data is found even if 'not still'
    st = find_static_stretches(f / np.maximum(np.median(np.linalg.norm(f, axis=2)), 1e-12),
                               recording.rate_hz, window_s=window_s, min_s=min_s, tol_g=tol_g)
    if not st:
        raise CalibrationError("found no static stretch (all units still for >= 1 s) to check; record the units "
                               "held still in a known pose, e.g. arm hanging")
    s = max(st, key=lambda x: x.n)
    r = np.array(s.mean_g, float) * np.median(np.linalg.norm(f, axis=2))   # undo the normalisation
    findings: list[CheckFinding] = []
    norms = np.linalg.norm(r, axis=1)
    where = f"samples {s.start}-{s.stop} (t = {recording.time_s[s.start]:.2f}-{recording.time_s[s.stop - 1]:.2f} s)"
    for k, u in enumerate(model.unit_names):
        if 0.8 * G0_MPS2 < norms[k] < 1.2 * G0_MPS2:
            findings.append(CheckFinding(
                "units", "error", u, f"unit {u} reads |f| = {norms[k]:.3f} at rest ({where}): the readings look like "
                f"m/s^2, not g", f"divide unit {u}'s columns by 9.80665 (accmocap recordings are in g)"))
            r[k] = r[k] / G0_MPS2
        elif abs(norms[k] - 1.0) > 0.15:
            findings.append(CheckFinding(
                "scale", "error", u, f"unit {u} reads |f| = {norms[k]:.4g} at rest ({where}), expected 1 g",
                "convert the readings to g (raw counts: divide by the counts per g), or check that the unit was "
                "still"))
            r[k] = r[k] / norms[k]
    R_su = {u.name: u.R_segment_unit for u in model.units}
    d_seg = {u.name: R_su[u.name] @ (r[u.index] / np.linalg.norm(r[u.index])) for u in model.units}
    # expected up direction, in each segment's frame, from the pose
    expect: dict[str, np.ndarray] = {}
    if pose_rad is not None:
        e_unit = ideal_static_readings(model, np.asarray(pose_rad, float)[None, :])[0]
        expect = {u.name: R_su[u.name] @ e_unit[u.index] for u in model.units}
    # pass 1 finds units that sit on another segment; pass 2 judges the rest without them
    misplaced: set[str] = set()
    for _ in range(2):
        dir_findings, bad_units = _directions(model, d_seg, r, pose_rad, expect, misplaced, tol_deg)
        misplaced |= {fd.unit for fd in dir_findings if fd.kind == "segment"}
    findings += dir_findings
    if pose_rad is None:
        for seg in model.segments:
            us = [x.name for x in model.units_on(seg)]
            flagged = [x for x in us if x in bad_units and x not in misplaced]
            if len(us) == 2 and len(flagged) == 2:
                findings.append(CheckFinding(
                    "axes", "info", "", f"units {us[0]} and {us[1]} on segment '{seg}' disagree; with two units and no "
                    "pose it cannot be told which one is wrong", "run check again with --pose"))
    if not any(fd.severity == "error" for fd in findings):
        findings.insert(0, CheckFinding("ok", "ok", "", f"all units agree with the model on the static stretch {where}"))
    return findings


def _directions(model, d_seg, r, pose_rad, expect, misplaced, tol_deg):
    """Direction findings for every unit; units in ``misplaced`` are not used as references."""
    findings, bad_units = [], set()
    R_su = {u.name: u.R_segment_unit for u in model.units}

    def segment_refs(seg, name):
        if pose_rad is not None:
            us = model.units_on(seg)
            return [expect[us[0].name]] if us else []
        return [d_seg[o.name] for o in model.units_on(seg) if o.name != name and o.name not in misplaced]

    for u in model.units:
        name = u.name
        refs = segment_refs(u.segment, name)
        if not refs:
            findings.append(CheckFinding("unchecked", "info", name, f"unit {name} is alone on segment '{u.segment}': "
                                         "its axes cannot be checked without the pose",
                                         "give the static pose with --pose (degrees, one value per DOF)"))
            continue
        ref = np.mean(refs, axis=0)
        ang = _angle_deg(d_seg[name], ref)
        if ang <= tol_deg:
            continue
        bad_units.add(name)
        others = {}
        for seg in model.segments:
            vs = segment_refs(seg, name) if seg != u.segment else []
            if vs:
                others[seg] = _angle_deg(d_seg[name], np.mean(vs, axis=0))
        seg_hit = [sg for sg, a in sorted(others.items(), key=lambda x: x[1]) if a <= tol_deg]
        ref_u = R_su[name].T @ ref
        raw = r[u.index]
        hits = [(c, T) for c, T in SIGNED_PERMUTATIONS[1:] if _angle_deg(T @ raw, ref_u) <= tol_deg]
        if seg_hit:
            findings.append(CheckFinding(
                "segment", "error", name, f"unit {name} is modelled on segment '{u.segment}' but its gravity direction "
                f"is {ang:.1f} deg from that segment's and matches segment '{seg_hit[0]}' ({others[seg_hit[0]]:.1f} deg)",
                f"move unit {name} to segment '{seg_hit[0]}' (or fix the model / the recording's column order)"))
        elif hits:
            best = min(c for c, _ in hits)
            simplest = [T for c, T in hits if c == best]
            desc = " or ".join(_describe(T) for T in simplest)
            findings.append(CheckFinding(
                "axes", "error", name, f"unit {name}'s gravity direction is {ang:.1f} deg from the expected; "
                f"{desc} explains it" + (" (this pose cannot tell these apart)" if len(simplest) > 1 else ""),
                f"correct unit {name}'s columns as shown, or its 'rotation' in the model"))
        else:
            findings.append(CheckFinding(
                "axes", "error", name, f"unit {name}'s gravity direction is {ang:.1f} deg from the expected and no "
                "axis sign/swap explains it", "check the pose given, the unit's rotation in the model, or its mounting"))
    return findings, bad_units
