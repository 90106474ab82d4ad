"""Fusion of the redundant units on one segment (seed section III, eq. 12-19), with the uncertainty
of every joint angle carried down the chain.

Two ways to fuse the K units of a segment (``mode``):

* ``"information"`` -- the seed's eq. 18-19 (Nakamura and Xu): every unit i gives its own angles
  ``x_i = f(u_P, v_i)`` with ``V_i = J_i Q_i J_i^T`` (eq. 14-17); the fused angles are
  ``x = sum_i W_i x_i`` with ``W_i = (sum_j V_j^-1)^-1 V_i^-1`` and covariance ``(sum_j V_j^-1)^-1``.
* ``"measurement"`` -- combine the readings first, ``v = (sum_i Q_i^-1)^-1 sum_i Q_i^-1 v_i`` with
  ``Q = (sum_i Q_i^-1)^-1`` (all in the segment frame), then solve once and propagate
  ``V = J Q J^T``.

To first order the two are the same estimator; they differ where the angle function is far from
linear over the noise (near a singularity, large noise) and in cost.  The default, chosen by
measurement (``docs/fusion.md``), is :data:`DEFAULT_MODE`.

Down the chain: the reference vector in the parent frame, ``u_P``, comes from the parent's estimated
angles, so its covariance ``C_uP`` (3, 3) is added through ``J_P``:
``V = V_own + J_P C_uP J_P^T``.  The segment's own estimated reference ``u_S = R(q)^T u_P`` then
has ``C_uS = B C_uP B^T + M_q V_own M_q^T`` with ``B = R^T + M_q J_P`` (``M_q = d u_S / d q``), which
is what its children receive.  This is first-order error propagation along the tree; a unit's own
noise enters only its segment and the segments below it.

Singularities: the Jacobians are regularised (never infinite), each variance is capped at
:data:`VAR_CAP_RAD2` = pi^2/3 (the variance of an angle uniform on the circle: "no information"),
and samples near a singular pose, or near the fold where the two 2-DOF branches merge, are flagged
``FLAG_SINGULAR``.  Units with ``valid = False`` for a sample get zero weight in that sample.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..angles.jacobian import angle_gain2, angle_jacobian, propagate_cov, reference_jacobian
from ..angles.solve import TINY, joint_plan
from ..angles.solve import (FLAG_AMBIGUOUS, FLAG_NO_DATA, FLAG_OUT_OF_LIMITS, FLAG_SINGULAR, FLAG_UNIT_EXCLUDED,
                            solve_joint, sq_norms, wrap_into_limits, wrap_pi)
from .._jit import jit_enabled
from ..errors import AccmocapError
from ..errors import FusionError  # noqa: F401 (defined in errors.py, importable here too)
from ..model.body import Joint

__all__ = ["MODES", "DEFAULT_MODE", "VAR_CAP_RAD2", "FusionError", "SegmentFusion", "fuse_readings",
           "fuse_information", "fuse_segment", "segment_noise_cov", "inv_small"]

MODES = ("measurement", "information")
DEFAULT_MODE = "measurement"
_E3 = np.eye(3)
"""Measured in docs/fusion.md: equal to the seed's information-level fusion within Monte Carlo error
away from singularities, better near them, and cheaper (one solve instead of K)."""

VAR_CAP_RAD2 = np.pi ** 2 / 3.0
"""Largest reported angle variance, rad^2: an angle uniform on the circle (sd = 104 deg)."""


def check_mode(mode: str) -> str:
    if mode not in MODES:
        raise FusionError(f"fusion mode '{mode}' is unknown; choose one of {', '.join(MODES)}")
    return mode


# ---------------------------------------------------------------------------- small linear algebra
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


def segment_noise_cov(R_segment_unit: np.ndarray, Q_unit_g2: np.ndarray) -> np.ndarray:
    """Each unit's reading covariance in its segment frame: ``R Q R^T``, (K, 3, 3) g^2."""
    return np.einsum("kij,kjl,kml->kim", R_segment_unit, Q_unit_g2, R_segment_unit)


# ---------------------------------------------------------------------------- the two fusions
def fuse_readings(v_seg: np.ndarray, Q_seg: np.ndarray, valid: np.ndarray):
    """Measurement-level fusion: inverse-covariance weighted mean of the readings.

    v_seg : (N, K, 3) readings in the segment frame, g; Q_seg : (K, 3, 3) their covariances, g^2;
    valid : (N, K) bool.  Returns ``(v (N, 3) g, Q (N, 3, 3) g^2, count (N,))``; where no unit is
    valid, v = 0 and Q = 0 (callers treat those samples as having no data).
    """
    v, Q, count, _ = _fuse_readings(v_seg, Q_seg, valid)
    return v, Q, count


def _fuse_readings(v_seg, Q_seg, valid):
    """fuse_readings plus the smallest eigenvalue (N,) of the fused covariance.  The samples are grouped
    by which units are valid (one group when all are); per group the weights ``W_u = Qf Q_u^-1`` and
    ``Qf = (sum_u Q_u^-1)^-1`` are constants."""
    n, k, _ = v_seg.shape
    valid = np.asarray(valid, bool)
    Qinv = inv_small(Q_seg)
    lam = np.zeros(n)
    count = valid.sum(axis=1)
    v = np.zeros((n, 3))
    Q = np.zeros((n, 3, 3))
    if valid.all():
        groups = [(np.arange(k), slice(None))]                                # one group: every unit
    else:
        codes = valid.astype(np.int64) @ (1 << np.arange(k, dtype=np.int64))  # which units, as bits
        groups = [(np.nonzero((code >> np.arange(k)) & 1)[0], codes == code) for code in np.unique(codes)]
    for units, sel in groups:
        if not len(units):
            continue
        W, Qf, lam_f = _group_constants(Qinv, units)
        x = v_seg[sel] if len(units) == k else v_seg[sel][:, units]
        v[sel] = np.einsum("kij,nkj->ni", W, x)                               # sum_u W_u v_u
        Q[sel] = Qf
        lam[sel] = lam_f
    return v, Q, count, lam


def _group_constants(Qinv, units):
    """For the units ``units`` (indices) of one valid-unit pattern: the weights ``W_u = Q_f Q_u^-1``
    (u, 3, 3), ``Q_f = (sum_u Q_u^-1)^-1`` (3, 3) and the smallest eigenvalue of ``Q_f``."""
    Qf = inv_small(Qinv[units].sum(axis=0))
    W = Qf @ Qinv[units]                                                      # (u, 3, 3)
    return W, Qf, np.linalg.eigvalsh(Qf)[0]


MAX_TABLE_UNITS = 12
"""Most units on one segment for the compiled fusion (its table has a row per valid-unit pattern,
2**K); a segment with more takes the numpy path."""


def group_table(Q_segs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The compiled fusion's table for segments with reading covariances ``Q_segs`` (a list of
    (K_s, 3, 3) g^2): ``(W (T, Kmax, 3, 3), Q_f (T, 3, 3), lambda_min (T,))``, segment s owning the
    2**K_s rows from the sum of the earlier segments' counts, row = its first + pattern (bit u: unit
    u valid).  The same arithmetic as the numpy path (:func:`_group_constants`)."""
    kmax = max([1] + [len(Q) for Q in Q_segs])
    rows = sum(1 << len(Q) for Q in Q_segs)
    W = np.zeros((rows, kmax, 3, 3))
    Qf = np.zeros((rows, 3, 3))
    lam = np.zeros(rows)
    t = 0
    for Q in Q_segs:
        k = len(Q)
        Qinv = inv_small(np.asarray(Q, float))
        for code in range(1, 1 << k):
            units = np.nonzero((code >> np.arange(k)) & 1)[0]
            Wc, Qf[t + code], lam[t + code] = _group_constants(Qinv, units)
            W[t + code, units] = Wc
        t += 1 << k
    return W, Qf, lam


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


# ---------------------------------------------------------------------------- one segment
@dataclass
class SegmentFusion:
    """One joint's result over N samples.

    q_rad (N, ndof) angles; cov_rad2 (N, ndof, ndof) their covariance, including the parent's
    uncertainty; flags (N,) ``FLAG_*``; n_units (N,) units used; norm_g (N,) norm of the fused
    reading (1 g at rest); u_seg (N, 3) unit reference vector in the segment frame (for the
    children); cov_u_seg (N, 3, 3) its covariance.
    """

    q_rad: np.ndarray
    cov_rad2: np.ndarray
    flags: np.ndarray
    n_units: np.ndarray
    norm_g: np.ndarray
    u_seg: np.ndarray
    cov_u_seg: np.ndarray

    @property
    def sd_rad(self) -> np.ndarray:
        return np.sqrt(np.diagonal(self.cov_rad2, axis1=1, axis2=2))


def _fold_flags(joint, uP, v, hold, singular_deg):
    """FLAG_SINGULAR where a 2-DOF solution is near the fold (c3 small: the two branches merge)."""
    plan = joint_plan(joint, hold)
    if plan.i1 is None:
        return 0
    if plan.framed:     # in the joint's axes frame (see accmocap.angles.solve.JointPlan)
        uP, v = uP @ plan.C, v @ plan.FtC
    c1 = uP[:, plan.i1] / np.sqrt(sq_norms(uP))
    c2 = v[:, plan.i2] / np.maximum(np.sqrt(sq_norms(v)), TINY)
    c3sq = 1.0 - c1 ** 2 - c2 ** 2
    return np.where(c3sq < math.sin(math.radians(singular_deg)) ** 2, FLAG_SINGULAR, 0)


def _cap(V):
    """Scale rows/columns so that no variance exceeds VAR_CAP_RAD2 (correlations kept; a non-finite
    entry becomes the cap)."""
    dg = np.diagonal(V, axis1=-2, axis2=-1)
    if (dg <= VAR_CAP_RAD2).all() and np.isfinite(V).all():
        return V                                          # nothing to cap
    V = np.where(np.isfinite(V), V, VAR_CAP_RAD2)
    dg = np.diagonal(V, axis1=-2, axis2=-1)
    s = np.sqrt(np.minimum(1.0, VAR_CAP_RAD2 / np.maximum(dg, 1e-300)))
    return V * s[..., :, None] * s[..., None, :]


def _floor_and_cap(V, floor, fix):
    """Raise each variance to at least ``floor`` (N, d) (diagonal increments keep V PSD), except the
    DOFs ``fix``; then cap."""
    floor = np.array(floor, float)
    if fix:
        floor[:, fix] = 0.0
    inc = np.maximum(floor - np.diagonal(V, axis1=-2, axis2=-1), 0.0)
    return _cap(V + np.eye(V.shape[-1]) * inc[:, None, :])


def _hold_previous(q, missing, prev):
    """Rows flagged missing take the last good row before them (or ``prev``, or zeros); vectorised."""
    n = len(q)
    last_good = np.maximum.accumulate(np.where(missing, -1, np.arange(n)))
    start = np.zeros(q.shape[1]) if prev is None else np.asarray(prev, float)
    return np.where(missing[:, None], np.where(last_good[:, None] >= 0, q[np.maximum(last_good, 0)], start), q)


def fuse_segment(joint: Joint, u_parent: np.ndarray, v_seg: np.ndarray, Q_seg: np.ndarray, valid: np.ndarray,
                 prev_q: np.ndarray | None = None, *, cov_u_parent: np.ndarray | None = None,
                 mode: str = DEFAULT_MODE, hold: int | None = None, singular_deg: float = 10.0,
                 fixed_dofs=(), need_reference: bool = True,
                 extra_var_g2: np.ndarray | None = None) -> SegmentFusion:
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
    extra_var_g2 : (N,) variance in g^2 added on every axis of the fused reading (isotropic), e.g. the
        motion acceleration that a gravity-only reading carries (:class:`accmocap.methods.GravityMethod`
        estimates it); None: none.
    """
    check_mode(mode)
    v_seg = np.ascontiguousarray(v_seg, float)
    n, k, _ = v_seg.shape
    if mode == "measurement" and k <= MAX_TABLE_UNITS and jit_enabled():
        return _fuse_segment_compiled(joint, u_parent, v_seg, Q_seg, valid, prev_q, cov_u_parent, hold,
                                      singular_deg, tuple(fixed_dofs), need_reference, extra_var_g2)
    plan = joint_plan(joint, hold)
    d = plan.ndof
    valid = np.asarray(valid, bool)
    uP = np.asarray(u_parent, float)
    uP = uP / np.linalg.norm(uP, axis=1, keepdims=True)
    valid = valid & np.isfinite(v_seg).all(axis=2)
    count = valid.sum(axis=1)
    none = count == 0
    use = valid.copy()
    use[none, 0] = True                       # defined arithmetic where nothing is valid; overwritten below
    vv = np.where(use[..., None], v_seg, 0.0)
    vv[none, 0] = u_parent[none]
    v, Qf, _, lam = _fuse_readings(vv, Q_seg, use)
    if extra_var_g2 is not None:
        ex = np.asarray(extra_var_g2, float)
        Qf = Qf + ex[:, None, None] * _E3
        lam = lam + ex
    lam = lam[:, None]
    free, fix = _free_fixed(d, plan.h, tuple(fixed_dofs))
    lim = plan.lim
    n2 = (sq_norms(uP), sq_norms(v))                  # |u_P|^2, |v|^2: computed once for every kernel below
    if mode == "measurement":
        q, flags, _ = solve_joint(joint, uP, v, prev_q, singular_deg=singular_deg, hold=hold, sq_norms=n2)
        # J_P only where the parent vector is uncertain (it enters V and the children's covariance)
        JP, JS = angle_jacobian(joint, uP, v, q, hold, parent=cov_u_parent is not None, sq_norms=n2)
        if fix:
            if JP is not None:
                JP[:, fix] = 0.0
            JS[:, fix] = 0.0
        V_own = propagate_cov(JS, Qf)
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
        if extra_var_g2 is not None:
            ex = np.asarray(extra_var_g2, float)
            Qsk = Q_seg[None] + ex[:, None, None, None] * _E3       # (N, K, 3, 3)
            lam_k = lam_k[None] + ex[:, None]                         # (N, K)
        for u, (vk, _, _, cands) in enumerate(sols):
            dist = np.abs(wrap_pi(cands - ref[:, None])).sum(axis=2)
            xk = cands[np.arange(n), np.argmin(dist, axis=1)]
            xk = ref + wrap_pi(xk - ref)
            JPk, JSk = angle_jacobian(joint, uP, vk, xk, hold)
            JPk[:, fix] = 0.0
            xs[:, u] = xk
            JPs[:, u] = JPk
            Vk = _floor_and_cap(propagate_cov(JSk, Qsk[..., u, :, :]),
                                (lam_k[..., u] if lam_k.ndim == 1 else lam_k[:, u, None]) * angle_gain2(joint, uP, vk, xk, hold, parent=False)[1], fix)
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
    V_own = _floor_and_cap(V_own, lam * angle_gain2(joint, uP, v, q, hold, parent=False, sq_norms=n2)[1], fix)
    if cov_u_parent is not None:
        V = _cap(V_own + propagate_cov(JP, cov_u_parent))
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
    norm_g = np.sqrt(n2[1])
    if not need_reference:
        return SegmentFusion(q, V, flags.astype(np.int64, copy=False), count, norm_g, None, None)
    u_seg, M_P, M_q = reference_jacobian(joint, uP, q, parent=cov_u_parent is not None)
    if fix:
        M_q[:, :, fix] = 0.0
    cov_u = propagate_cov(M_q, V_own)
    if cov_u_parent is not None:
        B = M_P + M_q @ JP
        cov_u = cov_u + propagate_cov(B, cov_u_parent)
    return SegmentFusion(q, V, flags.astype(np.int64, copy=False), count, norm_g, u_seg, cov_u)


def _fuse_segment_compiled(joint, u_parent, v_seg, Q_seg, valid, prev_q, cov_u_parent, hold, singular_deg,
                           fixed_dofs, need_reference, extra_var_g2) -> SegmentFusion:
    """:func:`fuse_segment` (measurement mode) through the compiled kernel
    (:func:`accmocap.fuse._kernels.chain_rows` on one joint); the same numbers as the numpy path."""
    from ._kernels import CP_K, CP_NEED_REF, CP_PARENT, CP_T0, CP_U0, NC, run_chain
    n, k, _ = v_seg.shape
    ip, fp = packed_plan(joint, hold, fixed_dofs)
    d = joint.ndof
    ipc = np.zeros((1, NC), np.int64)
    ipc[0, :len(ip)] = ip
    ipc[0, CP_PARENT], ipc[0, CP_NEED_REF], ipc[0, CP_K], ipc[0, CP_U0], ipc[0, CP_T0] = -1, int(need_reference), k, 0, 0
    W, Qft, lamt = group_table([Q_seg])
    has_cp = cov_u_parent is not None
    CP = np.ascontiguousarray(cov_u_parent, float) if has_cp else np.zeros((1, 3, 3))
    has_ex = extra_var_g2 is not None
    ex = np.ascontiguousarray(np.asarray(extra_var_g2, float)[None]) if has_ex else np.zeros((1, 1))
    prev = np.zeros(d) if prev_q is None else np.asarray(prev_q, float)
    q = np.empty((n, d))
    V = np.empty((n, d, d))
    flags = np.empty((n, 1), np.int64)
    count = np.empty(n, np.int64)
    norm_g = np.empty(n)
    u_seg = np.empty((n, 3)) if need_reference else np.empty((1, 3))
    cov_u = np.empty((n, 3, 3)) if need_reference else np.empty((1, 3, 3))
    run_chain(ipc, fp[None].copy(), math.sin(math.radians(singular_deg)), v_seg, _EYE_K, True,
               np.ascontiguousarray(valid, bool), np.arange(k, dtype=np.int64), _ZERO3, W, Qft, lamt, ex, has_ex,
               np.inf, prev, prev_q is not None, np.zeros(d, bool), True, np.ascontiguousarray(u_parent, float), CP,
               has_cp, q, q, flags, V, count, norm_g, u_seg, cov_u, np.empty((1, 3)))
    if not need_reference:
        return SegmentFusion(q, V, flags[:, 0], count, norm_g, None, None)
    return SegmentFusion(q, V, flags[:, 0], count, norm_g, u_seg, cov_u)


_EYE_K = np.zeros((1, 3, 3))      # R_su of the one-joint call: not used (the readings are in the segment frame)
_ZERO3 = np.zeros(3)              # its "up": not used (the parent vector is given)


@functools.lru_cache(maxsize=1024)
def packed_plan(joint: Joint, hold: int | None, fixed_dofs: tuple = ()) -> tuple[np.ndarray, np.ndarray]:
    """The compiled kernels' rows ``(ip, fp)`` of a joint (:func:`accmocap.angles._kernels.pack_plan`),
    its held and unobservable DOFs fixed; cached (joints are immutable and hashed by identity)."""
    from ..angles._kernels import pack_plan
    plan = joint_plan(joint, hold)
    ip, fp = pack_plan(plan, _free_fixed(plan.ndof, plan.h, tuple(fixed_dofs))[1])
    ip.setflags(write=False)
    fp.setflags(write=False)
    return ip, fp


@functools.lru_cache(maxsize=256)
def _free_fixed(d: int, h: int | None, fixed: tuple) -> tuple[list, list]:
    """The DOF indices a joint estimates (``free``) and those held or unobservable (``fix``)."""
    free = [i for i in range(d) if i not in set(fixed) and not (d == 3 and i == h)]
    return free, [i for i in range(d) if i not in free]
