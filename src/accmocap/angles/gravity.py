"""The gravity-only method: each segment's tilt from its units, joint angles down the chain.

Readings are treated as gravity alone (seed eq. 2, ``theta ~ theta_g``).  For each segment the
units' readings are rotated into the segment frame and combined (a plain average here; the fusion
stage replaces it with inverse-covariance weighting), then each joint is solved from "up" seen in
the parent frame (from the parent's estimated angles, as the seed's eq. 49-51 carry a vector from
the parent) and in the segment frame.
"""

from __future__ import annotations

import numpy as np

from ..errors import ObservabilityWarning, warn
from ..kinematics.forward import joint_rotation
from ..model.body import WORLD, BodyModel
from .observability import unobservable_dofs
from .solve import FLAG_MOTION, FLAG_NO_DATA, FLAG_UNIT_EXCLUDED, held_dof, solve_joint

__all__ = ["GravityMethod", "MethodOutput"]


class MethodOutput:
    """One chunk's result of a capture method.

    q_rad (N, D) radians (NaN for DOFs the method cannot observe); sd_rad (N, D) or None;
    joint_flags (N, J) int bit fields (``accmocap.angles.FLAG_*``), J = number of joints.
    """

    __slots__ = ("q_rad", "sd_rad", "joint_flags")

    def __init__(self, q_rad, sd_rad, joint_flags):
        self.q_rad, self.sd_rad, self.joint_flags = q_rad, sd_rad, joint_flags


class GravityMethod:
    """Joint angles from gravity alone.  State: the previous frame's angles (for branches)."""

    name = "gravity"

    def __init__(self, model: BodyModel, *, singular_deg: float = 10.0, motion_tol_g: float = 0.1,
                 warn_unobservable: bool = True):
        self.model = model
        self.singular_deg = float(singular_deg)
        self.motion_tol_g = float(motion_tol_g)
        self.unobservable = unobservable_dofs(model)
        if warn_unobservable and self.unobservable:
            warn("gravity cannot observe " + "; ".join(f"{d} ({why})" for d, why in self.unobservable.items())
                 + ": these are reported as NaN, not estimated", ObservabilityWarning)
        self._unobs_idx = [model.dof_names.index(d) for d in self.unobservable]
        self._units_by_seg = {s: [u.index for u in model.units_on(s)] for s in model.segments}
        self._hold = [held_dof(j, model.up_world) for j in model.joints]   # per joint, decided once
        self._R_su = np.stack([u.R_segment_unit for u in model.units]) if model.units else np.zeros((0, 3, 3))

    def init_state(self) -> dict:
        return {"prev_q": None}

    def segment_vectors(self, f_g: np.ndarray, valid: np.ndarray):
        """Per segment: the mean of its valid units' readings in the segment frame, (N, 3), and the
        number of valid units (N,)."""
        f_seg = np.einsum("kij,nkj->nki", self._R_su, f_g)       # each unit's reading in its segment frame
        f_seg = np.nan_to_num(f_seg)                                 # once for all units (per-call overhead)
        w_all = valid.astype(float)
        out = {}
        for s, idx in self._units_by_seg.items():
            if not idx:
                out[s] = (None, None)
                continue
            w = w_all[:, idx]
            cnt = w.sum(axis=1)
            v = np.einsum("nk,nki->ni", w, f_seg[:, idx]) / np.maximum(cnt, 1)[:, None]
            out[s] = (v, cnt)
        return out

    def step(self, state: dict, time_s: np.ndarray, f_g: np.ndarray, valid: np.ndarray):
        model = self.model
        n = len(time_s)
        prev = state["prev_q"]
        q = np.zeros((n, model.ndof))
        flags = np.zeros((n, len(model.joints)), dtype=np.int64)
        seg_vec = self.segment_vectors(f_g, valid)
        R_world: dict[str, np.ndarray] = {}
        up = model.up_world
        for ji, j in enumerate(model.joints):
            R_wp = None if j.parent == WORLD else R_world[j.parent]
            u_P = np.broadcast_to(up, (n, 3)) if R_wp is None else np.einsum("nji,j->ni", R_wp, up)
            u_S, cnt = seg_vec[j.segment]
            prev_j = None if prev is None else prev[j.dof_slice]
            if u_S is None:
                raise ValueError(f"segment '{j.segment}' has no units; the gravity method needs at least one "
                                 "unit per segment (use --method model)")
            qj, fj, _ = solve_joint(j, u_P, u_S, prev_j, singular_deg=self.singular_deg,
                                    hold=self._hold[ji])
            nunits = len(self._units_by_seg[j.segment])
            none = cnt == 0
            fj |= np.where(cnt < nunits, FLAG_UNIT_EXCLUDED, 0)
            norm_S = np.sqrt(np.einsum("ni,ni->n", u_S, u_S))
            fj |= np.where(np.abs(norm_S - 1.0) > self.motion_tol_g, FLAG_MOTION, 0)
            if none.any():
                fj = np.where(none, fj | FLAG_NO_DATA, fj)
                qj = _hold_previous(qj, none, prev_j)
            q[:, j.dof_slice] = qj
            flags[:, ji] = fj
            Rj = joint_rotation(j, qj)
            R_world[j.segment] = Rj if R_wp is None else R_wp @ Rj
        new_state = {"prev_q": q[-1].copy() if n else prev}
        if self._unobs_idx:
            q[:, self._unobs_idx] = np.nan
        return MethodOutput(q, None, flags), new_state


def _hold_previous(q, missing, prev):
    """Replace rows flagged missing by the last good row (or ``prev``, or zeros)."""
    q = q.copy()
    last = np.zeros(q.shape[1]) if prev is None else np.asarray(prev, float)
    for i in range(len(q)):
        if missing[i]:
            q[i] = last
        else:
            last = q[i]
    return q
