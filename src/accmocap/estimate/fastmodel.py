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
"""

from __future__ import annotations

import numpy as np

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
