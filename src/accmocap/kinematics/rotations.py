"""Elementary rotations, vectorised over time.

Conventions (see ``docs/conventions.md``): right-handed frames, active rotations,
``R_a_b`` maps coordinates in frame *b* to frame *a* (``v_a = R_a_b @ v_b``).  Angles in radians.
"""

from __future__ import annotations

import numpy as np

AXIS_INDEX = {"x": 0, "y": 1, "z": 2}
AXIS_VECTORS = np.eye(3)


def axis_rotation(axis: str, angle_rad) -> np.ndarray:
    """Rotation matrices about a coordinate axis.

    Parameters
    ----------
    axis : {"x", "y", "z"}
    angle_rad : array_like, shape (N,) or scalar, radians

    Returns
    -------
    R : ndarray, shape (N, 3, 3) (or (3, 3) for a scalar angle)
    """
    a = np.asarray(angle_rad, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i = AXIS_INDEX[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    R[..., i, i] = 1.0
    R[..., j, j] = c
    R[..., k, k] = c
    R[..., j, k] = -s
    R[..., k, j] = s
    return R


def rotation_from_rpy_deg(rpy_deg) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` from ``[roll, pitch, yaw]`` in degrees (seed eq. 28)."""
    r, p, y = np.radians(np.asarray(rpy_deg, dtype=float))
    return axis_rotation("z", y) @ axis_rotation("y", p) @ axis_rotation("x", r)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[v]x`` for vectors of shape (..., 3)."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1] = -v[..., 2]
    S[..., 0, 2] = v[..., 1]
    S[..., 1, 0] = v[..., 2]
    S[..., 1, 2] = -v[..., 0]
    S[..., 2, 0] = -v[..., 1]
    S[..., 2, 1] = v[..., 0]
    return S


def is_rotation(R: np.ndarray, tol: float = 1e-6) -> bool:
    """True if ``R`` (3, 3) is orthonormal with determinant +1 within ``tol``."""
    R = np.asarray(R, dtype=float)
    return R.shape == (3, 3) and np.allclose(R.T @ R, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1) < tol
