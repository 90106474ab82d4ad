"""Where the specific force can be known on a segment, from the units' positions (seed eq. 29-37).

On a rigid segment the specific force, in the segment frame, is affine in position (seed eq. 29-31
for one line, 46 for a chain link)::

    f(p) = f0 + K p,     f0 = R_world_segment^T (a_joint / g0 - g_hat),
    K = ([alpha]x + [omega]x [omega]x) / g0          (omega, alpha in the segment frame)

``f0`` is the joint's acceleration plus gravity (what the joint angles are solved from) and
``K p`` is the motion part of a reading at ``p``.  Units at positions ``p_i`` give ``f(p_i)``.
For any query point ``x`` (the joint centre, a child's joint centre) the estimate is a weighted
sum ``f(x) ~ sum_i w_i f_i`` with ``sum_i w_i = 1`` and ``sum_i w_i p_i = x``: such weights
reproduce every affine function exactly, so the motion part cancels whatever ``omega`` and
``alpha`` are.  For two units on a line through the joint, ``p_B = k p_A``, the weights at the
joint are ``k/(k-1)`` and ``-1/(k-1)``: seed eq. 32.  Where ``x`` is off the units' affine hull
(off the line of two units, off the plane of three) the weights reproduce the projection of ``x``
instead and the motion term ``K d`` of the offset ``d`` is left over; :func:`affine_weights`
reports that offset so the tool can warn and say what it costs.

Everything here is decided once per model (no per-frame work).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations

import numpy as np

from ..errors import AccmocapError
from ..errors import SeparationError  # noqa: F401 (defined in errors.py, importable here too)
from ..kinematics.forward import G0_MPS2
from ..model.body import BodyModel

__all__ = ["SeparationError", "affine_weights", "QueryWeights", "SegmentPlan", "plan_segments", "choose_pair",
           "length_error_bias_g", "offset_bias_g", "DEFAULT_NOISE_G", "TYPICAL_RATE_RADPS",
           "TYPICAL_ACCEL_RADPS2"]

DEFAULT_NOISE_G = 0.005
"""Default white noise per axis of a unit, g (5 mg), when no covariance is given."""

TYPICAL_RATE_RADPS = np.pi
"""A typical angular rate of a human limb segment, rad/s (180 deg/s), for the error figures."""

TYPICAL_ACCEL_RADPS2 = 4 * np.pi
"""A typical angular acceleration, rad/s^2 (720 deg/s^2: a 180 deg/s swing reversed in 1/4 s)."""


def affine_weights(positions_m: np.ndarray, point_m: np.ndarray, var: np.ndarray | None = None,
                   min_spread_m: float = 0.01):
    """Weights that estimate the specific force at ``point_m`` from units at ``positions_m``.

    Parameters
    ----------
    positions_m : (m, 3) unit positions, segment frame, metres.
    point_m : (3,) the query point, segment frame, metres.
    var : (m,) relative noise variances of the units (``None``: equal); the weights minimise
        ``sum w_i^2 var_i`` among those that reproduce affine functions.
    min_spread_m : directions in which the units spread less than this are treated as not
        spanned (units closer than this do not separate anything; it keeps weights bounded).

    Returns
    -------
    w : (m,) weights, ``sum w = 1``; offset_m : distance of ``point_m`` from the part of space the
    units span (0 when it is reproduced exactly); rank : number of spanned directions (0 for one
    unit, 1 for a line, 2 for a plane, 3 for a solid).
    """
    P = np.asarray(positions_m, float).reshape(-1, 3)
    x = np.asarray(point_m, float)
    m = len(P)
    if m == 0:
        return np.zeros(0), float("inf"), -1
    s = np.ones(m) if var is None else np.asarray(var, float) / np.mean(var)
    iw = 1.0 / s
    c = iw @ P / iw.sum()
    Q = P - c
    M = Q.T @ (iw[:, None] * Q)
    evals, evecs = np.linalg.eigh(M)
    keep = np.sqrt(np.clip(evals, 0, None) / iw.sum()) >= 0.5 * min_spread_m * (1 - 1e-9)
    V = evecs[:, keep]
    dx = x - c
    off = dx - V @ (V.T @ dx)
    w = iw / iw.sum() + iw * (Q @ (V @ ((V.T @ dx) / evals[keep])))
    return w, float(np.linalg.norm(off)), int(keep.sum())


def offset_bias_g(offset_m: float, rate_radps: float = TYPICAL_RATE_RADPS,
                  accel_radps2: float = TYPICAL_ACCEL_RADPS2) -> float:
    """Size of the motion term ``K d`` left by an offset ``d`` perpendicular to the rotation axis, g:
    ``|d| sqrt(omega^4 + alpha^2) / g0`` (centripetal and tangential parts are perpendicular)."""
    return float(offset_m * np.hypot(rate_radps ** 2, accel_radps2) / G0_MPS2)


def length_error_bias_g(weights: np.ndarray, error_m: float = 0.001, rate_radps: float = TYPICAL_RATE_RADPS,
                        accel_radps2: float = TYPICAL_ACCEL_RADPS2) -> float:
    """Worst-case bias of a separated estimate, g, when each unit's assumed position is off by
    ``error_m`` (seed eq. 33-37: a wrong ``k`` leaves a residual motion term ``K sum_i w_i delta_i``)."""
    return offset_bias_g(float(np.sum(np.abs(weights))) * error_m, rate_radps, accel_radps2)


@dataclass(frozen=True)
class QueryWeights:
    """How the specific force at one point of a segment is estimated.

    point_m (3,) segment frame; what: "joint centre" or "joint '<child>'"; weights (m,) over the
    segment plan's units; offset_m: distance from the units' span (unremoved motion lever);
    rank: directions spanned; tables for subsets of valid units (built by :class:`SegmentPlan`).
    """

    point_m: np.ndarray
    what: str
    weights: np.ndarray
    offset_m: float
    rank: int
    W_by_pattern: np.ndarray = field(repr=False, default=None)      # (2^m, m)
    C_by_pattern: np.ndarray = field(repr=False, default=None)      # (2^m, 3, 3) g^2, segment frame
    lost_by_pattern: np.ndarray = field(repr=False, default=None)   # (2^m,) bool: subset lost separation

    @property
    def noise_gain(self) -> float:
        """Noise sd of the estimate over one unit's noise sd (equal units): ``sqrt(sum w_i^2)``."""
        return float(np.sqrt(np.sum(self.weights ** 2)))


@dataclass(frozen=True)
class SegmentPlan:
    """Which units of a segment are used and how (decided once per model).

    mode: "dual" (a pair, seed eq. 29-32), "rigid" (all units, affine least squares) or "single"
    (one unit: no separation, gravity only).  k: the seed's lever ratio for a pair (far over near
    distance from the joint, measured along the pair's line), else None.
    """

    segment: str
    mode: str
    unit_names: tuple[str, ...]
    unit_index: np.ndarray
    positions_m: np.ndarray
    R_segment_unit: np.ndarray            # (m, 3, 3)
    k: float | None
    queries: dict                          # key ("origin" or child joint name) -> QueryWeights
    line_angle_deg: float | None = None    # pair: angle at the near unit between the far unit and the joint

    @property
    def m(self) -> int:
        return len(self.unit_names)


def choose_pair(model: BodyModel, segment: str, points: list[np.ndarray], min_spread_m: float = 0.01):
    """The two units of ``segment`` that best separate at ``points`` (segment frame): smallest largest
    offset from their line (to 1 mm), then smallest noise gain at the first point.  None if fewer
    than two units are at least ``min_spread_m`` apart."""
    units = model.units_on(segment)
    best, best_key = None, None
    for a, b in combinations(units, 2):
        P = np.stack([a.position_m, b.position_m])
        if np.linalg.norm(P[1] - P[0]) < min_spread_m:
            continue
        offs, gain = [], None
        for x in points:
            w, off, _ = affine_weights(P, x, None, min_spread_m)
            offs.append(off)
            if gain is None:
                gain = float(np.sqrt(np.sum(w ** 2)))
        key = (round(max(offs) * 1000.0), gain)
        if best_key is None or key < best_key:
            best, best_key = (a, b), key
    if best is None:
        return None
    a, b = best
    # near unit first (closer to the first point, the joint centre)
    if np.linalg.norm(a.position_m - points[0]) > np.linalg.norm(b.position_m - points[0]):
        a, b = b, a
    return a, b


def _pattern_tables(P, var, Sigma_seg, x, min_spread_m, full_rank):
    m = len(P)
    npat = 1 << m
    W = np.zeros((npat, m))
    C = np.zeros((npat, 3, 3))
    lost = np.zeros(npat, dtype=bool)
    for code in range(1, npat):
        sel = np.array([(code >> i) & 1 for i in range(m)], dtype=bool)
        w, _, rank = affine_weights(P[sel], x, None if var is None else var[sel], min_spread_m)
        W[code, sel] = w
        C[code] = np.einsum("k,kij->ij", W[code] ** 2, Sigma_seg)
        lost[code] = rank < full_rank
    lost[0] = True
    return W, C, lost


def plan_segments(model: BodyModel, mode: str = "dual", noise_cov_g2: dict | None = None,
                  min_spread_m: float = 0.01) -> dict[str, SegmentPlan]:
    """A :class:`SegmentPlan` for every segment that has units.

    mode "dual": the best pair per segment (:func:`choose_pair`); "rigid": every unit of the
    segment (falls back to the pair rule's result where a segment has two).  Segments with one
    unit get mode "single".  ``noise_cov_g2``: unit name -> (3, 3) noise covariance in the unit
    frame, g^2 (default ``(5 mg)^2 I``).
    """
    if mode not in ("dual", "rigid"):
        raise SeparationError(f"separation mode must be 'dual' or 'rigid', got {mode!r}")
    plans = {}
    for j in model.joints:
        seg = j.segment
        units = model.units_on(seg)
        if not units:
            continue
        children = model.children(j)
        points = [np.zeros(3)] + [c.origin_m for c in children]
        keys = ["origin"] + [c.name for c in children]
        whats = ["joint centre"] + [f"joint '{c.name}'" for c in children]
        chosen = None
        if mode == "dual" or len(units) == 2:
            pair = choose_pair(model, seg, points, min_spread_m)
            chosen = list(pair) if pair is not None else None
        if chosen is None:
            chosen = list(units) if (mode == "rigid" and len(units) >= 2) else [units[0]]
        P = np.stack([u.position_m for u in chosen])
        R = np.stack([u.R_segment_unit for u in chosen])
        Sig_unit = np.stack([_cov(noise_cov_g2, u.name) for u in chosen])
        Sig_seg = np.einsum("kia,kab,kjb->kij", R, Sig_unit, R)
        var = np.trace(Sig_seg, axis1=1, axis2=2)
        var = None if np.allclose(var, var[0]) else var
        queries = {}
        for key, x, what in zip(keys, points, whats):
            w, off, rank = affine_weights(P, x, var, min_spread_m)
            W, C, lost = _pattern_tables(P, var, Sig_seg, x, min_spread_m, rank)
            queries[key] = QueryWeights(point_m=np.array(x, float), what=what, weights=w, offset_m=off, rank=rank,
                                        W_by_pattern=W, C_by_pattern=C, lost_by_pattern=lost)
        k, angle = None, None
        if len(chosen) == 2:
            near, far = P[0], P[1]
            line = (far - near) / np.linalg.norm(far - near)
            # lever ratio along the line: distances of the two units from the joint's foot point
            foot = near + line * ((np.zeros(3) - near) @ line)
            dn, df = np.linalg.norm(near - foot), np.linalg.norm(far - foot)
            k = float(df / dn) if dn > 0 else float("inf")
            to_joint = -near
            if np.linalg.norm(to_joint) > 0:
                cosang = abs(to_joint @ line) / np.linalg.norm(to_joint)
                angle = float(np.degrees(np.arccos(np.clip(cosang, -1, 1))))
            else:
                angle = 0.0
        plan_mode = "single" if len(chosen) == 1 else ("dual" if len(chosen) == 2 else "rigid")
        plans[seg] = SegmentPlan(segment=seg, mode=plan_mode, unit_names=tuple(u.name for u in chosen),
                                 unit_index=np.array([u.index for u in chosen]), positions_m=P, R_segment_unit=R,
                                 k=k, queries=queries, line_angle_deg=angle)
    return plans


def _cov(noise_cov_g2, name):
    if noise_cov_g2 is None or name not in noise_cov_g2:
        return np.eye(3) * DEFAULT_NOISE_G ** 2
    try:
        c = np.asarray(noise_cov_g2[name], float)
    except (TypeError, ValueError):
        raise SeparationError(f"noise_cov_g2['{name}'] must be numbers (a (3, 3) covariance in g^2), "
                              f"got {noise_cov_g2[name]!r}") from None
    if not np.all(np.isfinite(c)):
        raise SeparationError(f"noise_cov_g2['{name}'] has non-finite values: {c.tolist()}")
    if c.shape == ():
        return np.eye(3) * float(c)
    if c.shape == (3,):
        return np.diag(c)
    if c.shape != (3, 3):
        raise SeparationError(f"noise_cov_g2['{name}'] must be a (3, 3) covariance in g^2 (in the unit's "
                              f"frame), got shape {c.shape}; e.g. (0.005**2) * numpy.eye(3) for 5 mg noise")
    if not np.allclose(c, c.T, atol=1e-15) or np.linalg.eigvalsh(c).min() < -1e-15:
        raise SeparationError(f"noise_cov_g2['{name}'] must be symmetric positive semi-definite, got {c.tolist()}")
    return c
