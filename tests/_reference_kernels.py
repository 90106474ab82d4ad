"""Frozen copies of the closed-form kernels as they were before the speed work (commit b0230ff), kept as
the reference that ``tests/test_fastpath.py`` compares the optimised code with (to 1e-12).  Not used by
the library."""

from __future__ import annotations

import math

import numpy as np

from accmocap.angles.solve import (FLAG_AMBIGUOUS, FLAG_NO_DATA, FLAG_OUT_OF_LIMITS, FLAG_SINGULAR,
                                   FLAG_UNIT_EXCLUDED)
from accmocap.fuse.fusion import VAR_CAP_RAD2, SegmentFusion, check_mode, DEFAULT_MODE
from accmocap.kinematics.rotations import AXIS_INDEX

_E = np.eye(3)
_BRANCH_SIGN = np.array([1.0, -1.0])
_NEXT = {0: (1, 2), 1: (2, 0), 2: (0, 1)}
_SHIFTS = 2 * np.pi * np.array([-1.0, 0.0, 1.0])
_PERM_SIGN = {("x", "y"): 1.0, ("y", "z"): 1.0, ("z", "x"): 1.0, ("y", "x"): -1.0, ("z", "y"): -1.0, ("x", "z"): -1.0}


def _angle_about(i, v_from, v_to):
    """Signed angle about the coordinate axis ``i`` (0, 1, 2 = x, y, z) turning the projection of
    v_from (..., 3) onto v_to (..., 3) (arrays broadcast); also the product of the projections' lengths.

    Written out per component: projecting on the plane normal to a coordinate axis drops that
    component, and ``(f x t) . e_i = f_j t_k - f_k t_j`` (i, j, k cyclic); the same numbers as the
    general vector form, without its ~15 small numpy calls."""
    j, k = _NEXT[i]
    fj, fk, tj, tk = v_from[..., j], v_from[..., k], v_to[..., j], v_to[..., k]
    s = fj * tk - fk * tj
    c = fj * tj + fk * tk
    return np.arctan2(s, c), np.sqrt((fj * fj + fk * fk) * (tj * tj + tk * tk))


def _unit_rows(v):
    """Rows of v (N, 3) scaled to unit length (zero rows stay zero)."""
    return v / np.maximum(np.sqrt(np.einsum("ni,ni->n", v, v)), 1e-300)[:, None]


def wrap_into_limits(q: np.ndarray, limits: np.ndarray, prev: np.ndarray | None = None) -> np.ndarray:
    """Shift angles (N, D) by multiples of 2 pi into ``limits`` (D, 2); nearest to the limits if none fits."""
    q = np.asarray(q, float)
    cands = q[..., None] + _SHIFTS                                        # (N, D, 3)
    lo, hi = limits[:, 0, None], limits[:, 1, None]                       # (D, 1), broadcast
    outside = np.maximum(lo - cands, 0) + np.maximum(cands - hi, 0)       # 0 inside
    if prev is not None:
        score = outside * 1e3 + np.abs(cands - prev[..., None])
    else:
        score = outside * 1e3 + np.abs(cands - q[..., None]) * 1e-6
    return q + 2 * np.pi * (np.argmin(score, axis=-1) - 1.0)   # = the chosen candidate, without take_along_axis


def _dist_to_limits(q, limits):
    return (np.maximum(limits[:, 0] - q, 0) + np.maximum(q - limits[:, 1], 0)).sum(axis=-1)


def solve_joint(joint: Joint, u_parent: np.ndarray, u_segment: np.ndarray, prev_q: np.ndarray | None,
                *, singular_deg: float = 10.0, hold: int | None = None):
    """Solve one joint's angles from a reference vector in both frames.

    Parameters
    ----------
    u_parent, u_segment : (N, 3) the reference vector in the parent and segment frames (any length;
        only the direction is used).
    prev_q : (ndof,) angles of the previous frame (radians) for continuity, or None.
    hold : for 3-DOF joints, the DOF held at zero (see :func:`held_dof`).

    Returns
    -------
    q : (N, ndof) radians; flags : (N,) int bit field (``FLAG_*``); branch : (N, 2, ndof) both candidates.
    """
    n = len(u_parent)
    uP = _unit_rows(u_parent)
    uS = _unit_rows(u_segment)
    lim = joint.limits_rad if joint.limits_rad is not None else np.tile([-np.inf, np.inf], (joint.ndof, 1))
    sing_sin = math.sin(math.radians(singular_deg))
    flags = np.zeros(n, dtype=np.int64)
    axes = joint.axes
    if joint.ndof == 3:
        h = 0 if hold is None else hold
        sub = axes[1:] if h == 0 else axes[:2]
    else:
        h, sub = None, axes
    if len(sub) == 1:
        q1, mag = _angle_about(AXIS_INDEX[sub[0]], uS, uP)
        flags |= np.where(mag < sing_sin ** 2, FLAG_SINGULAR, 0)
        cands = q1[:, None, None] * np.ones((1, 2, 1))
    else:
        a1, a2 = _E[AXIS_INDEX[sub[0]]], _E[AXIS_INDEX[sub[1]]]
        a3 = _E[3 - AXIS_INDEX[sub[0]] - AXIS_INDEX[sub[1]]] * _PERM_SIGN[(sub[0], sub[1])]   # a1 x a2
        c1 = uP @ a1
        c2 = uS @ a2
        c3 = np.sqrt(np.maximum(1.0 - c1 ** 2 - c2 ** 2, 0.0))
        # both branches at once: w is (N, 2 branches, 3)
        w = (c1[:, None, None] * a1 + c2[:, None, None] * a2
             + (_BRANCH_SIGN[None, :] * c3[:, None])[:, :, None] * a3)
        cands = np.empty((n, 2, 2))
        cands[:, :, 0], _ = _angle_about(AXIS_INDEX[sub[0]], w, uP[:, None, :])
        cands[:, :, 1], _ = _angle_about(AXIS_INDEX[sub[1]], uS[:, None, :], w)
        # sensitivity: q1 is ill-determined where u_P // a1, q2 where u_S // a2, and both where the two
        # branches meet (w in the a1-a2 plane, c3 -> 0: d c3 / d c = -c / c3 grows without bound).  For a
        # root joint with u_P = up, c1 = 0 and c3 = sin2, so for zx all three say cos(alpha) -> 0.
        sin1 = np.sqrt(np.maximum(1 - c1 ** 2, 0))   # np.maximum: same values as np.clip, less overhead
        sin2 = np.sqrt(np.maximum(1 - c2 ** 2, 0))
        flags |= np.where((sin1 < sing_sin) | (sin2 < sing_sin) | (c3 < sing_sin), FLAG_SINGULAR, 0)
    if h is not None:  # put the held DOF back at zero
        full = np.zeros((n, 2, 3))
        idx = [1, 2] if h == 0 else [0, 1]
        full[:, :, idx] = cands
        cands = full
    # wrap each candidate into the limits
    cands = wrap_into_limits(cands.reshape(2 * n, joint.ndof), lim).reshape(n, 2, joint.ndof)
    d = _dist_to_limits(cands, lim)   # (N, 2)
    in_lim = d <= 1e-12
    same = np.max(np.abs(cands[:, 0] - cands[:, 1]), axis=1) < 1e-9
    choice = np.where(in_lim[:, 0], 0, np.where(in_lim[:, 1], 1, np.argmin(d, axis=1)))
    flags |= np.where(~in_lim.any(axis=1), FLAG_OUT_OF_LIMITS, 0)
    ambiguous = in_lim.all(axis=1) & ~same
    flags |= np.where(ambiguous, FLAG_AMBIGUOUS, 0)
    q = cands[np.arange(n), choice]
    if ambiguous.any():
        # continuity with the previous frame: sequential over the ambiguous samples only
        for i in np.nonzero(ambiguous)[0]:
            p = q[i - 1] if i > 0 else (None if prev_q is None else np.asarray(prev_q, float))
            if p is None:
                continue  # very first frame: keep the '+' branch
            dd = np.abs(_wrap_pi(cands[i] - p)).sum(axis=1)
            q[i] = cands[i, int(np.argmin(dd))]
    return q, flags, cands


def _wrap_pi(x):
    return (x + np.pi) % (2 * np.pi) - np.pi


def _sub_axes(joint: Joint, hold: int | None):
    """The axes the solver really solves, and their DOF indices in the joint."""
    if joint.ndof == 3:
        h = 0 if hold is None else hold
        return (joint.axes[1:], [1, 2]) if h == 0 else (joint.axes[:2], [0, 1])
    return joint.axes, list(range(joint.ndof))


def _cross_axis(i: int, v: np.ndarray) -> np.ndarray:
    """``e_i x v`` for a coordinate axis e_i and vectors v (N, 3), without a general cross product."""
    j, k = (i + 1) % 3, (i + 2) % 3
    out = np.zeros_like(v)
    out[:, j] = -v[:, k]
    out[:, k] = v[:, j]
    return out


def _rot_t(i: int, angle: np.ndarray, v: np.ndarray, cs=None) -> np.ndarray:
    """``R_ei(angle)^T v`` (N, 3) for a coordinate axis e_i, without building matrices
    (``cs``: precomputed ``(cos(angle), sin(angle))``)."""
    j, k = (i + 1) % 3, (i + 2) % 3
    c, s = (np.cos(angle), np.sin(angle)) if cs is None else cs
    out = v.copy()
    out[:, j] = c * v[:, j] + s * v[:, k]
    out[:, k] = -s * v[:, j] + c * v[:, k]
    return out


def _project_rows(J, u, norm):
    """J (N, m, 3) -> J (I - u u^T) / |u| for unit u (N, 3)."""
    Ju = J[:, :, 0] * u[:, 0:1] + J[:, :, 1] * u[:, 1:2] + J[:, :, 2] * u[:, 2:3]
    J = J - Ju[:, :, None] * u[:, None, :]
    J *= (1.0 / norm)[:, None, None]
    return J


def angle_jacobian(joint: Joint, u_parent: np.ndarray, u_segment: np.ndarray, q: np.ndarray,
                   hold: int | None = None, *, reg: float = 1e-12):
    """Analytic ``(J_P, J_S)``, each (N, ndof, 3), radians per unit of the input vectors.

    Parameters
    ----------
    u_parent, u_segment : (N, 3) the reference vector in the parent and segment frames (any length).
    q : (N, ndof) the solved angles (radians); only used to know the branch of a 2-DOF solution.
    hold : the held DOF of a 3-DOF joint (as given to ``solve_joint``).
    reg : regularisation added to each squared denominator (dimensionless).
    """
    uP = np.asarray(u_parent, float)
    uS = np.asarray(u_segment, float)
    q = np.asarray(q, float)
    n = len(uP)
    nP = np.sqrt(np.maximum(np.einsum("ni,ni->n", uP, uP), 1e-300))
    nS = np.sqrt(np.maximum(np.einsum("ni,ni->n", uS, uS), 1e-300))
    P = uP / nP[:, None]
    S = uS / nS[:, None]
    sub, idx = _sub_axes(joint, hold)
    m = len(sub)
    JP = np.zeros((n, m, 3))
    JS = np.zeros((n, m, 3))
    if m == 1:
        i = AXIS_INDEX[sub[0]]
        cP, cS = P[:, i], S[:, i]
        JP[:, 0] = _cross_axis(i, P) / (1.0 - cP ** 2 + reg)[:, None]
        JS[:, 0] = -_cross_axis(i, S) / (1.0 - cS ** 2 + reg)[:, None]
    else:
        i1, i2 = AXIS_INDEX[sub[0]], AXIS_INDEX[sub[1]]
        a3 = np.cross(_E[i1], _E[i2])
        i3 = int(np.argmax(np.abs(a3)))
        c1, c2 = P[:, i1], S[:, i2]
        w3 = _rot_t(i1, q[:, idx[0]], P)[:, i3] * a3[i3]                      # (R_a1(q1)^T P) . a3
        sign = np.where(w3 >= 0, 1.0, -1.0)
        c3 = sign * np.sqrt(np.clip(1.0 - c1 ** 2 - c2 ** 2, 0.0, None) + reg)
        d1 = 1.0 - c1 ** 2 + reg
        d2 = 1.0 - c2 ** 2 + reg
        k = c1 * c2 / c3
        JP[:, 0] = _cross_axis(i1, P) / d1[:, None]
        JP[:, 0, i1] += k / d1
        JS[:, 0, i2] = 1.0 / c3
        JP[:, 1, i1] = 1.0 / c3
        JS[:, 1] = -_cross_axis(i2, S) / d2[:, None]
        JS[:, 1, i2] += k / d2
    # through the normalisation: J_raw = J_hat (I - u u^T) / |u|
    JP = _project_rows(JP, P, nP)
    JS = _project_rows(JS, S, nS)
    if m == joint.ndof:
        return JP, JS
    J_P = np.zeros((n, joint.ndof, 3))
    J_S = np.zeros((n, joint.ndof, 3))
    J_P[:, idx] = JP
    J_S[:, idx] = JS
    return J_P, J_S


def angle_gain2(joint: Joint, u_parent: np.ndarray, u_segment: np.ndarray, q: np.ndarray,
                hold: int | None = None, *, reg: float = 1e-12):
    """Squared row norms of ``(J_P, J_S)``, (N, ndof) each, from closed forms that stay large at a
    singularity (where the projected Jacobian itself can collapse to 0 because the direction of
    the sensitivity is undefined).  Away from singularities they equal ``(J**2).sum(-1)``.

    Closed forms (for unit vectors; divide by ``|u|^2``): 1 DOF ``1/(1 - (P.a)^2)`` and
    ``1/(1 - (S.a)^2)``; 2 DOF, ``k2 = c1^2 c2^2 / c3^2``:
    ``|dq1/dP|^2 = (1 + k2)/(1 - c1^2)``, ``|dq1/dS|^2 = (1 - c2^2)/c3^2``,
    ``|dq2/dP|^2 = (1 - c1^2)/c3^2``, ``|dq2/dS|^2 = (1 + k2)/(1 - c2^2)``.
    Used to floor propagated variances: ``var_k >= lambda_min(Q) |J_k|^2`` (see :mod:`accmocap.fuse`).
    """
    uP = np.asarray(u_parent, float)
    uS = np.asarray(u_segment, float)
    n2P = np.maximum(np.einsum("ni,ni->n", uP, uP), 1e-300)
    n2S = np.maximum(np.einsum("ni,ni->n", uS, uS), 1e-300)
    P = uP / np.sqrt(n2P)[:, None]
    S = uS / np.sqrt(n2S)[:, None]
    sub, idx = _sub_axes(joint, hold)
    n = len(uP)
    gP = np.zeros((n, joint.ndof))
    gS = np.zeros((n, joint.ndof))
    if len(sub) == 1:
        i = AXIS_INDEX[sub[0]]
        gP[:, idx[0]] = 1.0 / (1.0 - P[:, i] ** 2 + reg)
        gS[:, idx[0]] = 1.0 / (1.0 - S[:, i] ** 2 + reg)
    else:
        c1, c2 = P[:, AXIS_INDEX[sub[0]]], S[:, AXIS_INDEX[sub[1]]]
        c3sq = np.clip(1.0 - c1 ** 2 - c2 ** 2, 0.0, None) + reg
        d1 = 1.0 - c1 ** 2 + reg
        d2 = 1.0 - c2 ** 2 + reg
        k2 = c1 ** 2 * c2 ** 2 / c3sq
        gP[:, idx[0]] = (1.0 + k2) / d1
        gS[:, idx[0]] = d2 / c3sq
        gP[:, idx[1]] = d1 / c3sq
        gS[:, idx[1]] = (1.0 + k2) / d2
    return gP / n2P[:, None], gS / n2S[:, None]


# ---- accmocap/fuse/fusion.py
def inv_small(A: np.ndarray) -> np.ndarray:
    """Inverse of (..., d, d) matrices for d = 1, 2, 3 by closed forms (vectorised, no LAPACK loop)."""
    d = A.shape[-1]
    if d == 1:
        return 1.0 / A
    if d == 2:
        a, b, c, e = A[..., 0, 0], A[..., 0, 1], A[..., 1, 0], A[..., 1, 1]
        det = a * e - b * c
        out = np.empty_like(A)
        out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = e, -b, -c, a
        return out / det[..., None, None]
    if d == 3:
        C = np.empty_like(A)
        C[..., 0, 0] = A[..., 1, 1] * A[..., 2, 2] - A[..., 1, 2] * A[..., 2, 1]
        C[..., 0, 1] = A[..., 0, 2] * A[..., 2, 1] - A[..., 0, 1] * A[..., 2, 2]
        C[..., 0, 2] = A[..., 0, 1] * A[..., 1, 2] - A[..., 0, 2] * A[..., 1, 1]
        C[..., 1, 0] = A[..., 1, 2] * A[..., 2, 0] - A[..., 1, 0] * A[..., 2, 2]
        C[..., 1, 1] = A[..., 0, 0] * A[..., 2, 2] - A[..., 0, 2] * A[..., 2, 0]
        C[..., 1, 2] = A[..., 0, 2] * A[..., 1, 0] - A[..., 0, 0] * A[..., 1, 2]
        C[..., 2, 0] = A[..., 1, 0] * A[..., 2, 1] - A[..., 1, 1] * A[..., 2, 0]
        C[..., 2, 1] = A[..., 0, 1] * A[..., 2, 0] - A[..., 0, 0] * A[..., 2, 1]
        C[..., 2, 2] = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
        det = A[..., 0, 0] * C[..., 0, 0] + A[..., 0, 1] * C[..., 1, 0] + A[..., 0, 2] * C[..., 2, 0]
        return C / det[..., None, None]
    return np.linalg.inv(A)


def _sandwich(J, Q):
    """``J Q J^T`` for J (N, a, b) and a symmetric Q (b, b) or (N, b, b), by explicit sums over the
    small axes (several times faster than einsum or stacked matmul for b <= 3, and no BLAS threads)."""
    b = J.shape[-1]
    cols = [J[:, :, i] for i in range(b)]
    Qc = (lambda i, j: Q[i, j]) if Q.ndim == 2 else (lambda i, j: Q[:, i, j][:, None])
    V = 0.0
    for j in range(b):
        JQj = cols[0] * Qc(0, j)
        for i in range(1, b):
            JQj = JQj + cols[i] * Qc(i, j)
        V = V + JQj[:, :, None] * cols[j][:, None, :]
    return V


def _fuse_readings(v_seg, Q_seg, valid):
    """fuse_readings plus the smallest eigenvalue (N,) of the fused covariance."""
    n, k, _ = v_seg.shape
    valid = np.asarray(valid, bool)
    Qinv = inv_small(Q_seg)
    lam = np.zeros(n)
    count = valid.sum(axis=1)
    v = np.zeros((n, 3))
    Q = np.zeros((n, 3, 3))
    if valid.all():
        patterns, inverse = np.ones((1, k), bool), None
    else:
        codes = valid.astype(np.int64) @ (1 << np.arange(k, dtype=np.int64))
        ucodes, inverse = np.unique(codes, return_inverse=True)
        patterns = ((ucodes[:, None] >> np.arange(k)) & 1).astype(bool)
    for p, pat in enumerate(patterns):
        if not pat.any():
            continue
        Qf = inv_small(Qinv[pat].sum(axis=0))
        sel = slice(None) if inverse is None else (inverse == p)
        acc = 0.0
        for u in np.nonzero(pat)[0]:
            W = Qf @ Qinv[u]
            x = v_seg[sel, u]
            acc = acc + x[:, 0:1] * W[:, 0] + x[:, 1:2] * W[:, 1] + x[:, 2:3] * W[:, 2]
        v[sel] = acc
        Q[sel] = Qf
        lam[sel] = np.linalg.eigvalsh(Qf)[0]
    return v, Q, count, lam


def fuse_information(x: np.ndarray, V: np.ndarray, valid: np.ndarray):
    """The seed's eq. 18-19 for K estimates of the same d angles.

    x : (N, K, d) each unit's angles (already on one branch, unwrapped to one another), radians;
    V : (N, K, d, d) their covariances, rad^2; valid : (N, K) bool (False: weight zero; at least one
    True per sample).  Returns ``(x_fused (N, d), V_fused (N, d, d), W (N, K, d, d))`` with
    ``W_i = (sum_j V_j^-1)^-1 V_i^-1``.
    """
    d = x.shape[-1]
    scale = np.trace(V, axis1=-2, axis2=-1)[..., None, None] / d
    Vinv = inv_small(V + (1e-12 * scale + 1e-300) * np.eye(d))
    ok = np.asarray(valid, bool) & np.isfinite(Vinv).all(axis=(-2, -1))
    Vinv = np.where(ok[..., None, None], Vinv, 0.0)
    Vf = inv_small(Vinv.sum(axis=1))
    W = np.einsum("nij,nkjl->nkil", Vf, Vinv)
    xf = np.einsum("nkij,nkj->ni", W, x)
    return xf, Vf, W


def _fold_flags(joint, uP, v, hold, singular_deg):
    """FLAG_SINGULAR where a 2-DOF solution is near the fold (c3 small: the two branches merge)."""
    sub, _ = _sub_axes(joint, hold)
    if len(sub) < 2:
        return 0
    a1, a2 = _E[AXIS_INDEX[sub[0]]], _E[AXIS_INDEX[sub[1]]]
    P = uP / np.linalg.norm(uP, axis=1, keepdims=True)
    S = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)
    c3sq = 1.0 - P[:, AXIS_INDEX[sub[0]]] ** 2 - S[:, AXIS_INDEX[sub[1]]] ** 2
    return np.where(c3sq < np.sin(np.radians(singular_deg)) ** 2, FLAG_SINGULAR, 0)


def _cap(V):
    """Scale rows/columns so that no variance exceeds VAR_CAP_RAD2 (correlations kept)."""
    dg = np.diagonal(V, axis1=-2, axis2=-1)
    if np.all(dg <= VAR_CAP_RAD2) and np.isfinite(V).all():
        return V
    V = np.where(np.isfinite(V), V, VAR_CAP_RAD2)
    dg = np.diagonal(V, axis1=-2, axis2=-1)
    s = np.sqrt(np.minimum(1.0, VAR_CAP_RAD2 / np.maximum(dg, 1e-300)))
    return V * s[..., :, None] * s[..., None, :]


def _floor_and_cap(V, floor, fix):
    """Raise each variance to at least ``floor`` (N, d) (diagonal increments keep V PSD), then cap."""
    floor = floor.copy()
    floor[:, fix] = 0.0
    dg = np.diagonal(V, axis1=1, axis2=2)
    V = V + np.eye(V.shape[-1]) * np.maximum(floor - dg, 0.0)[:, None, :]
    return _cap(V)


def _hold_previous(q, missing, prev):
    """Rows flagged missing take the last good row before them (or ``prev``, or zeros); vectorised."""
    n = len(q)
    last_good = np.maximum.accumulate(np.where(missing, -1, np.arange(n)))
    start = np.zeros(q.shape[1]) if prev is None else np.asarray(prev, float)
    return np.where(missing[:, None], np.where(last_good[:, None] >= 0, q[np.maximum(last_good, 0)], start), q)


def fuse_segment(joint: Joint, u_parent: np.ndarray, v_seg: np.ndarray, Q_seg: np.ndarray, valid: np.ndarray,
                 prev_q: np.ndarray | None = None, *, cov_u_parent: np.ndarray | None = None,
                 mode: str = DEFAULT_MODE, hold: int | None = None, singular_deg: float = 10.0,
                 fixed_dofs=(), need_reference: bool = True) -> SegmentFusion:
    """Fuse a segment's units and solve its joint, with the angles' covariance.

    Parameters
    ----------
    joint : the joint that moves the segment.
    u_parent : (N, 3) the reference vector ("up", or gravity minus joint acceleration) in the parent frame.
    v_seg : (N, K, 3) the K units' readings rotated into the segment frame, g (NaN allowed where invalid).
    Q_seg : (K, 3, 3) the units' reading covariances in the segment frame, g^2.
    valid : (N, K) bool; a unit with False is left out of that sample.
    prev_q : (ndof,) the previous frame's angles (branch continuity), or None.
    cov_u_parent : (N, 3, 3) covariance of ``u_parent`` (from the parent's estimate), or None (exact).
    mode : ``"measurement"`` or ``"information"`` (see the module docstring).
    hold : held DOF of a 3-DOF joint; fixed_dofs : DOF indices (within the joint) that the reference
        vector cannot observe: their Jacobian rows are zeroed (reported elsewhere as NaN).
    need_reference : False for a segment without children: ``u_seg`` and ``cov_u_seg`` are then None.
    """
    check_mode(mode)
    v_seg = np.asarray(v_seg, float)
    n, k, _ = v_seg.shape
    d = joint.ndof
    valid = np.asarray(valid, bool) & np.isfinite(v_seg).all(axis=2)
    count = valid.sum(axis=1)
    none = count == 0
    use = valid.copy()
    use[none, 0] = True                       # defined arithmetic where nothing is valid; overwritten below
    vv = np.where(use[..., None], v_seg, 0.0)
    if none.any():
        vv[none, 0] = u_parent[none]
    uP = np.asarray(u_parent, float)
    uP = uP / np.linalg.norm(uP, axis=1, keepdims=True)
    v, Qf, _, lam = _fuse_readings(vv, Q_seg, use)
    free = [i for i in range(d) if i not in set(fixed_dofs) and not (d == 3 and i == (0 if hold is None else hold))]
    fix = [i for i in range(d) if i not in free]
    lim = joint.limits_rad if joint.limits_rad is not None else np.tile([-np.inf, np.inf], (d, 1))
    if mode == "measurement":
        q, flags, _ = solve_joint(joint, uP, v, prev_q, singular_deg=singular_deg, hold=hold)
        JP, JS = angle_jacobian(joint, uP, v, q, hold)
        JP[:, fix] = 0.0
        JS[:, fix] = 0.0
        V_own = _sandwich(JS, Qf)
    else:
        sols = []
        for u in range(k):
            vk = np.where(use[:, u, None], vv[:, u], v)
            sols.append((vk,) + solve_joint(joint, uP, vk, prev_q, singular_deg=singular_deg, hold=hold))
        first = np.argmax(use, axis=1)
        ref = np.stack([s[1] for s in sols], axis=1)[np.arange(n), first]            # (N, d)
        ref_flags = np.stack([s[2] for s in sols], axis=1)[np.arange(n), first]
        xs = np.empty((n, k, d))
        Vs = np.empty((n, k, len(free), len(free)))
        JPs = np.empty((n, k, d, 3))
        Qsk = Q_seg
        lam_k = np.linalg.eigvalsh(Q_seg)[:, 0]
        for u, (vk, _, _, cands) in enumerate(sols):
            dist = np.abs(_wrap_pi(cands - ref[:, None])).sum(axis=2)
            xk = cands[np.arange(n), np.argmin(dist, axis=1)]
            xk = ref + _wrap_pi(xk - ref)
            JPk, JSk = angle_jacobian(joint, uP, vk, xk, hold)
            JPk[:, fix] = 0.0
            xs[:, u] = xk
            JPs[:, u] = JPk
            Vk = _floor_and_cap(_sandwich(JSk, Qsk[u]), lam_k[u] * angle_gain2(joint, uP, vk, xk, hold)[1], fix)
            Vs[:, u] = Vk[:, free][:, :, free]
        xf, Vf, W = fuse_information(xs[:, :, free], Vs, use)
        x = ref.copy()
        x[:, free] = xf
        q = wrap_into_limits(x, lim, prev=None)
        dl = (np.maximum(lim[:, 0] - q, 0) + np.maximum(q - lim[:, 1], 0)).sum(axis=1)
        flags = (ref_flags & (FLAG_AMBIGUOUS | FLAG_SINGULAR)) | np.where(dl > 1e-12, FLAG_OUT_OF_LIMITS, 0)
        V_own = np.zeros((n, d, d))
        V_own[:, np.ix_(free, free)[0], np.ix_(free, free)[1]] = Vf
        JP = np.zeros((n, d, 3))
        JP[:, free] = np.einsum("nkij,nkjl->nil", W, JPs[:, :, free])
    flags = flags | _fold_flags(joint, uP, v, hold, singular_deg)
    # floor: var_k >= lambda_min(Q) |J_k|^2 holds for the true Jacobian; the closed-form gains keep it
    # large at a singular point, where the projected (regularised) Jacobian can collapse to zero.
    V_own = _floor_and_cap(V_own, lam[:, None] * angle_gain2(joint, uP, v, q, hold)[1], fix)
    if cov_u_parent is not None:
        V = _cap(V_own + _sandwich(JP, cov_u_parent))
    else:
        V = V_own
    flags = flags | np.where(count < k, FLAG_UNIT_EXCLUDED, 0)
    if none.any():
        q = _hold_previous(q, none, prev_q)
        V = V.copy()
        V[none] = np.eye(d) * VAR_CAP_RAD2
        V_own = V_own.copy()
        V_own[none] = np.eye(d) * VAR_CAP_RAD2
        flags = np.where(none, flags | FLAG_NO_DATA, flags)
    norm_g = np.sqrt(np.einsum("ni,ni->n", v, v))
    if not need_reference:
        return SegmentFusion(q, V, flags.astype(np.int64), count, norm_g, None, None)
    u_seg, M_P, M_q = reference_jacobian(joint, uP, q)
    M_q[:, :, fix] = 0.0
    cov_u = _sandwich(M_q, V_own)
    if cov_u_parent is not None:
        B = M_P + np.einsum("nik,nkj->nij", M_q, JP)
        cov_u = cov_u + _sandwich(B, cov_u_parent)
    return SegmentFusion(q, V, flags.astype(np.int64), count, norm_g, u_seg, cov_u)


def reference_jacobian(joint: Joint, u_parent: np.ndarray, q: np.ndarray):
    """``u_seg = R_parent_segment(q)^T u_P`` (N, 3) and its derivatives.

    Returns ``(u_seg, M_P, M_q)``: ``M_P = R^T`` (N, 3, 3) = d u_seg / d u_P and ``M_q`` (N, 3, ndof)
    = d u_seg / d q, with ``d/dq_k = -(R_{k+1} .. R_m)^T (a_k x (R_1 .. R_k)^T u_P)``.  Used to carry a
    segment's reference vector (and its covariance) to its children.
    """
    q = np.asarray(q, float)
    n = len(q)
    ax = [AXIS_INDEX[a] for a in joint.axes]
    cs = [(np.cos(q[:, k]), np.sin(q[:, k])) for k in range(joint.ndof)]
    x = np.asarray(u_parent, float)
    M_q = np.zeros((n, 3, joint.ndof))
    cols = []
    for k, i in enumerate(ax):
        x = _rot_t(i, None, x, cs[k])
        cols.append(-_cross_axis(i, x))
    for k in range(joint.ndof):
        c = cols[k]
        for r in range(k + 1, joint.ndof):
            c = _rot_t(ax[r], None, c, cs[r])
        M_q[:, :, k] = c
    # M_P = R^T = R_am^T ... R_a1^T: rotate the three columns of the identity at once
    M_P = np.broadcast_to(np.eye(3), (n, 3, 3))
    for k, i in enumerate(ax):
        j2, k2 = (i + 1) % 3, (i + 2) % 3
        c, s = cs[k][0][:, None], cs[k][1][:, None]
        new = M_P.copy()
        new[:, j2] = c * M_P[:, j2] + s * M_P[:, k2]
        new[:, k2] = -s * M_P[:, j2] + c * M_P[:, k2]
        M_P = new
    return x, M_P, M_q
