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

from ..model.body import Joint
from ..kinematics.rotations import AXIS_INDEX

__all__ = ["FLAG_SINGULAR", "FLAG_AMBIGUOUS", "FLAG_OUT_OF_LIMITS", "FLAG_UNIT_EXCLUDED", "FLAG_NO_DATA",
           "FLAG_MOTION", "FLAG_RESET", "FLAG_DISAGREE", "FLAG_DRIFT", "FLAG_NAMES", "solve_joint", "wrap_into_limits", "wrap_pi", "held_dof"]

FLAG_SINGULAR = 1       # near a singular pose: an angle is poorly determined
FLAG_AMBIGUOUS = 2      # two solutions within the limits; chosen by continuity
FLAG_OUT_OF_LIMITS = 4  # no solution within the limits; the nearest was taken
FLAG_UNIT_EXCLUDED = 8  # at least one unit on the segment was left out for this sample
FLAG_NO_DATA = 16       # no usable unit: the previous angles are held
FLAG_MOTION = 32        # |reading| far from 1 g: motion acceleration violates the gravity-only assumption
FLAG_RESET = 64         # the model-based filter lost lock and restarted from the closed-form solution here
FLAG_DISAGREE = 128     # the model-based filter and the closed-form monitor disagree beyond their joint sd
FLAG_DRIFT = 256        # a DOF integrated from gyroscopes (about the vertical) has an sd above the method's bound
FLAG_NAMES = {FLAG_SINGULAR: "singular", FLAG_AMBIGUOUS: "ambiguous", FLAG_OUT_OF_LIMITS: "out_of_limits",
              FLAG_UNIT_EXCLUDED: "unit_excluded", FLAG_NO_DATA: "no_data", FLAG_MOTION: "motion",
              FLAG_RESET: "reset", FLAG_DISAGREE: "disagree", FLAG_DRIFT: "drift"}

_E = np.eye(3)
_BRANCH_SIGN = np.array([1.0, -1.0])
# numbers as 0-d arrays: an operand that is already an array saves numpy a conversion (~0.2 us a call,
# which is most of a call's cost for one frame); the arithmetic is the same
_F0, _TINY, _F1E3, _F1EM6, _F1EM12 = (np.array(x) for x in (0.0, 1e-300, 1e3, 1e-6, 1e-12))
for _c in (_F0, _TINY, _F1E3, _F1EM6, _F1EM12):
    _c.setflags(write=False)
_BRANCH_ZERO = _BRANCH_SIGN * 0.0        # [0, -0]: c3 (+-1) 0 for c3 >= 0
_BRANCH_SIGN_PS = {1.0: _BRANCH_SIGN, -1.0: -_BRANCH_SIGN}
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


def _any(b):
    """``b.any()`` for a bool array; a few elements through a list (a numpy reduction costs ~1 us)."""
    return any(b.ravel().tolist()) if b.size <= 16 else bool(b.any())


def _all(b):
    """``b.all()`` for a bool array, as :func:`_any`."""
    return all(b.ravel().tolist()) if b.size <= 16 else bool(b.all())


def sq_norms(v):
    """``|v|^2`` (N,) of rows of v (N, 3): the one sum every kernel here uses (pass it on, via
    ``sq_norms=``, to compute it once per vector)."""
    return np.einsum("ni,ni->n", v, v)


def _unit_rows(v, n2=None):
    """Rows of v (N, 3) scaled to unit length (zero rows stay zero); n2: their squared norms, if known."""
    return v / np.maximum(np.sqrt(sq_norms(v) if n2 is None else n2), _TINY)[:, None]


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

    Each angle is scored for the shifts -2 pi, 0, +2 pi (``1e3 *`` distance outside the limits, plus
    the distance to ``prev``, or ``1e-6 *`` the size of the shift) and the lowest score wins (the first
    on a tie).  Done per shift on (N, D) arrays, without an (N, D, 3) candidate array."""
    q = np.asarray(q, float)
    lo, hi = limits[:, 0], limits[:, 1]                                   # (D,), broadcast
    if prev is None:
        # each angle is scored on its own, and one already inside the limits scores exactly 0 unshifted
        # (> 0 shifted): only the angles outside need the scores
        out = ~((q >= lo) & (q <= hi))
        if not _any(out):
            return q + 0.0
        if q.size > 64 and q.ndim == 2:
            idx = np.flatnonzero(out)                  # flat positions of the angles outside
            if len(idx) < 0.5 * q.size:                # (a few: scoring all costs less)
                res = q + 0.0
                d = q.shape[1]
                col = idx % d if d > 1 else 0
                flat = res.reshape(-1)
                flat[idx] = _wrap_scored(q.reshape(-1)[idx], lo[col], hi[col], None)
                return res
    return _wrap_scored(q, lo, hi, prev)


def _wrap_scored(q, lo, hi, prev):
    """The scored choice of :func:`wrap_into_limits` for every angle of q: the three shifts at once,
    on a (3, ...) stack (the same numbers per element as one shift at a time, a third of the calls)."""
    ref = q if prev is None else np.asarray(prev, float)
    c = q + _SHIFTS.reshape((3,) + (1,) * q.ndim)
    sc = np.maximum(lo - c, _F0)
    sc += np.maximum(c - hi, _F0)
    sc *= _F1E3
    d = np.abs(c - ref)
    if prev is None:
        d *= _F1EM6
    sc += d
    s0, s1, s2 = sc
    # argmin over (s0, s1, s2) with the first index on ties: 0 -> -2 pi, 1 -> 0, 2 -> +2 pi
    k = np.where((s0 <= s1) & (s0 <= s2), -1.0, np.where(s1 <= s2, 0.0, 1.0))
    if not _all(np.isfinite(q)):   # only a NaN or infinite angle gives a NaN score; np.argmin returns the first NaN
        nan = np.isnan(s0) | np.isnan(s1) | np.isnan(s2)
        k = np.where(nan, np.where(np.isnan(s0), -1.0, np.where(np.isnan(s1), 0.0, 1.0)), k)
    return q + 2 * np.pi * k


def _dist_to_limits(q, limits, lo=None, hi=None):
    """Summed distance (..., ) of the angles (..., D) outside their limits (D, 2) (lo, hi: its columns)."""
    e = np.maximum((limits[:, 0] if lo is None else lo) - q, _F0)
    e += np.maximum(q - (limits[:, 1] if hi is None else hi), _F0)
    out = e[..., 0]
    for i in range(1, e.shape[-1]):     # the sum over D written out: the same order as np.sum for D <= 3
        out = out + e[..., i]
    return out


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
            dl = _dist_to_limits(q, lim, lo, hi)
            flags |= np.where(~(dl <= 1e-12), FLAG_OUT_OF_LIMITS, 0)
            return q, flags, np.repeat(q[:, None, :], 2, axis=1)
        cands = q1[:, None, None] * np.ones((1, 2, 1))
    else:
        i1, i2, i3 = plan.i1, plan.i2, plan.i3
        c1 = uP[:, i1]
        c2 = uS[:, i2]
        s1sq = 1.0 - c1 ** 2
        s2sq = 1 - c2 ** 2
        c3 = np.sqrt(np.maximum(s1sq - c2 ** 2, _F0))
        # both branches at once: w = c1 a1 + c2 a2 +- c3 a3, per component (N, 2 branches), with the
        # same sums as the vector form (the zero terms kept, so even the signs of zeros agree);
        # c3 (+-1) (+-1) and c3 (+-1) 0 are exact, so the signs fold into constants
        c3c = c3[:, None]
        z3 = c3c * _BRANCH_ZERO
        z1, z2 = c1 * _F0, c2 * _F0
        w = [None, None, None]
        w[i1] = (c1 + z2)[:, None] + z3
        w[i2] = (z1 + c2)[:, None] + z3
        w[i3] = (z1 + z2)[:, None] + c3c * _BRANCH_SIGN_PS[plan.ps]
        cands = np.empty((n, 2, 2))
        j, k = plan.next1                                       # q1: about a1 from w to u_P
        tj, tk = uP[:, j, None], uP[:, k, None]
        cands[:, :, 0] = np.arctan2(w[j] * tk - w[k] * tj, w[j] * tj + w[k] * tk)
        j, k = plan.next2                                       # q2: about a2 from u_S to w
        fj, fk = uS[:, j, None], uS[:, k, None]
        cands[:, :, 1] = np.arctan2(fj * w[k] - fk * w[j], fj * w[j] + fk * w[k])
        # sensitivity: q1 is ill-determined where u_P // a1, q2 where u_S // a2, and both where the two
        # branches meet (w in the a1-a2 plane, c3 -> 0: d c3 / d c = -c / c3 grows without bound).  For a
        # root joint with u_P = up, c1 = 0 and c3 = sin2, so for zx all three say cos(alpha) -> 0.
        sin1 = np.sqrt(np.maximum(s1sq, _F0))   # np.maximum: same values as np.clip, less overhead
        sin2 = np.sqrt(np.maximum(s2sq, _F0))
        flags = np.where((sin1 < sing_sin) | (sin2 < sing_sin) | (c3 < sing_sin), FLAG_SINGULAR, 0)
    if h is not None:  # put the held DOF back at zero
        full = np.zeros((n, 2, 3))
        full[:, :, plan.idx] = cands
        cands = full
    # wrap each candidate into the limits
    cands = wrap_into_limits(cands.reshape(2 * n, d), lim).reshape(n, 2, d)
    dl = _dist_to_limits(cands, lim, lo, hi)   # (N, 2)
    in_lim = dl <= _F1EM12
    in0, in1 = in_lim[:, 0], in_lim[:, 1]
    if _all(in0):
        # the first branch inside the limits in every sample (the usual case): it is the one taken, and
        # nothing is out of the limits
        q = cands[:, 0].copy()
        both = in1
    else:
        flags |= np.where(~(in0 | in1), FLAG_OUT_OF_LIMITS, 0)
        # the first branch inside the limits, else the one nearer to them (the first on a tie)
        d0, d1 = dl[:, 0], dl[:, 1]
        second = np.where(in0, False, np.where(in1, True, (d1 < d0) | (np.isnan(d1) & ~np.isnan(d0))))
        q = np.where(second[:, None], cands[:, 1], cands[:, 0])
        both = in0 & in1
    if _any(both):
        # both branches inside the limits: ambiguous unless they are the same
        diff = np.abs(cands[:, 0] - cands[:, 1])
        same = (np.maximum(diff[:, 0], diff[:, 1]) if d == 2 else np.max(diff, axis=1)) < 1e-9
        ambiguous = both & ~same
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
