"""The joint constants and scalar helpers of the compiled kernels (:mod:`accmocap.fuse._kernels`):
the solver's wrap by 2 pi into the limits and into [-pi, pi), one angle at a time, as
:mod:`accmocap.angles.solve` does for arrays (the numpy functions are the reference).

The helpers take and return scalars only: a compiled function that passes arrays to another pays a
reference count per array and call, which cost more than the arithmetic here (measured: about 1 us
per sample and joint), so the per-sample work is written out in one function there.

A joint's constants travel as two rows, ``ip`` (int64, :data:`NI` entries) and ``fp`` (float64,
:data:`NF`), packed once by :func:`pack_plan` from a :class:`accmocap.angles.solve.JointPlan` (so
that one compiled signature serves every joint).  Layout (indices are the ``IP_*`` / ``FP_*``
constants below): the number of DOFs, of solved axes, the coordinate indices ``i1, i2, i3`` of the
solved axes, the held DOF (-1: none), the DOF indices of the solved axes, whether the joint is
solved in its axes frame, the branch rule, the coordinate index of every axis (for the reference
vector), and per DOF whether it is fixed (held or unobservable: its Jacobian row, floor and
reference column are zero); ``ps`` (a1 x a2 = ps e_i3), the limits, ``C`` and ``F^T C``.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from ..flags import FLAG_AMBIGUOUS, FLAG_OUT_OF_LIMITS, FLAG_SINGULAR

__all__ = ["pack_plan", "NI", "NF"]

# ---------------------------------------------------------------- plan layout
IP_D, IP_NSUB, IP_I1, IP_I2, IP_I3, IP_H, IP_IDX0, IP_IDX1, IP_FRAMED, IP_ZERO_FIRST = range(10)
IP_AX = 10          # 3 entries: the coordinate index of each axis (-1 past ndof)
IP_FIX = 13         # 3 entries: 1 where the DOF is fixed (held or unobservable)
NI = 16
FP_PS, FP_LO, FP_HI, FP_C, FP_FTC = 0, 1, 4, 7, 16
NF = 25

_SINGULAR = int(FLAG_SINGULAR)
_AMBIGUOUS = int(FLAG_AMBIGUOUS)
_OUT_OF_LIMITS = int(FLAG_OUT_OF_LIMITS)
_TWO_PI = 2 * np.pi
_PI = np.pi
TINY = 1e-300
IN_LIMITS_TOL_RAD = 1e-12
REG = 1e-12


def pack_plan(plan, fix=()) -> tuple[np.ndarray, np.ndarray]:
    """``(ip (NI,) int64, fp (NF,) float64)``: a :class:`~accmocap.angles.solve.JointPlan`'s constants
    in the layout above; ``fix``: DOF indices (within the joint) whose rows are zeroed."""
    ip = np.full(NI, -1, np.int64)
    fp = np.zeros(NF)
    ip[IP_D] = plan.ndof
    ip[IP_NSUB] = len(plan.ax_sub)
    ip[IP_I1] = plan.ax_sub[0]
    if len(plan.ax_sub) == 2:
        ip[IP_I2], ip[IP_I3] = plan.i2, plan.i3
        fp[FP_PS] = plan.ps
    ip[IP_H] = -1 if plan.h is None else plan.h
    ip[IP_IDX0] = plan.idx[0]
    if len(plan.idx) == 2:
        ip[IP_IDX1] = plan.idx[1]
    ip[IP_FRAMED] = int(plan.framed)
    ip[IP_ZERO_FIRST] = int(plan.zero_first)
    ip[IP_AX:IP_AX + 3] = -1
    ip[IP_AX:IP_AX + plan.ndof] = plan.ax
    ip[IP_FIX:IP_FIX + 3] = 0
    for k in fix:
        ip[IP_FIX + k] = 1
    fp[FP_LO:FP_LO + 3] = -np.inf
    fp[FP_HI:FP_HI + 3] = np.inf
    fp[FP_LO:FP_LO + plan.ndof] = plan.lo
    fp[FP_HI:FP_HI + plan.ndof] = plan.hi
    fp[FP_C:FP_C + 9] = np.asarray(plan.C, float).ravel()
    fp[FP_FTC:FP_FTC + 9] = np.asarray(plan.FtC, float).ravel()
    return ip, fp


# ---------------------------------------------------------------- scalar helpers
@njit(error_model="numpy")
def maxz(x):
    """``np.maximum(x, 0.0)`` for a scalar (NaN stays NaN)."""
    return 0.0 if x < 0.0 else x


@njit(error_model="numpy")
def wrap_pi1(x):
    """:func:`accmocap.angles.solve.wrap_pi` of a scalar."""
    return (x + _PI) % _TWO_PI - _PI


@njit(error_model="numpy")
def wrap_lim1(q, lo, hi):
    """:func:`accmocap.angles.solve.wrap_into_limits` (``prev=None``) of one angle: the shift by
    -2 pi, 0, +2 pi with the lowest score ``1e3 * outside + 1e-6 * |shift|`` (the first on a tie; a
    NaN score wins, as in ``np.argmin``)."""
    best = 0
    bs = 0.0
    for s in range(3):
        x = q + _TWO_PI * (s - 1.0)
        sc = 1e3 * (maxz(lo - x) + maxz(x - hi)) + 1e-6 * abs(x - q)
        if sc != sc:
            best = s
            break
        if s == 0 or sc < bs:
            best, bs = s, sc
    return q + _TWO_PI * (best - 1.0)


@njit(error_model="numpy")
def wrap_lim1_fast(q, lo, hi):
    """:func:`wrap_lim1`, whose result inside the limits is ``q + 0.0`` (the unshifted angle scores 0,
    every shift more): that case without the scoring (the same bits)."""
    if lo <= q <= hi:
        return q + 0.0
    return wrap_lim1(q, lo, hi)


@njit(error_model="numpy", inline="always")    # inlined into both callers' loops, as it was written there
def pick_branch(cand, d, fp, prev_q, has_prev, zero_first):
    """The pick between a 2-3 DOF joint's two solutions, shared by the gravity chain
    (:func:`accmocap.fuse._kernels.chain_rows`) and the dual/rigid joints
    (:func:`accmocap.separate._kernels.joint_rows`); the numpy reference is
    :func:`accmocap.angles.solve.solve_joint`.  ``cand`` (2, 3): the '+' and '-' branch's angles (rad),
    each wrapped into the limits ``fp[FP_LO + r]``, ``fp[FP_HI + r]`` in place.  The one inside the limits
    (within ``IN_LIMITS_TOL_RAD``), else the one less outside; where both are inside and differ by 1e-9 rad
    or more, the one nearer ``prev_q`` (``has_prev``) or zero (``zero_first``), else the '+' branch.
    Returns ``(pick, out_of_limits, ambiguous)``."""
    d0 = 0.0
    d1 = 0.0
    for b in range(2):
        dl = 0.0
        for r in range(d):
            lo, hi = fp[FP_LO + r], fp[FP_HI + r]
            xq = wrap_lim1_fast(cand[b, r], lo, hi)
            cand[b, r] = xq
            dl += maxz(lo - xq) + maxz(xq - hi)
        if b == 0:
            d0 = dl
        else:
            d1 = dl
    in0 = d0 <= IN_LIMITS_TOL_RAD
    in1 = d1 <= IN_LIMITS_TOL_RAD
    if in0:
        pick = 0
    elif in1:
        pick = 1
    else:
        pick = 1 if ((d1 < d0) or (d1 != d1 and d0 == d0)) else 0
    same = True
    for r in range(d):
        if not abs(cand[0, r] - cand[1, r]) < 1e-9:
            same = False
    ambiguous = in0 and in1 and not same
    if ambiguous and (has_prev or zero_first):
        dd0 = 0.0
        dd1 = 0.0
        for r in range(d):
            pr = prev_q[r] if has_prev else 0.0
            dd0 += abs(wrap_pi1(cand[0, r] - pr))
            dd1 += abs(wrap_pi1(cand[1, r] - pr))
        if dd0 != dd0:
            pick = 0
        elif dd1 != dd1 or dd1 < dd0:
            pick = 1
        else:
            pick = 0
    return pick, not (in0 or in1), ambiguous
