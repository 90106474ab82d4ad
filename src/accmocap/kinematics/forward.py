"""Forward kinematics and the Newton-Euler sensor model (seed eq. 38-45), vectorised over time.

The recursion runs from the root outwards.  It is written in world coordinates (the seed writes
K. S. Fu's recursion in each link's own frame; the two are the same equations rotated), then each
unit's quantities are rotated into the unit's own frame at the end:

* ``omega_s = omega_p + R_world_parent @ omega_rel``                       (angular velocity, rad/s)
* ``alpha_s = alpha_p + R_world_parent @ alpha_rel + omega_p x (R_world_parent @ omega_rel)``
* ``a_joint = a_p + alpha_p x r + omega_p x (omega_p x r)``, ``r = R_world_parent @ origin``
* ``a_unit  = a_joint + alpha_s x r_u + omega_s x (omega_s x r_u)``, ``r_u = R_world_segment @ p_u``
* reading ``f_unit = R_world_unit.T @ (a_unit / g0 - g_hat)``  in g.

``omega_rel`` and ``alpha_rel`` are the joint's relative angular velocity and acceleration in the
parent frame, summed over its 1-3 axes (each axis carried by the rotations before it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import MotionError
from ..model.body import WORLD, BodyModel, Joint
from .rotations import AXIS_INDEX, axis_rotation

__all__ = ["G0_MPS2", "SegmentState", "SensorKinematics", "forward_kinematics", "joint_rotation",
           "sensor_model", "unit_world_poses"]

G0_MPS2 = 9.80665
"""Standard gravity, m/s^2: the size of 1 g."""


def _as_2d(q: np.ndarray, ndof: int, name: str) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim == 1:
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != ndof:
        raise MotionError(f"{name} must have shape (N, {ndof}) (time first, one column per DOF), got {q.shape}")
    return q


def joint_rotation(joint: Joint, q_joint: np.ndarray) -> np.ndarray:
    """``R_parent_segment`` (N, 3, 3) for one joint's angles ``q_joint`` (N, ndof) in radians:
    ``C R_a1(q1) R_a2(q2) R_a3(q3) C^T F`` (``C`` the joint's axes frame, ``F`` its frame rotation;
    both the identity for a joint about the parent's own axes)."""
    R = None
    for k, ax in enumerate(joint.axes):
        Rk = axis_rotation(ax, q_joint[:, k])
        R = Rk if R is None else R @ Rk
    return _framed(joint, R)


def _framed(joint: Joint, R_axes: np.ndarray) -> np.ndarray:
    """``C R_axes C^T F`` for a joint's rotation in its axes frame (the same array for a plain joint)."""
    if joint.plain or (np.array_equal(joint.R_parent_axes, np.eye(3))
                       and np.array_equal(joint.frame_rotation, np.eye(3))):
        return R_axes
    C, F = joint.R_parent_axes, joint.frame_rotation
    return C @ R_axes @ (C.T @ F)


def _translation(model: BodyModel, translation_m, n: int, name: str) -> dict[str, np.ndarray]:
    """Per free joint, its (N, 3) translation (world frame) from the (N, 3 F) array ``translation_m``."""
    free = model.free_joints
    if translation_m is None or not free:
        if translation_m is not None and np.size(translation_m):
            raise MotionError(f"{name} given, but model '{model.name}' has no free joint")
        return {}
    t = np.asarray(translation_m, dtype=float)
    if t.ndim == 1:
        t = t[None, :]
    t = np.broadcast_to(t, (n, t.shape[1])) if t.shape[0] == 1 else t
    if t.shape != (n, 3 * len(free)):
        raise MotionError(f"{name} must have shape (N, {3 * len(free)}) (columns "
                          f"{', '.join(model.translation_names)}), got {t.shape}")
    return {j.name: t[:, 3 * i:3 * i + 3] for i, j in enumerate(free)}


@dataclass(frozen=True)
class SegmentState:
    """World-frame state of one segment frame over time (all arrays time first).

    R_world_segment (N,3,3); p_world_m (N,3) position of the joint centre;
    omega_world_radps (N,3); alpha_world_radps2 (N,3) angular acceleration;
    a_world_mps2 (N,3) acceleration of the joint centre (not including gravity).
    """

    R_world_segment: np.ndarray
    p_world_m: np.ndarray
    omega_world_radps: np.ndarray | None = None
    alpha_world_radps2: np.ndarray | None = None
    a_world_mps2: np.ndarray | None = None


def forward_kinematics(model: BodyModel, q_rad: np.ndarray, root_p_world_m: np.ndarray | None = None,
                       translation_m: np.ndarray | None = None) -> dict[str, SegmentState]:
    """Pose of every segment frame.

    Parameters
    ----------
    q_rad : (N, ndof) joint angles, radians, columns in ``model.dof_names`` order.
    root_p_world_m : optional (N, 3) translation of the world joints' parent ("moving root").
    translation_m : optional (N, 3 F) translations of the model's free joints, metres, world frame,
        columns ``model.translation_names``: a free joint's centre is at ``origin + t``.
    """
    q = _as_2d(q_rad, model.ndof, "q_rad")
    n = q.shape[0]
    root_p = np.zeros((n, 3)) if root_p_world_m is None else np.broadcast_to(root_p_world_m, (n, 3))
    trans = _translation(model, translation_m, n, "translation_m")
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    out: dict[str, SegmentState] = {}
    for j in model.joints:
        if j.parent == WORLD:
            Rp, pp = eye, root_p
        else:
            parent = out[j.parent]
            Rp, pp = parent.R_world_segment, parent.p_world_m
        R = Rp @ joint_rotation(j, q[:, j.dof_slice])
        p = pp + Rp @ j.origin_m
        if j.name in trans:
            p = p + trans[j.name]
        out[j.segment] = SegmentState(R_world_segment=R, p_world_m=p)
    return out


def unit_world_poses(model: BodyModel, q_rad: np.ndarray, root_p_world_m=None, translation_m=None):
    """``(R_world_unit (N,K,3,3), p_world_unit_m (N,K,3))`` from forward kinematics."""
    segs = forward_kinematics(model, q_rad, root_p_world_m, translation_m)
    R = np.stack([segs[u.segment].R_world_segment @ u.R_segment_unit for u in model.units], axis=1)
    p = np.stack([segs[u.segment].p_world_m + segs[u.segment].R_world_segment @ u.position_m
                  for u in model.units], axis=1)
    return R, p


@dataclass(frozen=True)
class SensorKinematics:
    """What each unit experiences, in the unit's own frame (time first, K units).

    f_unit_g (N,K,3): specific force in g, the ideal reading;
    omega_unit_radps (N,K,3); alpha_unit_radps2 (N,K,3);
    R_world_unit (N,K,3,3); segments: the per-segment world states.
    """

    f_unit_g: np.ndarray
    omega_unit_radps: np.ndarray
    alpha_unit_radps2: np.ndarray
    R_world_unit: np.ndarray
    segments: dict[str, SegmentState]


def _joint_rates(joint: Joint, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray):
    """Relative angular velocity and acceleration of a joint, in the parent frame."""
    n = q.shape[0]
    R_partial = np.broadcast_to(np.eye(3), (n, 3, 3))
    omega = np.zeros((n, 3))
    alpha = np.zeros((n, 3))
    for k, ax in enumerate(joint.axes):
        axis_p = R_partial[:, :, AXIS_INDEX[ax]]          # R_{k-1} e_ak, (N,3)
        alpha = alpha + axis_p * qdd[:, k:k + 1] + np.cross(omega, axis_p) * qd[:, k:k + 1]
        omega = omega + axis_p * qd[:, k:k + 1]
        R_partial = R_partial @ axis_rotation(ax, q[:, k])
    if not joint.plain:             # from the axes frame to the parent frame (C), then the frame rotation
        C = joint.R_parent_axes
        return _framed(joint, R_partial), omega @ C.T, alpha @ C.T
    return R_partial, omega, alpha


def sensor_model(model: BodyModel, q_rad, qd_radps, qdd_radps2,
                 root_a_world_mps2: np.ndarray | None = None,
                 root_p_world_m: np.ndarray | None = None, *,
                 translation_m: np.ndarray | None = None,
                 translation_acc_mps2: np.ndarray | None = None) -> SensorKinematics:
    """Newton-Euler recursion: each unit's specific force, angular velocity and acceleration.

    Parameters
    ----------
    q_rad, qd_radps, qdd_radps2 : (N, ndof) joint angles, rates and accelerations.
    root_a_world_mps2 : optional (N, 3) linear acceleration of the root (a moving base), m/s^2.
    root_p_world_m : optional (N, 3) position of the root, m (only changes positions).
    translation_m, translation_acc_mps2 : optional (N, 3 F) translations of the free joints and
        their second derivatives (world frame, m and m/s^2, columns ``model.translation_names``).

    Returns
    -------
    SensorKinematics with ``f_unit_g`` the ideal readings in g.
    """
    q = _as_2d(q_rad, model.ndof, "q_rad")
    qd = _as_2d(qd_radps, model.ndof, "qd_radps")
    qdd = _as_2d(qdd_radps2, model.ndof, "qdd_radps2")
    n = q.shape[0]
    zeros = np.zeros((n, 3))
    root_a = zeros if root_a_world_mps2 is None else np.broadcast_to(root_a_world_mps2, (n, 3))
    root_p = zeros if root_p_world_m is None else np.broadcast_to(root_p_world_m, (n, 3))
    trans = _translation(model, translation_m, n, "translation_m")
    trans_a = _translation(model, translation_acc_mps2, n, "translation_acc_mps2")
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    segs: dict[str, SegmentState] = {}
    for j in model.joints:
        if j.parent == WORLD:
            Rp, pp, wp, alp, ap = eye, root_p, zeros, zeros, root_a
            if j.name in trans:
                pp = pp + trans[j.name]
            if j.name in trans_a:
                ap = ap + trans_a[j.name]
        else:
            s = segs[j.parent]
            Rp, pp, wp, alp, ap = s.R_world_segment, s.p_world_m, s.omega_world_radps, s.alpha_world_radps2, s.a_world_mps2
        R_rel, w_rel, al_rel = _joint_rates(j, q[:, j.dof_slice], qd[:, j.dof_slice], qdd[:, j.dof_slice])
        r = Rp @ j.origin_m
        a_joint = ap + np.cross(alp, r) + np.cross(wp, np.cross(wp, r))
        w_rel_w = np.einsum("nij,nj->ni", Rp, w_rel)
        w = wp + w_rel_w
        al = alp + np.einsum("nij,nj->ni", Rp, al_rel) + np.cross(wp, w_rel_w)
        segs[j.segment] = SegmentState(R_world_segment=Rp @ R_rel, p_world_m=pp + r, omega_world_radps=w,
                                       alpha_world_radps2=al, a_world_mps2=a_joint)
    g_hat = model.gravity_world
    f, om, al, Ru = [], [], [], []
    for u in model.units:
        s = segs[u.segment]
        R_wu = s.R_world_segment @ u.R_segment_unit
        r_u = s.R_world_segment @ u.position_m
        a_u = s.a_world_mps2 + np.cross(s.alpha_world_radps2, r_u) + np.cross(s.omega_world_radps, np.cross(s.omega_world_radps, r_u))
        RT = np.swapaxes(R_wu, -1, -2)
        f.append(np.einsum("nij,nj->ni", RT, a_u / G0_MPS2 - g_hat))
        om.append(np.einsum("nij,nj->ni", RT, s.omega_world_radps))
        al.append(np.einsum("nij,nj->ni", RT, s.alpha_world_radps2))
        Ru.append(R_wu)
    stack = (lambda xs: np.stack(xs, axis=1)) if model.units else (lambda xs: np.zeros((n, 0, 3)))
    return SensorKinematics(f_unit_g=stack(f), omega_unit_radps=stack(om), alpha_unit_radps2=stack(al),
                            R_world_unit=np.stack(Ru, axis=1) if Ru else np.zeros((n, 0, 3, 3)), segments=segs)
