"""The gravity-only method: each segment's tilt from its fused units, joint angles down the chain,
each with its standard deviation.

Readings are treated as gravity alone (seed eq. 2, ``theta ~ theta_g``).  For each segment the
units' readings are rotated into the segment frame and fused by inverse covariance
(:func:`accmocap.fuse.fuse_segment`; seed eq. 12-19), then each joint is solved from "up" seen in the
parent frame (from the parent's estimated angles, as the seed's eq. 49-51 carry a vector from the
parent) and in the segment frame.  The parent's uncertainty is carried to the child through the
Jacobian ``J_P``, so ``sd_rad`` of a child includes its parent's.

Options: ``noise_cov_g2`` (unit name -> (3, 3) covariance of its reading in g^2, unit frame; None:
the default :data:`accmocap.fuse.DEFAULT_NOISE_SD_MG` per axis), ``fusion`` ("measurement" or
"information", default :data:`accmocap.fuse.DEFAULT_MODE`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import MethodError, ObservabilityWarning, warn
from ..fuse.fusion import DEFAULT_MODE, check_mode, fuse_segment, segment_noise_cov
from ..fuse.noise import resolve_noise_cov
from ..model.body import WORLD, BodyModel
from ..angles.observability import unobservable_dofs
from ..angles.solve import FLAG_MOTION, held_dof

__all__ = ["GravityMethod", "MethodOutput", "rotate_units"]


def rotate_units(R: np.ndarray, f: np.ndarray) -> np.ndarray:
    """``R_k f_k`` for every unit: R (K, 3, 3), f (N, K, 3) -> (N, K, 3).  A non-finite or huge
    reading (a unit the status leaves out) rotates to NaN/inf without a warning; it is never used."""
    with np.errstate(invalid="ignore", over="ignore"):
        return np.matmul(R, np.asarray(f, float)[..., None])[..., 0]


def _all_identity(R: np.ndarray) -> bool:
    return bool(np.array_equal(R, np.broadcast_to(np.eye(3), R.shape)))


class JointStep(NamedTuple):
    """What :meth:`GravityMethod.step` needs of one joint, worked out once at construction."""

    index: int                  # the joint's position in model.joints
    joint: object               # the Joint
    is_root: bool               # its parent is the world
    parent: str                 # parent segment
    segment: str
    dofs: slice                 # its columns in q
    units: object               # the segment's units (a slice where consecutive, else a list of indices)
    Q_seg: np.ndarray           # (K, 3, 3) their reading covariances in the segment frame, g^2
    hold: int | None            # held DOF of a 3-DOF joint
    fixed: list                 # DOFs (within the joint) gravity cannot observe
    has_children: bool          # whether its segment's reference vector is needed below


class MethodOutput:
    """One chunk's result of a capture method.

    q_rad (N, D) radians (NaN for DOFs the method cannot observe); sd_rad (N, D) radians or None
    (NaN where q is NaN); joint_flags (N, J) int bit fields (``accmocap.angles.FLAG_*``), J = number
    of joints.
    """

    __slots__ = ("q_rad", "sd_rad", "joint_flags")

    def __init__(self, q_rad, sd_rad, joint_flags):
        self.q_rad, self.sd_rad, self.joint_flags = q_rad, sd_rad, joint_flags


class GravityMethod:
    """Joint angles and their sd from gravity alone.  State: the previous frame's angles (branches)."""

    name = "gravity"
    state_read_only = True   # step() never changes the state it is given (the pipeline need not copy it)

    def __init__(self, model: BodyModel, *, singular_deg: float = 10.0, motion_tol_g: float = 0.1,
                 warn_unobservable: bool = True, noise_cov_g2: dict | None = None, fusion: str = DEFAULT_MODE):
        self.model = model
        self.singular_deg = float(singular_deg)
        self.motion_tol_g = float(motion_tol_g)
        self.fusion = check_mode(fusion)
        self.unobservable = unobservable_dofs(model)
        if warn_unobservable and self.unobservable:
            warn("gravity cannot observe " + "; ".join(f"{d} ({why})" for d, why in self.unobservable.items())
                 + ": these are reported as NaN, not estimated", ObservabilityWarning)
        self._unobs_idx = [model.dof_names.index(d) for d in self.unobservable]
        self._units_by_seg = {s: [u.index for u in model.units_on(s)] for s in model.segments}
        self._R_su = np.stack([u.R_segment_unit for u in model.units]) if model.units else np.zeros((0, 3, 3))
        self._units_square = _all_identity(self._R_su)
        self.noise_cov_g2_units, self.noise_defaulted = resolve_noise_cov(model.unit_names, noise_cov_g2)
        self._Q_seg = segment_noise_cov(self._R_su, self.noise_cov_g2_units) if model.units else np.zeros((0, 3, 3))
        # per segment: its units as a slice where they are consecutive (a view, no copy), and their covariances
        self._unit_sel = {s: (slice(ix[0], ix[-1] + 1) if ix and ix == list(range(ix[0], ix[-1] + 1)) else ix)
                          for s, ix in self._units_by_seg.items()}
        self._Q_by_seg = {s: np.ascontiguousarray(self._Q_seg[ix]) for s, ix in self._units_by_seg.items()}
        up = model.up_world
        self._hold = {j.name: held_dof(j, up) for j in model.joints}
        self._has_children = {j.name: bool(model.children(j)) for j in model.joints}
        self._fixed = {j.name: [k for k, dn in enumerate(j.dof_names) if dn in self.unobservable] for j in model.joints}
        for j in model.joints:
            if not self._units_by_seg[j.segment]:
                raise MethodError(f"segment '{j.segment}' has no units; the gravity method needs at least one "
                                  "unit per segment (method 'model' takes any layout)", option="method")
        self._up = model.up_world
        self._joint_steps = [JointStep(ji, j, j.parent == WORLD, j.parent, j.segment, j.dof_slice,
                                       self._unit_sel[j.segment], self._Q_by_seg[j.segment], self._hold[j.name],
                                       self._fixed[j.name], self._has_children[j.name])
                             for ji, j in enumerate(model.joints)]

    def init_state(self) -> dict:
        return {"prev_q": None}

    def step(self, state: dict, time_s: np.ndarray, f_g: np.ndarray, valid: np.ndarray):
        model = self.model
        n = len(time_s)
        prev = state["prev_q"]
        q = np.zeros((n, model.ndof))
        sd = np.zeros((n, model.ndof))
        flags = np.zeros((n, len(model.joints)), dtype=np.int64)
        norm_g = np.empty((n, len(model.joints)))
        # each unit's reading in its segment frame (units mounted square to their segment: as they are)
        f_seg = np.asarray(f_g, float) if self._units_square else rotate_units(self._R_su, f_g)
        up_seg: dict[str, tuple] = {}
        for js in self._joint_steps:
            if js.is_root:
                u_P, C_P = np.tile(self._up, (n, 1)), None
            else:
                u_P, C_P = up_seg[js.parent]
            res = fuse_segment(js.joint, u_P, f_seg[:, js.units], js.Q_seg, valid[:, js.units],
                               None if prev is None else prev[js.dofs], cov_u_parent=C_P, mode=self.fusion,
                               hold=js.hold, singular_deg=self.singular_deg, fixed_dofs=js.fixed,
                               need_reference=js.has_children)
            q[:, js.dofs] = res.q_rad
            sd[:, js.dofs] = res.sd_rad
            flags[:, js.index] = res.flags
            norm_g[:, js.index] = res.norm_g
            up_seg[js.segment] = (res.u_seg, res.cov_u_seg)
        # the motion flag from the fused readings' norms (1 g at rest)
        flags |= np.where(np.abs(norm_g - 1.0) > self.motion_tol_g, FLAG_MOTION, 0)
        new_state = {"prev_q": q[-1].copy() if n else (None if prev is None else prev.copy())}
        if self._unobs_idx:
            q[:, self._unobs_idx] = np.nan
            sd[:, self._unobs_idx] = np.nan
        return MethodOutput(q, sd, flags), new_state
