"""Which joint DOFs gravity can never observe, decided once when a method is built."""

from __future__ import annotations

import numpy as np

from ..kinematics.forward import forward_kinematics
from ..model.body import WORLD, BodyModel
from .solve import held_dof

__all__ = ["unobservable_dofs"]


def unobservable_dofs(model: BodyModel, n_poses: int = 32, seed: int = 0) -> dict[str, str]:
    """DOF name -> reason, for DOFs that gravity cannot observe in any pose.

    A joint's first DOF is unobservable when its axis is vertical in every pose the ancestors can
    take (checked on random poses); a 3-DOF joint always leaves one DOF (held at zero).
    """
    rng = np.random.default_rng(seed)
    lim = model.limits_rad()
    lo = np.where(np.isfinite(lim[:, 0]), lim[:, 0], -np.pi)
    hi = np.where(np.isfinite(lim[:, 1]), lim[:, 1], np.pi)
    q = rng.uniform(lo, hi, (n_poses, model.ndof))
    segs = forward_kinematics(model, q)
    up = model.up_world
    out: dict[str, str] = {}
    for j in model.joints:
        a1 = j.axis_vectors[0]     # in the parent frame
        if j.parent == WORLD:
            a1_world = np.broadcast_to(a1, (n_poses, 3))
        else:
            a1_world = segs[j.parent].R_world_segment @ a1
        if np.all(np.abs(a1_world @ up) > 1 - 1e-9):
            out[j.dof_names[0]] = "rotation about the vertical"
        elif j.ndof == 3:
            k = held_dof(j, up)
            out[j.dof_names[k]] = "a 3-DOF joint: one reference vector fixes only two angles"
    return out
