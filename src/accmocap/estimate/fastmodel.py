"""A lean, per-model compiled form of the Newton-Euler sensor model for many points at once.

:func:`accmocap.kinematics.sensor_model` is general and returns every intermediate quantity; the
model-based estimator only needs the specific force of every unit, for a few dozen state points
per frame (sigma points), thousands of times a second.  :class:`SpecificForceModel` computes the
same quantity with the same equations (seed eq. 38-46, written in world coordinates) but with the
model's structure unrolled once at construction, rotations built from precomputed templates, and
the motion terms of all units on a segment folded into one matrix per segment:

``a_unit = a_joint + (S(alpha) + S(omega)^2) (R_world_segment p_unit)``,
``S(alpha) + S(omega)^2 = S(alpha) + omega omega^T - |omega|^2 I``.

It is tested against :func:`accmocap.kinematics.sensor_model` to 1e-12 g (``tests/test_estimate.py``).

Where numba is installed (:mod:`accmocap._jit`) the same equations run as one compiled loop over the
points (:func:`_sf_kernel`: per point, the chain once, 3-vectors and 3x3 matrices in registers),
tens of times faster than the array calls for the few dozen points of a frame; the numpy path is
the reference, and ``tests/test_estimate_jit.py`` checks the two agree to 1e-12 on random inputs.
"""

from __future__ import annotations

import numpy as np

from .._jit import jit_enabled, njit
from ..kinematics.forward import G0_MPS2
from ..kinematics.rotations import AXIS_INDEX
from ..model.body import WORLD, BodyModel

__all__ = ["SpecificForceModel"]


def _templates(axis: str):
    """Constant matrices (E0, Ec, Es) with ``R_axis(q) = E0 + cos(q) Ec + sin(q) Es``."""
    i = AXIS_INDEX[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    E0 = np.zeros((3, 3))
    Ec = np.zeros((3, 3))
    Es = np.zeros((3, 3))
    E0[i, i] = 1.0
    Ec[j, j] = Ec[k, k] = 1.0
    Es[j, k] = -1.0
    Es[k, j] = 1.0
    return E0, Ec, Es


def _cross(a, b):
    """Row-wise cross product of (N, 3) arrays (cheaper than ``np.cross`` for small N)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=1)


def _motion_matrix(w, al):
    """``S(alpha) + S(omega) S(omega)`` (N, 3, 3): maps a lever arm to its acceleration."""
    M = w[:, :, None] * w[:, None, :]
    sq = np.einsum("ni,ni->n", w, w)
    M[:, 0, 0] -= sq
    M[:, 1, 1] -= sq
    M[:, 2, 2] -= sq
    M[:, 0, 1] -= al[:, 2]
    M[:, 1, 0] += al[:, 2]
    M[:, 0, 2] += al[:, 1]
    M[:, 2, 0] -= al[:, 1]
    M[:, 1, 2] -= al[:, 0]
    M[:, 2, 1] += al[:, 0]
    return M


@njit
def _sf_kernel(q, qd, qdd, root_a, seg_parent, seg_origin, seg_off, seg_nax, seg_axes, unit_seg, unit_pos,
               unit_RT, g_hat, inv_g0, gyro, f_out, w_out):
    """The compiled twin of :meth:`SpecificForceModel._evaluate` (same equations, one point at a time).

    q, qd, qdd (N, D) rad, rad/s, rad/s^2; root_a (N, 3) m/s^2 world (zeros: a fixed root); per segment
    s (model order, parents first): ``seg_parent`` (-1: world), ``seg_origin`` (3,) m in the parent,
    ``seg_off`` its first DOF, ``seg_nax`` its axes, ``seg_axes`` (S, 3) their indices (0 x, 1 y, 2 z);
    per unit k: ``unit_seg``, ``unit_pos`` (K, 3) m segment frame, ``unit_RT`` (K, 3, 3) R_unit_segment;
    ``g_hat`` (3,) the gravity direction (world); ``inv_g0`` 1 / g (s^2/m).  Writes f_out (N, K, 3) g and,
    with ``gyro``, w_out (N, K, 3) rad/s (unit frames)."""
    N = q.shape[0]
    S = seg_parent.shape[0]
    K = unit_seg.shape[0]
    Rw = np.empty((S, 3, 3))
    Wv = np.empty((S, 3))
    AL = np.empty((S, 3))
    Aj = np.empty((S, 3))
    MR = np.empty((S, 3, 3))
    R = np.empty((3, 3))
    Rn = np.empty((3, 3))
    M = np.empty((3, 3))
    wr = np.empty(3)
    ar = np.empty(3)
    ax = np.empty(3)
    v = np.empty(3)
    for n in range(N):
        for s in range(S):
            off = seg_off[s]
            for k in range(seg_nax[s]):
                ai = seg_axes[s, k]
                qk = q[n, off + k]
                qdk = qd[n, off + k]
                qddk = qdd[n, off + k]
                c = np.cos(qk)
                sn = np.sin(qk)
                j = (ai + 1) % 3
                l = (ai + 2) % 3
                if k == 0:
                    for r in range(3):
                        wr[r] = 0.0
                        ar[r] = 0.0
                        for cc in range(3):
                            R[r, cc] = 0.0
                    wr[ai] = qdk
                    ar[ai] = qddk
                    R[ai, ai] = 1.0
                    R[j, j] = c
                    R[l, l] = c
                    R[j, l] = -sn
                    R[l, j] = sn
                else:
                    for r in range(3):
                        ax[r] = R[r, ai]
                    cx0 = wr[1] * ax[2] - wr[2] * ax[1]
                    cx1 = wr[2] * ax[0] - wr[0] * ax[2]
                    cx2 = wr[0] * ax[1] - wr[1] * ax[0]
                    ar[0] += ax[0] * qddk + cx0 * qdk
                    ar[1] += ax[1] * qddk + cx1 * qdk
                    ar[2] += ax[2] * qddk + cx2 * qdk
                    for r in range(3):
                        wr[r] += ax[r] * qdk
                    # R_rel @ R_axis(q): column ai unchanged, columns j, l rotated
                    for r in range(3):
                        rj = R[r, j]
                        rl = R[r, l]
                        Rn[r, ai] = R[r, ai]
                        Rn[r, j] = rj * c + rl * sn
                        Rn[r, l] = -rj * sn + rl * c
                    for r in range(3):
                        for cc in range(3):
                            R[r, cc] = Rn[r, cc]
            p = seg_parent[s]
            if p < 0:
                for r in range(3):
                    Aj[s, r] = root_a[n, r]
                    Wv[s, r] = wr[r]
                    AL[s, r] = ar[r]
                    for cc in range(3):
                        Rw[s, r, cc] = R[r, cc]
            else:
                for r in range(3):
                    Aj[s, r] = Aj[p, r] + MR[p, r, 0] * seg_origin[s, 0] + MR[p, r, 1] * seg_origin[s, 1] \
                        + MR[p, r, 2] * seg_origin[s, 2]
                for r in range(3):
                    v[r] = Rw[p, r, 0] * wr[0] + Rw[p, r, 1] * wr[1] + Rw[p, r, 2] * wr[2]     # w_rel, world
                c0 = Wv[p, 1] * v[2] - Wv[p, 2] * v[1]
                c1 = Wv[p, 2] * v[0] - Wv[p, 0] * v[2]
                c2 = Wv[p, 0] * v[1] - Wv[p, 1] * v[0]
                AL[s, 0] = AL[p, 0] + (Rw[p, 0, 0] * ar[0] + Rw[p, 0, 1] * ar[1] + Rw[p, 0, 2] * ar[2]) + c0
                AL[s, 1] = AL[p, 1] + (Rw[p, 1, 0] * ar[0] + Rw[p, 1, 1] * ar[1] + Rw[p, 1, 2] * ar[2]) + c1
                AL[s, 2] = AL[p, 2] + (Rw[p, 2, 0] * ar[0] + Rw[p, 2, 1] * ar[1] + Rw[p, 2, 2] * ar[2]) + c2
                for r in range(3):
                    Wv[s, r] = Wv[p, r] + v[r]
                    for cc in range(3):
                        Rw[s, r, cc] = Rw[p, r, 0] * R[0, cc] + Rw[p, r, 1] * R[1, cc] + Rw[p, r, 2] * R[2, cc]
            # S(alpha) + omega omega^T - |omega|^2 I, times R_world_segment
            w0 = Wv[s, 0]
            w1 = Wv[s, 1]
            w2 = Wv[s, 2]
            sq = w0 * w0 + w1 * w1 + w2 * w2
            M[0, 0] = w0 * w0 - sq
            M[1, 1] = w1 * w1 - sq
            M[2, 2] = w2 * w2 - sq
            M[0, 1] = w0 * w1 - AL[s, 2]
            M[1, 0] = w1 * w0 + AL[s, 2]
            M[0, 2] = w0 * w2 + AL[s, 1]
            M[2, 0] = w2 * w0 - AL[s, 1]
            M[1, 2] = w1 * w2 - AL[s, 0]
            M[2, 1] = w2 * w1 + AL[s, 0]
            for r in range(3):
                for cc in range(3):
                    MR[s, r, cc] = M[r, 0] * Rw[s, 0, cc] + M[r, 1] * Rw[s, 1, cc] + M[r, 2] * Rw[s, 2, cc]
        for u in range(K):
            s = unit_seg[u]
            for r in range(3):
                v[r] = (Aj[s, r] + MR[s, r, 0] * unit_pos[u, 0] + MR[s, r, 1] * unit_pos[u, 1]
                        + MR[s, r, 2] * unit_pos[u, 2]) * inv_g0 - g_hat[r]
            for r in range(3):       # R_world_segment^T v: segment frame
                ax[r] = Rw[s, 0, r] * v[0] + Rw[s, 1, r] * v[1] + Rw[s, 2, r] * v[2]
            for r in range(3):
                f_out[n, u, r] = unit_RT[u, r, 0] * ax[0] + unit_RT[u, r, 1] * ax[1] + unit_RT[u, r, 2] * ax[2]
            if gyro:
                for r in range(3):
                    ax[r] = Rw[s, 0, r] * Wv[s, 0] + Rw[s, 1, r] * Wv[s, 1] + Rw[s, 2, r] * Wv[s, 2]
                for r in range(3):
                    w_out[n, u, r] = unit_RT[u, r, 0] * ax[0] + unit_RT[u, r, 1] * ax[1] + unit_RT[u, r, 2] * ax[2]


class SpecificForceModel:
    """``f_g(q, qd, qdd, root_a) -> (N, K, 3)``: every unit's ideal reading, in g, unit frame.

    Same result as ``sensor_model(model, q, qd, qdd, root_a).f_unit_g``, faster for small N.
    """

    def __init__(self, model: BodyModel):
        self.model = model
        self.n_units = len(model.units)
        # joints about vectors, with a frame rotation or free: the general sensor model (same numbers)
        self._general = not all(j.plain or (np.array_equal(j.R_parent_axes, np.eye(3))
                                            and np.array_equal(j.frame_rotation, np.eye(3)))
                                for j in model.joints)
        seg_index = {s: i for i, s in enumerate(model.segments)}
        self._joints = []
        for j in model.joints:
            parent = -1 if j.parent == WORLD else seg_index[j.parent]
            axes = [(AXIS_INDEX[a], *_templates(a)) for a in j.axes]
            self._joints.append((parent, np.array(j.origin_m), j.dof_offset, axes))
        # units grouped per segment: positions (3, k_s), and R_unit_segment stacked for the output
        self._units = []
        for s in model.segments:
            us = model.units_on(s)
            if us:
                P = np.stack([u.position_m for u in us], axis=1)               # (3, k_s)
                RT = np.stack([u.R_segment_unit.T for u in us])                # (k_s, 3, 3) R_unit_segment
                self._units.append((seg_index[s], [u.index for u in us], P, RT))
        self._g_hat = np.array(model.gravity_world)
        # the same structure as flat arrays, for the compiled kernel
        S = len(self._joints)
        self._k_parent = np.array([jt[0] for jt in self._joints], dtype=np.int64)
        self._k_origin = np.array([jt[1] for jt in self._joints], float).reshape(S, 3)
        self._k_off = np.array([jt[2] for jt in self._joints], dtype=np.int64)
        self._k_nax = np.array([len(jt[3]) for jt in self._joints], dtype=np.int64)
        self._k_axes = np.zeros((S, 3), dtype=np.int64)
        for s_i, jt in enumerate(self._joints):
            for k, ax in enumerate(jt[3]):
                self._k_axes[s_i, k] = ax[0]
        u_seg = np.zeros(self.n_units, dtype=np.int64)
        u_pos = np.zeros((self.n_units, 3))
        u_RT = np.zeros((self.n_units, 3, 3))
        for s_i, idx, Pm, RT in self._units:
            for c, k in enumerate(idx):
                u_seg[k], u_pos[k], u_RT[k] = s_i, Pm[:, c], RT[c]
        self._k_useg, self._k_upos, self._k_uRT = u_seg, u_pos, u_RT

    def __call__(self, q, qd, qdd, root_a_world_mps2=None) -> np.ndarray:
        return self._evaluate(q, qd, qdd, root_a_world_mps2, False)

    def with_gyro(self, q, qd, qdd, root_a_world_mps2=None):
        """``(f_g (N, K, 3) in g, omega (N, K, 3) in rad/s)``: every unit's ideal accelerometer and
        gyroscope readings, unit frame, from the same pass over the chain.  The gyroscope's is the
        segment's angular velocity (the sum of its joints' rates, Newton-Euler forward recursion) in
        the unit's frame, ``R_unit_segment R_world_segment^T omega_world``; it depends on q and qd
        only.  Same numbers as ``sensor_model(...).omega_unit_radps``."""
        return self._evaluate(q, qd, qdd, root_a_world_mps2, True)

    def _evaluate(self, q, qd, qdd, root_a_world_mps2, gyro: bool):
        if self._general:
            from ..kinematics.forward import sensor_model
            sk = sensor_model(self.model, q, qd, qdd, root_a_world_mps2)
            return (sk.f_unit_g, sk.omega_unit_radps) if gyro else sk.f_unit_g
        if jit_enabled():
            return self._compiled(q, qd, qdd, root_a_world_mps2, gyro)
        return self._numpy(q, qd, qdd, root_a_world_mps2, gyro)

    def _compiled(self, q, qd, qdd, root_a_world_mps2, gyro: bool):
        """:func:`_sf_kernel` on contiguous float64 copies (one compiled signature)."""
        q = np.ascontiguousarray(q, dtype=float)
        n = q.shape[0]
        if root_a_world_mps2 is None:
            root = np.zeros((n, 3))
        else:
            root = np.ascontiguousarray(np.broadcast_to(np.asarray(root_a_world_mps2, float), (n, 3)))
        f = np.empty((n, self.n_units, 3))
        w = np.empty((n, self.n_units, 3)) if gyro else np.empty((0, self.n_units, 3))
        _sf_kernel(q, np.ascontiguousarray(qd, dtype=float), np.ascontiguousarray(qdd, dtype=float), root,
                   self._k_parent, self._k_origin, self._k_off, self._k_nax, self._k_axes, self._k_useg,
                   self._k_upos, self._k_uRT, self._g_hat, 1.0 / G0_MPS2, gyro, f, w)
        return (f, w) if gyro else f

    def _numpy(self, q, qd, qdd, root_a_world_mps2, gyro: bool):
        """The reference path: the chain as array calls over all points at once."""
        n = q.shape[0]
        n_seg = len(self._joints)
        R_w = [None] * n_seg
        W = [None] * n_seg
        AL = [None] * n_seg
        A = [None] * n_seg
        MR = [None] * n_seg   # motion matrix times R_world_segment, for lever arms in segment coordinates
        zeros = None
        for s, (parent, origin, off, axes) in enumerate(self._joints):
            # relative rotation, angular velocity and acceleration in the parent frame (moving axes)
            R_rel = None
            w_rel = None
            al_rel = None
            for k, (ai, E0, Ec, Es) in enumerate(axes):
                qk = q[:, off + k]
                qdk = qd[:, off + k, None]
                qddk = qdd[:, off + k, None]
                if R_rel is None:
                    e = np.zeros(3)
                    e[ai] = 1.0
                    w_rel = e * qdk
                    al_rel = e * qddk
                else:
                    ax = R_rel[:, :, ai]
                    al_rel = al_rel + ax * qddk + _cross(w_rel, ax) * qdk
                    w_rel = w_rel + ax * qdk
                Rk = E0 + np.cos(qk)[:, None, None] * Ec + np.sin(qk)[:, None, None] * Es
                R_rel = Rk if R_rel is None else R_rel @ Rk
            if parent < 0:
                if zeros is None:
                    zeros = np.zeros((n, 3))
                a_j = zeros if root_a_world_mps2 is None else np.broadcast_to(root_a_world_mps2, (n, 3))
                R_w[s] = R_rel
                W[s] = w_rel
                AL[s] = al_rel
            else:
                Rp = R_w[parent]
                a_j = A[parent] + MR[parent] @ origin
                w_rel_w = (Rp @ w_rel[:, :, None])[:, :, 0]
                R_w[s] = Rp @ R_rel
                W[s] = W[parent] + w_rel_w
                AL[s] = AL[parent] + (Rp @ al_rel[:, :, None])[:, :, 0] + _cross(W[parent], w_rel_w)
            A[s] = a_j
            MR[s] = _motion_matrix(W[s], AL[s]) @ R_w[s]
        f = np.empty((n, self.n_units, 3))
        g = self._g_hat
        for s, idx, P, RT in self._units:
            a_u = A[s][:, :, None] + MR[s] @ P                                  # (N, 3, k_s) world
            v = a_u * (1.0 / G0_MPS2) - g[None, :, None]
            f_seg = np.swapaxes(R_w[s], 1, 2) @ v                              # (N, 3, k_s) segment frame
            f[:, idx, :] = np.einsum("kij,njk->nki", RT, f_seg)
        if not gyro:
            return f
        w = np.empty((n, self.n_units, 3))
        for s, idx, P, RT in self._units:
            w_seg = (np.swapaxes(R_w[s], 1, 2) @ W[s][:, :, None])[:, :, 0]     # (N, 3) segment frame
            w[:, idx, :] = np.einsum("kij,nj->nki", RT, w_seg)
        return f, w
