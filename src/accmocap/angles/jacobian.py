"""Analytic Jacobians of the joint-angle functions of :func:`accmocap.angles.solve.solve_joint`
(seed eq. 14-17: ``V[x_i] = J_i Q_i J_i^T``).

``angle_jacobian(joint, u_parent, u_segment, q)`` returns ``(J_P, J_S)``, each (N, ndof, 3): the
derivative of the solved angles (radians) with respect to the reference vector in the parent frame
(``u_parent``, any length) and in the segment frame (``u_segment``, any length, e.g. a reading in g),
on the branch ``q`` (N, ndof).  The solver uses only the directions ``P = u_P/|u_P|`` and
``S = u_S/|u_S|``, so ``J @ u = 0`` (a change of length changes no angle) and
``J_raw = J_hat (I - u u^T/|u|^2) / |u|``.

Derivation (notation of :mod:`accmocap.angles.solve`; ``phi_a(v)`` is the angle of ``v`` about the
axis ``a``, with ``d phi_a / d v = (a x v) / |v - (v.a) a|^2``):

* 1 DOF about ``a``: ``q = phi_a(P) - phi_a(S)``, so
  ``dq/dP = (a x P)/|P_perp|^2`` and ``dq/dS = -(a x S)/|S_perp|^2``.
* 2 DOF ``R_a1(q1) R_a2(q2)``, ``a3 = a1 x a2``: ``c1 = P.a1``, ``c2 = S.a2``,
  ``c3 = +-sqrt(1 - c1^2 - c2^2)`` (the sign is the branch, read from ``q``: ``c3 = (R_a1(q1)^T P).a3``),
  ``w = c1 a1 + c2 a2 + c3 a3``, ``q1 = phi_a1(P) - phi_a1(w)``, ``q2 = phi_a2(w) - phi_a2(S)``.
  With ``dc3 = -(c1 dc1 + c2 dc2)/c3``, ``|w_perp1|^2 = 1 - c1^2`` and ``|w_perp2|^2 = 1 - c2^2``:

  ``dq1/dP = (a1 x P)/(1 - c1^2) + c1 c2 / (c3 (1 - c1^2)) a1``,   ``dq1/dS = a2 / c3``,
  ``dq2/dP = a1 / c3``,   ``dq2/dS = c1 c2 / (c3 (1 - c2^2)) a2 - (a2 x S)/(1 - c2^2)``.

  For the root ``zx`` joint with ``u_P = y`` this is ``d alpha/d f_x = 1/cos(alpha)`` (seed eq. 10-11).
* 3 DOF: the held DOF (see :func:`accmocap.angles.solve.held_dof`) has a zero row; the other two are
  the 2-DOF case on the remaining axes.

Singularities (``|P_perp|``, ``|S_perp|`` or ``c3`` going to 0) are regularised: each squared
denominator gets ``+ reg`` (default 1e-12), so the Jacobian stays finite (at most ~1e6) instead of
NaN; callers cap the propagated variances (see :mod:`accmocap.fuse`).
"""

from __future__ import annotations

import functools

import numpy as np

from ..kinematics.rotations import axis_rotation
from ..model.body import Joint
from .solve import TINY, joint_plan
from .solve import sq_norms as _sq_norms

__all__ = ["angle_jacobian", "angle_gain2", "propagate_cov", "reference_jacobian"]

_E = np.eye(3)
# a x v for the coordinate axis a = e_i, as the row-vector product v @ _CROSS_T[i] (= v [e_i]x^T)
_CROSS_T = [np.cross(_E[i], _E) for i in range(3)]       # row j: e_i x e_j


def angle_jacobian(joint: Joint, u_parent: np.ndarray, u_segment: np.ndarray, q: np.ndarray,
                   hold: int | None = None, *, reg: float = 1e-12, parent: bool = True, sq_norms=(None, None),
                   _in_axes_frame: bool = False):
    """Analytic ``(J_P, J_S)``, each (N, ndof, 3), radians per unit of the input vectors.

    Parameters
    ----------
    u_parent, u_segment : (N, 3) the reference vector in the parent and segment frames (any length).
    q : (N, ndof) the solved angles (radians); only used to know the branch of a 2-DOF solution.
    hold : the held DOF of a 3-DOF joint (as given to ``solve_joint``).
    reg : regularisation added to each squared denominator (dimensionless).
    parent : False: ``J_P`` is not computed (returned as None), e.g. for a root joint whose parent
        vector is exact; ``J_S`` is the same.
    sq_norms : ``(|u_parent|^2, |u_segment|^2)`` (N,) each (:func:`accmocap.angles.solve.sq_norms`), if known.
    """
    uP = np.asarray(u_parent, float)
    uS = np.asarray(u_segment, float)
    q = np.asarray(q, float)
    framed = joint_plan(joint, hold)
    if framed.framed and not _in_axes_frame:   # solved in the joint's axes frame: u_P' = C^T u_P, u_S' = C^T F u_S (norms kept)
        J_P, J_S = angle_jacobian(joint, uP @ framed.C, uS @ framed.FtC, q, hold, reg=reg, parent=parent,
                                  sq_norms=sq_norms, _in_axes_frame=True)
        return (None if J_P is None else J_P @ framed.C.T), J_S @ framed.FtC.T
    n = len(uP)
    n2P = _sq_norms(uP) if sq_norms[0] is None else sq_norms[0]
    n2S = _sq_norms(uS) if sq_norms[1] is None else sq_norms[1]
    nP = np.sqrt(np.maximum(n2P, TINY))[:, None]
    nS = np.sqrt(np.maximum(n2S, TINY))[:, None]
    P, S = uP / nP, uS / nS                                         # (N, 3) unit vectors
    plan = joint_plan(joint, hold)
    # the rows of J_hat (derivatives with respect to the unit vectors), one (N, 3) array per solved DOF
    if len(plan.ax_sub) == 1:
        a = _E[plan.ax_sub[0]]
        dP = (1.0 - P @ a) * (1.0 + P @ a) + reg                          # |P_perp|^2 + reg
        dS = (1.0 - S @ a) * (1.0 + S @ a) + reg
        i = plan.ax_sub[0]
        rowsP = [P @ _CROSS_T[i] / dP[:, None]]                          # (a x P) / |P_perp|^2
        rowsS = [-(S @ _CROSS_T[i]) / dS[:, None]]                       # -(a x S) / |S_perp|^2
    else:
        a1, a2, a3 = _E[plan.i1], _E[plan.i2], plan.ps * _E[plan.i3]      # a3 = a1 x a2
        c1, c2 = P @ a1, S @ a2
        # the branch: the sign of c3 = (R_a1(q1)^T P) . a3
        w = np.matmul(P[:, None, :], axis_rotation(plan.sub[0], q[:, plan.idx[0]]))[:, 0]     # R^T P
        sign = np.where(w @ a3 >= 0, 1.0, -1.0)
        s1sq = 1.0 - c1 ** 2
        c3 = sign * np.sqrt(np.maximum(s1sq - c2 ** 2, 0.0) + reg)
        d1 = (s1sq + reg)[:, None]
        d2 = (1.0 - c2 ** 2 + reg)[:, None]
        kk = (c1 * c2 / c3)[:, None]
        inv_c3 = (1.0 / c3)[:, None]
        rowsP = [P @ _CROSS_T[plan.i1] / d1 + kk / d1 * a1, inv_c3 * a1]   # dq1/dP, dq2/dP
        rowsS = [inv_c3 * a2, kk / d2 * a2 - S @ _CROSS_T[plan.i2] / d2]   # dq1/dS, dq2/dS
    # through the normalisation: J_raw = J_hat (I - u u^T) / |u|
    J_P = np.zeros((n, plan.ndof, 3)) if parent else None
    J_S = np.zeros((n, plan.ndof, 3))
    for J, rows, u, norm in ((J_P, rowsP, P, nP), (J_S, rowsS, S, nS)):
        if J is None:
            continue
        for r, row in zip(plan.idx, rows):
            J[:, r] = (row - (row * u).sum(axis=1, keepdims=True) * u) / norm
    return J_P, J_S


def angle_gain2(joint: Joint, u_parent: np.ndarray, u_segment: np.ndarray, q: np.ndarray,
                hold: int | None = None, *, reg: float = 1e-12, parent: bool = True, sq_norms=(None, None)):
    """Squared row norms of ``(J_P, J_S)``, (N, ndof) each, from closed forms that stay large at a
    singularity (where the projected Jacobian itself can collapse to 0 because the direction of
    the sensitivity is undefined).  Away from singularities they equal ``(J**2).sum(-1)``.

    Closed forms (for unit vectors; divide by ``|u|^2``): 1 DOF ``1/(1 - (P.a)^2)`` and
    ``1/(1 - (S.a)^2)``; 2 DOF, ``k2 = c1^2 c2^2 / c3^2``:
    ``|dq1/dP|^2 = (1 + k2)/(1 - c1^2)``, ``|dq1/dS|^2 = (1 - c2^2)/c3^2``,
    ``|dq2/dP|^2 = (1 - c1^2)/c3^2``, ``|dq2/dS|^2 = (1 + k2)/(1 - c2^2)``.
    Used to floor propagated variances: ``var_k >= lambda_min(Q) |J_k|^2`` (see :mod:`accmocap.fuse`).
    ``parent=False``: the parent's gains are not computed (None is returned for them); ``sq_norms``:
    as for :func:`angle_jacobian`.
    """
    uP = np.asarray(u_parent, float)
    uS = np.asarray(u_segment, float)
    n2P = np.maximum(_sq_norms(uP) if sq_norms[0] is None else sq_norms[0], TINY)
    n2S = np.maximum(_sq_norms(uS) if sq_norms[1] is None else sq_norms[1], TINY)
    plan = joint_plan(joint, hold)
    if plan.framed:     # in the joint's axes frame (rotations keep the norms)
        uP, uS = uP @ plan.C, uS @ plan.FtC
    idx = plan.idx
    n = len(uP)
    gP = np.zeros((n, plan.ndof)) if parent else None
    gS = np.zeros((n, plan.ndof))
    # only the components used, each computed as in the normalised vectors P = uP / |uP|, S = uS / |uS|
    if len(plan.ax_sub) == 1:
        i = plan.ax_sub[0]
        Si = uS[:, i] / np.sqrt(n2S)
        gS[:, idx[0]] = 1.0 / (1.0 - Si ** 2 + reg)
        if parent:
            Pi = uP[:, i] / np.sqrt(n2P)
            gP[:, idx[0]] = 1.0 / (1.0 - Pi ** 2 + reg)
    else:
        c1sq = (uP[:, plan.i1] / np.sqrt(n2P)) ** 2
        c2sq = (uS[:, plan.i2] / np.sqrt(n2S)) ** 2
        c3sq = np.maximum(1.0 - c1sq - c2sq, 0.0) + reg
        d2 = 1.0 - c2sq + reg
        k2 = c1sq * c2sq / c3sq
        gS[:, idx[0]] = d2 / c3sq
        gS[:, idx[1]] = (1.0 + k2) / d2
        if parent:
            d1 = 1.0 - c1sq + reg
            gP[:, idx[0]] = (1.0 + k2) / d1
            gP[:, idx[1]] = d1 / c3sq
    return (gP / n2P[:, None] if parent else None), gS / n2S[:, None]


def reference_jacobian(joint: Joint, u_parent: np.ndarray, q: np.ndarray, parent: bool = True):
    """``u_seg = R_parent_segment(q)^T u_P`` (N, 3) and its derivatives.

    Returns ``(u_seg, M_P, M_q)``: ``M_P = R^T`` (N, 3, 3) = d u_seg / d u_P and ``M_q`` (N, 3, ndof)
    = d u_seg / d q, with ``d/dq_k = -(R_{k+1} .. R_m)^T (a_k x (R_1 .. R_k)^T u_P)``.  Used to carry a
    segment's reference vector (and its covariance) to its children.

    ``parent=False``: ``M_P`` is not computed (None), e.g. where ``u_P`` is exact.

    """
    q = np.asarray(q, float)
    n = len(q)
    plan = joint_plan(joint, None)
    ax = plan.ax
    ndof = len(ax)
    up = np.asarray(u_parent, float)
    if plan.framed:
        # R = C Rc C^T F: u_seg = F^T C (Rc^T (C^T u_P)); computed in the axes frame, then turned back
        u_c, M_P_c, M_q_c = reference_jacobian(_axes_frame_joint(joint), up @ plan.C, q, parent)
        FtC = plan.FtC                                         # F^T C
        return (u_c @ FtC.T, None if M_P_c is None else FtC @ M_P_c @ plan.C.T,
                np.einsum("ij,njk->nik", FtC, M_q_c))
    Rs = [axis_rotation(joint.axes[k], q[:, k]) for k in range(ndof)]     # R_a1(q1), ..., (N, 3, 3)
    x = up
    cols = []
    for k in range(ndof):
        x = np.matmul(x[:, None, :], Rs[k])[:, 0]              # (R_1 .. R_k)^T u_P
        cols.append(-(x @ _CROSS_T[ax[k]]))                    # d/dq_k of R_k^T: -(a_k x x)
    M_q = np.empty((n, 3, ndof))
    for k in range(ndof):
        c = cols[k]
        for r in range(k + 1, ndof):                           # then the later rotations
            c = np.matmul(c[:, None, :], Rs[r])[:, 0]
        M_q[:, :, k] = c
    u_seg = x
    if not parent:
        return u_seg, None, M_q
    R = Rs[0]
    for Rk in Rs[1:]:
        R = R @ Rk
    return u_seg, np.swapaxes(R, 1, 2), M_q


def propagate_cov(J: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``V = J Q J^T``: J (N, d, 3), Q (3, 3) or (N, 3, 3) -> V (N, d, d)."""
    JQ = J @ Q
    return JQ @ np.swapaxes(J, -1, -2)



@functools.lru_cache(maxsize=1024)
def _axes_frame_joint(joint: Joint) -> Joint:
    """The same joint written in its own axes frame (``C = F = I``), for the kernels above (joints
    are immutable and hashed by identity)."""
    return type(joint)(joint.name, joint.parent, joint.segment, joint.origin_m, joint.axes, joint.limits_rad,
                       joint.dof_offset, branch=joint.branch)
