"""Joint angles from one reference vector seen in two frames (seed eq. 10-11 and 49-51).

A joint with ``R_parent_segment(q)`` maps a vector ``u`` known in the parent frame (``u_P``) to
its coordinates in the segment frame: ``u_S = R_parent_segment(q)^T u_P``.  For gravity,
``u`` is "up"; along a chain (seed section V) it is the carried joint acceleration plus gravity.

* 1 DOF about axis ``a``: ``q`` is the angle about ``a`` from ``u_S`` to ``u_P`` (projected on the
  plane normal to ``a``).  Singular where ``u_P`` is parallel to ``a``.
* 2 DOF ``R_a1(q1) R_a2(q2)`` (a1 and a2 perpendicular coordinate axes): the intermediate vector
  ``w = R_a1(q1)^T u_P = R_a2(q2) u_S`` has ``w.a1 = u_P.a1``, ``w.a2 = u_S.a2`` and
  ``w.a3 = +-sqrt(1 - ...)`` (a3 = a1 x a2): two solutions.  For ``zx`` with ``u_P = y`` this is the
  corrected seed eq. 10-11, ``beta = atan2(-f_z, f_y)``, ``alpha = atan2(f_x, f_y cos(beta) - f_z sin(beta))``
  (the ``+`` branch).  ``q2`` is singular where ``u_S`` is parallel to ``a2`` (``cos(alpha) = 0`` for zx).
* 3 DOF: one reference vector fixes only two; one DOF is held at zero (reported at load).

Branches: the solution inside the joint's limits; if both are, the one closer to the previous
frame (flag ``AMBIGUOUS``).  Each angle is wrapped by multiples of 2 pi into its limits.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ..flags import (FLAG_AMBIGUOUS, FLAG_DISAGREE, FLAG_DRIFT, FLAG_MOTION, FLAG_NAMES, FLAG_NO_DATA,  # noqa: F401
                     FLAG_OUT_OF_LIMITS, FLAG_RESET, FLAG_SINGULAR, FLAG_UNIT_EXCLUDED)          # (re-exported)
from ..kinematics.rotations import AXIS_INDEX
from ..model.body import Joint

__all__ = ["FLAG_SINGULAR", "FLAG_AMBIGUOUS", "FLAG_OUT_OF_LIMITS", "FLAG_UNIT_EXCLUDED", "FLAG_NO_DATA",
           "FLAG_MOTION", "FLAG_RESET", "FLAG_DISAGREE", "FLAG_DRIFT", "FLAG_NAMES", "solve_joint", "wrap_into_limits", "wrap_pi", "held_dof"]

_E = np.eye(3)
TINY = 1e-300
"""Floor of a squared norm before a division (a zero vector stays zero instead of giving NaN)."""
IN_LIMITS_TOL_RAD = 1e-12
"""An angle this close outside its limits counts as inside (roundoff of the wrap by 2 pi)."""
_BRANCHES = np.array([1.0, -1.0])       # the sign of c3 on the '+' and '-' branch
_NEXT = {0: (1, 2), 1: (2, 0), 2: (0, 1)}
_SHIFTS = 2 * np.pi * np.array([-1.0, 0.0, 1.0])
_PERM_SIGN = {("x", "y"): 1.0, ("y", "z"): 1.0, ("z", "x"): 1.0, ("y", "x"): -1.0, ("z", "y"): -1.0, ("x", "z"): -1.0}


def _angle_about(i, v_from, v_to):
    """Signed angle about the coordinate axis ``i`` (0, 1, 2 = x, y, z) turning the projection of
    v_from (..., 3) onto v_to (..., 3) (arrays broadcast); also the product of the projections' lengths.

    Projecting on the plane normal to a coordinate axis drops that component, so with (i, j, k)
    cyclic the angle is ``atan2((f x t) . e_i, f_perp . t_perp) = atan2(f_j t_k - f_k t_j, f_j t_j + f_k t_k)``."""
    j, k = _NEXT[i]
    fj, fk, tj, tk = v_from[..., j], v_from[..., k], v_to[..., j], v_to[..., k]
    s = fj * tk - fk * tj
    c = fj * tj + fk * tk
    return np.arctan2(s, c), np.sqrt((fj * fj + fk * fk) * (tj * tj + tk * tk))


def sq_norms(v):
    """``|v|^2`` (N,) of rows of v (N, 3): the one sum every kernel here uses (pass it on, via
    ``sq_norms=``, to compute it once per vector)."""
    return np.einsum("ni,ni->n", v, v)


def _unit_rows(v, n2=None):
    """Rows of v (N, 3) scaled to unit length (zero rows stay zero); n2: their squared norms, if known."""
    return v / np.maximum(np.sqrt(sq_norms(v) if n2 is None else n2), TINY)[:, None]


def held_dof(joint: Joint, up_parent: np.ndarray) -> int | None:
    """Index of the DOF a 3-DOF joint holds at zero (first if its axis is vertical, else last)."""
    if joint.ndof < 3:
        return None
    a1 = joint.axis_vectors[0]          # in the parent frame (the coordinate axis for a letter joint)
    return 0 if abs(a1 @ up_parent) > 0.99 else 2


class JointPlan:
    """The constants of one joint (and held DOF) that every kernel here needs: worked out once per
    (joint, hold) by :func:`joint_plan`, not on every call (a streaming frame calls each kernel once
    per joint, where this bookkeeping cost as much as the arithmetic).

    ndof; lim (ndof, 2) limits (radians, +-inf where the joint has none), lo, hi its columns;
    h: the held DOF (3 DOF) or None; sub: the axes really solved and idx their DOF indices;
    ax: the coordinate index of every axis, ax_sub those of ``sub``; for two solved axes i1, i2, i3
    (a3 = a1 x a2 = ps e_i3) and the cyclic successors next1, next2 of i1, i2.
    """

    __slots__ = ("ndof", "lim", "lo", "hi", "h", "sub", "idx", "ax", "ax_sub", "i1", "i2", "i3", "ps",
                 "next1", "next2", "framed", "C", "FtC", "zero_first")

    def __init__(self, joint: Joint, hold: int | None):
        d = joint.ndof
        self.ndof = d
        lim = (np.array(joint.limits_rad, float) if joint.limits_rad is not None
               else np.tile([-np.inf, np.inf], (d, 1)))
        lim.setflags(write=False)
        self.lim, self.lo, self.hi = lim, lim[:, 0], lim[:, 1]
        axes = joint.axes
        if d == 3:
            self.h = 0 if hold is None else hold
            self.sub, self.idx = (axes[1:], [1, 2]) if self.h == 0 else (axes[:2], [0, 1])
        else:
            self.h, self.sub, self.idx = None, axes, list(range(d))
        self.ax = [AXIS_INDEX[a] for a in axes]
        # a joint about vectors or with a frame rotation is solved in its axes frame: u_P -> C^T u_P,
        # u_S -> C^T F u_S (rows: u_P C, u_S F^T C); plain joints skip it (the same numbers as before)
        C, F = np.asarray(joint.R_parent_axes), np.asarray(joint.frame_rotation)
        self.framed = not (np.array_equal(C, _E) and np.array_equal(F, _E))
        self.C, self.FtC = C, F.T @ C
        self.zero_first = getattr(joint, "branch", "plus") == "nearest-zero"
        self.ax_sub = [AXIS_INDEX[a] for a in self.sub]
        self.i1 = self.i2 = self.i3 = self.ps = self.next1 = self.next2 = None
        if len(self.sub) == 2:
            self.i1, self.i2 = self.ax_sub
            self.i3 = 3 - self.i1 - self.i2
            self.ps = _PERM_SIGN[(self.sub[0], self.sub[1])]
            self.next1, self.next2 = _NEXT[self.i1], _NEXT[self.i2]


@functools.lru_cache(maxsize=1024)
def joint_plan(joint: Joint, hold: int | None = None) -> JointPlan:
    """The cached :class:`JointPlan` of a joint (joints are immutable and hashed by identity)."""
    return JointPlan(joint, hold)


def wrap_into_limits(q: np.ndarray, limits: np.ndarray, prev: np.ndarray | None = None) -> np.ndarray:
    """Shift angles (N, D) by multiples of 2 pi into ``limits`` (D, 2); nearest to the limits if none fits.

    Each angle is scored for the shifts -2 pi, 0, +2 pi: ``1e3 *`` its distance outside the limits,
    plus its distance to ``prev`` (or, without ``prev``, ``1e-6 *`` the size of the shift); the lowest
    score wins, the smaller shift on a tie (a NaN angle stays NaN)."""
    q = np.asarray(q, float)
    lo, hi = limits[:, 0], limits[:, 1]                                   # (D,), broadcast
    if prev is None and ((q >= lo) & (q <= hi)).all():
        return q.copy()                               # every angle inside: the unshifted one scores 0
    shifted = q + 2 * np.pi * np.array([-1.0, 0.0, 1.0]).reshape((3,) + (1,) * q.ndim)   # (3, N, D)
    outside = np.maximum(lo - shifted, 0.0) + np.maximum(shifted - hi, 0.0)
    if prev is None:
        closeness = 1e-6 * np.abs(shifted - q)
    else:
        closeness = np.abs(shifted - np.asarray(prev, float))
    best = np.argmin(1e3 * outside + closeness, axis=0)       # 0, 1, 2: the shift -2 pi, 0, +2 pi
    return q + 2 * np.pi * (best - 1.0)


def _dist_to_limits(q, lo, hi):
    """Summed distance (...,) of the angles (..., D) outside their limits ``lo``, ``hi`` (D,)."""
    return (np.maximum(lo - q, 0.0) + np.maximum(q - hi, 0.0)).sum(axis=-1)


def solve_joint(joint: Joint, u_parent: np.ndarray, u_segment: np.ndarray, prev_q: np.ndarray | None,
                *, singular_deg: float = 10.0, hold: int | None = None, sq_norms=(None, None)):
    """Solve one joint's angles from a reference vector in both frames.

    Parameters
    ----------
    u_parent, u_segment : (N, 3) the reference vector in the parent and segment frames (any length;
        only the direction is used).
    prev_q : (ndof,) angles of the previous frame (radians) for continuity, or None.
    hold : for 3-DOF joints, the DOF held at zero (see :func:`held_dof`).
    sq_norms : ``(|u_parent|^2, |u_segment|^2)`` (N,) each from :func:`sq_norms`, where already known.

    Returns
    -------
    q : (N, ndof) radians; flags : (N,) int bit field (``FLAG_*``); branch : (N, 2, ndof) both candidates.
    """
    n = len(u_parent)
    plan = joint_plan(joint, hold)
    uP = _unit_rows(u_parent, sq_norms[0])
    uS = _unit_rows(u_segment, sq_norms[1])
    if plan.framed:
        uP, uS = uP @ plan.C, uS @ plan.FtC
    lim, lo, hi, d = plan.lim, plan.lo, plan.hi, plan.ndof
    sing_sin = math.sin(math.radians(singular_deg))
    h = plan.h
    if len(plan.ax_sub) == 1:
        q1, mag = _angle_about(plan.ax_sub[0], uS, uP)
        flags = np.where(mag < sing_sin ** 2, FLAG_SINGULAR, 0)
        if h is None:
            # one angle, both 'branches' the same: wrap once; no choice, no ambiguity
            q = wrap_into_limits(q1[:, None], lim)
            inside = _dist_to_limits(q, lo, hi) <= IN_LIMITS_TOL_RAD
            flags |= np.where(inside, 0, FLAG_OUT_OF_LIMITS)
            return q, flags, np.repeat(q[:, None, :], 2, axis=1)
        cands = q1[:, None, None] * np.ones((1, 2, 1))
    else:
        i1, i2, i3 = plan.i1, plan.i2, plan.i3
        c1 = uP[:, i1]
        c2 = uS[:, i2]
        s1sq = 1.0 - c1 ** 2
        s2sq = 1 - c2 ** 2
        c3 = np.sqrt(np.maximum(s1sq - c2 ** 2, 0.0))
        # the intermediate vector on both branches: w = c1 a1 + c2 a2 +- c3 a3, with a1 x a2 = ps e_i3
        w = np.zeros((n, 2, 3))
        w[:, :, i1] = c1[:, None]
        w[:, :, i2] = c2[:, None]
        w[:, :, i3] = c3[:, None] * (plan.ps * _BRANCHES)
        cands = np.empty((n, 2, 2))
        cands[:, :, 0] = _angle_about(i1, w, uP[:, None, :])[0]       # q1: about a1 from w to u_P
        cands[:, :, 1] = _angle_about(i2, uS[:, None, :], w)[0]       # q2: about a2 from u_S to w
        # sensitivity: q1 is ill-determined where u_P // a1, q2 where u_S // a2, and both where the two
        # branches meet (w in the a1-a2 plane, c3 -> 0: d c3 / d c = -c / c3 grows without bound).  For a
        # root joint with u_P = up, c1 = 0 and c3 = sin2, so for zx all three say cos(alpha) -> 0.
        sin1 = np.sqrt(np.maximum(s1sq, 0.0))
        sin2 = np.sqrt(np.maximum(s2sq, 0.0))
        flags = np.where((sin1 < sing_sin) | (sin2 < sing_sin) | (c3 < sing_sin), FLAG_SINGULAR, 0)
    if h is not None:  # put the held DOF back at zero
        full = np.zeros((n, 2, 3))
        full[:, :, plan.idx] = cands
        cands = full
    # wrap each candidate into the limits
    cands = wrap_into_limits(cands.reshape(2 * n, d), lim).reshape(n, 2, d)
    dl = _dist_to_limits(cands, lo, hi)   # (N, 2)
    in0, in1 = dl[:, 0] <= IN_LIMITS_TOL_RAD, dl[:, 1] <= IN_LIMITS_TOL_RAD
    flags |= np.where(in0 | in1, 0, FLAG_OUT_OF_LIMITS)
    # the first branch inside the limits, else the one nearer to them (the first on a tie)
    d0, d1 = dl[:, 0], dl[:, 1]
    second = np.where(in0, False, np.where(in1, True, (d1 < d0) | (np.isnan(d1) & ~np.isnan(d0))))
    q = np.where(second[:, None], cands[:, 1], cands[:, 0])
    # both branches inside the limits: ambiguous unless they are the same
    same = np.abs(cands[:, 0] - cands[:, 1]).max(axis=1) < 1e-9
    ambiguous = in0 & in1 & ~same
    flags |= np.where(ambiguous, FLAG_AMBIGUOUS, 0)
    # continuity with the previous frame: sequential over the ambiguous samples only
    for i in np.nonzero(ambiguous)[0]:
        p = q[i - 1] if i > 0 else (None if prev_q is None else np.asarray(prev_q, float))
        if p is None:
            if not plan.zero_first:
                continue  # very first frame: keep the '+' branch (branch rule 'plus')
            p = np.zeros(d)   # branch rule 'nearest-zero': the solution nearest to zero angles
        dd = np.abs(wrap_pi(cands[i] - p)).sum(axis=1)
        q[i] = cands[i, int(np.argmin(dd))]
    return q, flags, cands


def wrap_pi(x):
    """Angles (any shape, radians) wrapped into [-pi, pi); NaN stays NaN."""
    return (x + np.pi) % (2 * np.pi) - np.pi
