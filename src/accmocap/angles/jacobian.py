"""Jacobians of the joint-angle functions of :func:`accmocap.angles.solve.solve_joint`.

``angle_jacobian(joint, u_parent, u_segment, q)`` returns ``(J_P, J_S)``, each (N, ndof, 3): the
derivative of the solved angles with respect to the reference vector in the parent frame and in
the segment frame, on the branch ``q`` (N, ndof).

NOTE: this first version differentiates numerically (central differences on the chosen branch);
the fusion stage replaces it with the analytic form and tests it against this.
"""

from __future__ import annotations

import numpy as np

from ..model.body import Joint
from .solve import solve_joint

__all__ = ["angle_jacobian"]


def angle_jacobian(joint: Joint, u_parent: np.ndarray, u_segment: np.ndarray, q: np.ndarray,
                   hold: int | None = None, step: float = 1e-6):
    n = len(u_parent)
    J_P = np.zeros((n, joint.ndof, 3))
    J_S = np.zeros((n, joint.ndof, 3))
    for which, J in ((0, J_P), (1, J_S)):
        for c in range(3):
            d = np.zeros(3)
            d[c] = step
            out = []
            for sgn in (1.0, -1.0):
                uP = u_parent + sgn * d if which == 0 else u_parent
                uS = u_segment + sgn * d if which == 1 else u_segment
                _, _, cands = solve_joint(joint, uP, uS, None, hold=hold)
                # follow the branch closest to q
                dist = np.abs(_wrap(cands - q[:, None, :])).sum(axis=2)
                b = np.argmin(dist, axis=1)
                out.append(cands[np.arange(n), b])
            J[:, :, c] = _wrap(out[0] - out[1]) / (2 * step)
    return J_P, J_S


def _wrap(x):
    return (x + np.pi) % (2 * np.pi) - np.pi
