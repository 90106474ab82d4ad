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

from ..model.body import Joint
from .solve import _F0, _TINY, joint_plan
from .solve import sq_norms as _sq_norms

__all__ = ["angle_jacobian", "angle_gain2", "propagate_cov", "reference_jacobian"]

_E = np.eye(3)
_E_COLS = [_E[r][:, None] for r in range(3)]           # the rows of the identity as (3, 1)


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
    nP = np.sqrt(np.maximum(n2P, _TINY))
    nS = np.sqrt(np.maximum(n2S, _TINY))
    Pc = [uP[:, c] / nP for c in range(3)]       # P = uP / |uP| and S, as contiguous components
    Sc = [uS[:, c] / nS for c in range(3)]
    plan = joint_plan(joint, hold)
    idx = plan.idx
    # each Jacobian row as its three components, (N,) arrays or None for an exact zero: the same
    # numbers as the (N, m, 3) array form, with fewer and smaller temporaries
    if len(plan.ax_sub) == 1:
        i = plan.ax_sub[0]
        j, k = (i + 1) % 3, (i + 2) % 3
        dP = 1.0 - Pc[i] ** 2 + reg
        dS = 1.0 - Sc[i] ** 2 + reg
        rowP, rowS = [None] * 3, [None] * 3
        rowP[j], rowP[k] = -Pc[k] / dP, Pc[j] / dP            # (a x P) / |P_perp|^2
        rowS[j], rowS[k] = Sc[k] / dS, -Sc[j] / dS            # -(a x S) / |S_perp|^2
        rowsP, rowsS = [rowP], [rowS]
    else:
        i1, i2, i3 = plan.i1, plan.i2, plan.i3                            # a3 = a1 x a2 = ps e_i3
        c1, c2 = Pc[i1], Sc[i2]
        ja, ka = plan.next1                                               # (R_a1(q1)^T P) . a3, one component
        q1 = q[:, idx[0]]
        cq, sq = np.cos(q1), np.sin(q1)
        w3 = (cq * Pc[ja] + sq * Pc[ka] if i3 == ja else -sq * Pc[ja] + cq * Pc[ka]) * plan.ps
        sign = np.where(w3 >= 0, 1.0, -1.0)
        s1sq = 1.0 - c1 ** 2
        c2sq = c2 ** 2
        c3 = sign * np.sqrt(np.maximum(s1sq - c2sq, _F0) + reg)
        d1 = s1sq + reg
        d2 = 1.0 - c2sq + reg
        kk = c1 * c2 / c3
        inv_c3 = 1.0 / c3
        j1, k1 = ja, ka
        j2, k2 = plan.next2
        r0P, r0S, r1P, r1S = [None] * 3, [None] * 3, [None] * 3, [None] * 3
        r0P[j1], r0P[k1] = -Pc[k1] / d1, Pc[j1] / d1
        r0P[i1] = kk / d1
        r0S[i2] = inv_c3
        r1P[i1] = inv_c3
        r1S[j2], r1S[k2] = Sc[k2] / d2, -Sc[j2] / d2
        r1S[i2] = kk / d2
        rowsP, rowsS = [r0P, r1P], [r0S, r1S]
    # through the normalisation: J_raw = J_hat (I - u u^T) / |u|
    J_P = np.zeros((n, plan.ndof, 3)) if parent else None
    J_S = np.zeros((n, plan.ndof, 3))
    for J, rows, u, norm in ((J_P, rowsP, Pc, nP), (J_S, rowsS, Sc, nS)):
        if J is None:
            continue
        inv = 1.0 / norm
        for r, row in zip(idx, rows):
            Ju = None
            for c in range(3):
                if row[c] is not None:
                    Ju = row[c] * u[c] if Ju is None else Ju + row[c] * u[c]
            for c in range(3):
                Jc = -(Ju * u[c]) if row[c] is None else row[c] - Ju * u[c]
                np.multiply(Jc, inv, out=J[:, r, c])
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
    n2P = np.maximum(_sq_norms(uP) if sq_norms[0] is None else sq_norms[0], _TINY)
    n2S = np.maximum(_sq_norms(uS) if sq_norms[1] is None else sq_norms[1], _TINY)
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
        c3sq = np.maximum(1.0 - c1sq - c2sq, _F0) + reg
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

    Computed on (N,) components (scalars where a component is still a constant 0 or 1), with the same
    products and sums as the matrix form.
    """
    q = np.asarray(q, float)
    n = len(q)
    plan = joint_plan(joint, None)
    ax = plan.ax
    ndof = len(ax)
    cs = [(np.cos(q[:, k]), np.sin(q[:, k])) for k in range(ndof)]
    up = np.asarray(u_parent, float)
    if plan.framed:
        # R = C Rc C^T F: u_seg = F^T C (Rc^T (C^T u_P)); computed in the axes frame, then turned back
        u_c, M_P_c, M_q_c = reference_jacobian(_axes_frame_joint(joint), up @ plan.C, q, parent)
        FtC = plan.FtC                                         # F^T C
        return (u_c @ FtC.T, None if M_P_c is None else FtC @ M_P_c @ plan.C.T,
                np.einsum("ij,njk->nik", FtC, M_q_c))

    def rot_t(i, v, c, s):                      # R_ei^T v on components
        j, k = (i + 1) % 3, (i + 2) % 3
        out = list(v)
        out[j] = c * v[j] + s * v[k]
        out[k] = -s * v[j] + c * v[k]
        return out

    x = [up[:, 0], up[:, 1], up[:, 2]]
    cols = []
    for k, i in enumerate(ax):
        x = rot_t(i, x, *cs[k])
        j, kk = (i + 1) % 3, (i + 2) % 3
        col = [-0.0, -0.0, -0.0]                # -(e_i x x)
        col[j], col[kk] = -(-x[kk]), -x[j]
        cols.append(col)
    M_q = np.empty((n, 3, ndof))
    for k in range(ndof):
        c = cols[k]
        for r in range(k + 1, ndof):
            c = rot_t(ax[r], c, *cs[r])
        for r in range(3):
            M_q[:, r, k] = c[r]
    u_seg = np.empty((n, 3))
    for r in range(3):
        u_seg[:, r] = x[r]
    if not parent:
        return u_seg, None, M_q
    # M_P = R^T = R_am^T ... R_a1^T: rotate the three rows of the identity at once, each row a (3, N)
    # array (a constant (3, 1) row of the identity until an axis turns it): the same products and sums
    rows = [_E_COLS[0], _E_COLS[1], _E_COLS[2]]
    for k, i in enumerate(ax):
        j2, k2 = (i + 1) % 3, (i + 2) % 3
        c, s = cs[k]
        rj, rk = rows[j2], rows[k2]
        rows[j2] = c * rj + s * rk
        rows[k2] = -s * rj + c * rk
    M_P = np.empty((n, 3, 3))
    for r in range(3):
        M_P[:, r] = rows[r].T
    return u_seg, M_P, M_q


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
