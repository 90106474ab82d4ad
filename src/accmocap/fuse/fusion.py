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
from dataclasses import dataclass

import numpy as np

from ..angles.jacobian import angle_gain2, angle_jacobian, reference_jacobian
from ..angles.solve import _F0, _TINY, _all, joint_plan
from ..angles.solve import (FLAG_AMBIGUOUS, FLAG_NO_DATA, FLAG_OUT_OF_LIMITS, FLAG_SINGULAR, FLAG_UNIT_EXCLUDED,
                            solve_joint, sq_norms, wrap_into_limits, wrap_pi)
from ..errors import AccmocapError
from ..errors import FusionError  # noqa: F401 (defined in errors.py, importable here too)
from ..model.body import Joint

__all__ = ["MODES", "DEFAULT_MODE", "VAR_CAP_RAD2", "FusionError", "SegmentFusion", "fuse_readings",
           "fuse_information", "fuse_segment", "segment_noise_cov", "inv_small"]

MODES = ("measurement", "information")
DEFAULT_MODE = "measurement"
"""Measured in docs/fusion.md: equal to the seed's information-level fusion within Monte Carlo error
away from singularities, better near them, and cheaper (one solve instead of K)."""

VAR_CAP_RAD2 = np.pi ** 2 / 3.0
"""Largest reported angle variance, rad^2: an angle uniform on the circle (sd = 104 deg)."""
_CAP0 = np.array(VAR_CAP_RAD2)      # as a 0-d array (a cheaper operand)
_CAP0.setflags(write=False)

_E = np.eye(3)
_EYES = {d: np.eye(d) for d in (1, 2, 3)}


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


def _sandwich(J, Q):
    """``J Q J^T`` for J (N, a, b) and a symmetric Q (b, b) or (N, b, b), by explicit sums over the
    small axes (several times faster than einsum or stacked matmul for b <= 3, and no BLAS threads):
    ``(J Q)[:, :, j] = sum_i J[:, :, i] Q[i, j]``, ``V[:, r, c] = sum_j (J Q)[:, r, j] J[:, c, j]``, each
    sum in index order.  Few samples: all entries at once (fewer numpy calls); many: entry by entry on
    contiguous (N,) arrays (2-3x faster than (N, a) column slices), leaving out the products with an
    exact zero of a constant Q where J is finite.  The two give the same numbers (up to the sign of an
    exact zero)."""
    b = J.shape[-1]
    if len(J) <= 32:
        # all products of a sum in one broadcast multiply, then the sum over its last axis in index order
        P = J[:, :, :, None] * (Q if Q.ndim == 2 else Q[:, None])      # (N, a, i, j): J[:, r, i] Q[i, j]
        JQ = P[:, :, 0]
        for i in range(1, b):
            JQ = JQ + P[:, :, i]
        P = JQ[:, :, None, :] * J[:, None, :, :]                        # (N, r, c, j): JQ[:, r, j] J[:, c, j]
        V = P[..., 0]
        for j in range(1, b):
            V = V + P[..., j]
        return V
    n, a = J.shape[:2]
    Jc = [[J[:, r, i].copy() for i in range(b)] for r in range(a)]          # contiguous (N,) entries
    if Q.ndim == 2:
        Qc = lambda i, j: Q[i, j]                                           # noqa: E731
    elif a > 1:                                   # each entry of a per-sample Q is read a times: contiguous
        Qe = [[Q[:, i, j].copy() for j in range(b)] for i in range(b)]
        Qc = lambda i, j: Qe[i][j]                                          # noqa: E731
    else:
        Qc = lambda i, j: Q[:, i, j]                                        # noqa: E731
    # a constant Q's exact zeros (a diagonal Q: six of nine) add only zeros where J is finite: skipped
    skip = Q.ndim == 2 and (Q == 0).any() and np.isfinite(J.sum())
    JQ = []
    for r in range(a):
        row = []
        for j in range(b):
            terms = [i for i in range(b) if not (skip and Q[i, j] == 0)]
            if not terms:
                row.append(np.zeros(n))
                continue
            x = Jc[r][terms[0]] * Qc(terms[0], j)
            for i in terms[1:]:
                x = x + Jc[r][i] * Qc(i, j)
            row.append(x)
        JQ.append(row)
    V = np.empty((n, a, a))
    for r in range(a):
        for c in range(a):      # the full matrix, not a mirrored triangle: V[r, c] and V[c, r] round alike
            x = JQ[r][0] * Jc[c][0]
            for j in range(1, b):
                x = x + JQ[r][j] * Jc[c][j]
            V[:, r, c] = x
    return V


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
        units = np.nonzero(pat)[0]
        v[sel] = _weighted_sum(v_seg[sel], {u: Qf @ Qinv[u] for u in units}, units)
        Q[sel] = Qf
        lam[sel] = np.linalg.eigvalsh(Qf)[0]
    return v, Q, count, lam


_ALL_VALID_CACHE: dict = {}


def _all_valid_fusion(Q_seg):
    """Constants of the measurement-level fusion when every unit is valid, for covariances (K, 3, 3):
    ``(W (K, 3, 3), Qf (3, 3), lam_min)``, the weights ``W_u = Qf Q_u^-1`` of the weighted mean, the
    fused covariance and its smallest eigenvalue: the same numbers as the per-pattern loop of
    :func:`_fuse_readings`, cached per covariance (they are per-model constants)."""
    key = (Q_seg.shape, Q_seg.tobytes())
    hit = _ALL_VALID_CACHE.get(key)
    if hit is None:
        Qinv = inv_small(Q_seg)
        Qf = inv_small(Qinv.sum(axis=0))
        W = np.stack([Qf @ Qinv[u] for u in range(len(Q_seg))])
        hit = (W, Qf, float(np.linalg.eigvalsh(Qf)[0]))
        if len(_ALL_VALID_CACHE) > 256:
            _ALL_VALID_CACHE.clear()
        _ALL_VALID_CACHE[key] = hit
    return hit


def _weighted_sum(v_seg, W, units):
    """``sum_u W_u v_u`` (N, 3) over the given units (finite readings), component by component on (N,)
    arrays; each component is summed in the same order for any N (no BLAS), so a chunk gives the same
    numbers as the whole recording (few or many samples: the same up to the sign of an exact zero)."""
    if v_seg.shape[0] <= 32:   # few samples: every product in one broadcast multiply, then the same sums
        units = list(units)
        if isinstance(W, np.ndarray) and units == list(range(v_seg.shape[1])) == list(range(len(W))):
            x, Wu = v_seg, W                                     # every unit (the all-valid path)
        else:
            x, Wu = v_seg[:, units], np.stack([W[u] for u in units])
        P = x[:, :, None, :] * Wu                                # (N, u, i, c): v_u[c] W_u[i, c]
        T = P[..., 0] + P[..., 1] + P[..., 2]                    # (N, u, i), summed over c in order
        acc = T[:, 0]
        for m in range(1, len(units)):
            acc = acc + T[:, m]
        return acc
    out = np.empty((v_seg.shape[0], 3))
    x = [[v_seg[:, u, c].copy() for c in range(3)] for u in units]     # contiguous: faster sums
    for i in range(3):
        acc = None
        for xu, u in zip(x, units):
            # exact zero weights (units square to their segment with diagonal noise: six of nine) are
            # left out: the readings here are finite, so they add only zeros
            cs = [c for c in range(3) if W[u][i, c] != 0]
            if not cs:
                continue
            t = xu[cs[0]] * W[u][i, cs[0]]
            for c in cs[1:]:
                t = t + xu[c] * W[u][i, c]
            acc = t if acc is None else acc + t
        out[:, i] = 0.0 if acc is None else acc
    return out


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


def _row_norm(x):
    """``np.linalg.norm(x, axis=1, keepdims=True)`` for x (N, 3), the same sum written out (less overhead)."""
    return _row_norm1(x)[:, None]


def _row_norm1(x):
    """:func:`_row_norm` as (N,)."""
    x0, x1, x2 = x[:, 0], x[:, 1], x[:, 2]
    return np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)


@functools.lru_cache(maxsize=64)
def _sin2_deg(deg: float) -> float:
    """``sin(deg)^2`` as numpy computes it (the fold threshold), once per angle."""
    out = np.array(np.sin(np.radians(deg)) ** 2)       # (0-d: a cheaper operand than a numpy scalar)
    out.setflags(write=False)
    return out


def _fold_flags(joint, uP, v, hold, singular_deg):
    """FLAG_SINGULAR where a 2-DOF solution is near the fold (c3 small: the two branches merge)."""
    plan = joint_plan(joint, hold)
    if plan.i1 is None:
        return 0
    if plan.framed:     # in the joint's axes frame (see accmocap.angles.solve.JointPlan)
        uP, v = uP @ plan.C, v @ plan.FtC
    c1 = uP[:, plan.i1] / _row_norm1(uP)                       # the used components of P and S only
    c2 = v[:, plan.i2] / np.maximum(_row_norm1(v), _TINY)
    c3sq = 1.0 - c1 ** 2 - c2 ** 2
    return np.where(c3sq < _sin2_deg(singular_deg), FLAG_SINGULAR, 0)


def _cap(V):
    """Scale rows/columns so that no variance exceeds VAR_CAP_RAD2 (correlations kept)."""
    dg = V.diagonal(0, -2, -1)
    # (a finite sum means every entry is finite; an overflow to inf only takes the general path, which
    # then scales by exactly 1)
    if _all(dg <= _CAP0) and np.isfinite(V.sum()):
        return V
    V = np.where(np.isfinite(V), V, VAR_CAP_RAD2)
    dg = np.diagonal(V, axis1=-2, axis2=-1)
    s = np.sqrt(np.minimum(1.0, VAR_CAP_RAD2 / np.maximum(dg, 1e-300)))
    return V * s[..., :, None] * s[..., None, :]


def _floor_and_cap(V, floor, fix, floor_is_new=False):
    """Raise each variance to at least ``floor`` (N, d) (diagonal increments keep V PSD), then cap.
    ``floor_is_new``: floor is the caller's own temporary (changed here instead of copied)."""
    if fix:
        if not floor_is_new:
            floor = floor.copy()
        floor[:, fix] = 0.0
    V = V.copy()                        # (C-contiguous)
    d = V.shape[-1]
    dg = V.reshape(len(V), d * d)[:, ::d + 1]      # a writeable view of the diagonals
    inc = np.maximum(floor - dg, _F0)
    if np.isfinite(inc.sum()):          # only the diagonal changes (what + I * inc gives, up to the sign of zeros)
        dg += inc
    else:                               # NaN / inf: the full expression, which spreads them as before
        V = V + _EYES[V.shape[-1]] * inc[:, None, :]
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
    plan = joint_plan(joint, hold)
    d = plan.ndof
    valid = np.asarray(valid, bool)
    uP = np.asarray(u_parent, float)
    uP = uP / _row_norm(uP)
    # (a finite sum means every reading is finite; an overflow to inf only sends us down the general path)
    all_valid = bool(k and _all(valid) and np.isfinite(v_seg.sum()))
    if all_valid:
        # every unit valid in every sample (the common case): constant weights, one matrix product
        W, Qf, lam = _all_valid_fusion(Q_seg)
        v = _weighted_sum(v_seg, W, range(k))
        count = np.empty(n, np.int64)         # np.full(n, k), in fewer steps
        count.fill(k)
        none = None
        use, vv = valid, v_seg
    else:
        valid = valid & np.isfinite(v_seg).all(axis=2)
        count = valid.sum(axis=1)
        none = count == 0
        use = valid.copy()
        use[none, 0] = True                       # defined arithmetic where nothing is valid; overwritten below
        vv = np.where(use[..., None], v_seg, 0.0)
        if none.any():
            vv[none, 0] = u_parent[none]
        else:
            none = None
        v, Qf, _, lam = _fuse_readings(vv, Q_seg, use)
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
            dist = np.abs(wrap_pi(cands - ref[:, None])).sum(axis=2)
            xk = cands[np.arange(n), np.argmin(dist, axis=1)]
            xk = ref + wrap_pi(xk - ref)
            JPk, JSk = angle_jacobian(joint, uP, vk, xk, hold)
            JPk[:, fix] = 0.0
            xs[:, u] = xk
            JPs[:, u] = JPk
            Vk = _floor_and_cap(_sandwich(JSk, Qsk[u]), lam_k[u] * angle_gain2(joint, uP, vk, xk, hold, parent=False)[1],
                                 fix)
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
    V_own = _floor_and_cap(V_own, lam * angle_gain2(joint, uP, v, q, hold, parent=False, sq_norms=n2)[1], fix,
                           floor_is_new=True)
    if cov_u_parent is not None:
        V = _cap(V_own + _sandwich(JP, cov_u_parent))
    else:
        V = V_own
    if not all_valid:
        flags = flags | np.where(count < k, FLAG_UNIT_EXCLUDED, 0)
    if none is not None:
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
    cov_u = _sandwich(M_q, V_own)
    if cov_u_parent is not None:
        B = M_P + np.einsum("nik,nkj->nij", M_q, JP)
        cov_u = cov_u + _sandwich(B, cov_u_parent)
    return SegmentFusion(q, V, flags.astype(np.int64, copy=False), count, norm_g, u_seg, cov_u)


@functools.lru_cache(maxsize=256)
def _free_fixed(d: int, h: int | None, fixed: tuple) -> tuple[list, list]:
    """The DOF indices a joint estimates (``free``) and those held or unobservable (``fix``)."""
    free = [i for i in range(d) if i not in set(fixed) and not (d == 3 and i == h)]
    return free, [i for i in range(d) if i not in free]
