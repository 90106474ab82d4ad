"""Pure Kalman-filter steps of the model-based estimator: state and covariance in, state and covariance out.

* :func:`predict`: the linear prediction ``x F^T``, ``F P F^T + Q`` for a bank of H hypotheses.
* :func:`cubature_update`: the cubature (unscented, alpha = 1, beta = 0, kappa = 0) measurement
  update for a bank, with any measurement function ``h``.  On a linear ``h(x) = H x`` the cubature
  rule integrates the first two moments exactly, so it is the textbook linear Kalman update
  (``tests/test_estimate_kalman.py`` checks that to 1e-10).
* :func:`cholesky_psd`: Cholesky factors that never raise for a covariance rounding made
  slightly indefinite.

Nothing here holds state or looks at the body model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["predict", "cubature_update", "cholesky_psd", "UpdateResult"]


def cholesky_psd(P: np.ndarray) -> np.ndarray:
    """Lower Cholesky factors of a stack of covariances (..., n, n) that should be positive definite.

    The update keeps them so (a sum of Gram matrices); should rounding still leave one with a
    non-positive pivot (eigenvalues near ``eps`` times the largest), that matrix is rebuilt from
    its eigen-decomposition with the eigenvalues floored at ``1e-12`` times the largest, a
    relative change far below any variance the filter can resolve, instead of raising."""
    try:
        return np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        pass
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    lam, V = np.linalg.eigh(P)
    floor = 1e-12 * np.maximum(lam[..., -1:], 1e-300)
    lam = np.maximum(lam, floor)
    return np.linalg.cholesky((V * lam[..., None, :]) @ np.swapaxes(V, -1, -2))


def predict(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray):
    """``(x F^T, F P F^T + Q)`` for x (H, n), P (H, n, n), F and Q (n, n)."""
    return x @ F.T, F @ P @ F.T + Q


@dataclass
class UpdateResult:
    """One cubature update of a bank of H hypotheses with m measurements.

    x (H, n), P (H, n, n): the updated state and covariance; innov (H, m): the innovation ``z - h(x)``
    (about the reading at the prior mean); S_chol (H, m, m): lower Cholesky factor of the innovation
    covariance; nis (H,): the normalised innovation squared ``innov^T S^-1 innov``; Pzz_noiseless
    (H, m, m): the points' spread in measurement space, without R (``S - R``)."""

    x: np.ndarray
    P: np.ndarray
    innov: np.ndarray
    S_chol: np.ndarray
    nis: np.ndarray
    Pzz_noiseless: np.ndarray


def cubature_update(x: np.ndarray, P: np.ndarray, z: np.ndarray, h, R: np.ndarray,
                    R_chol_T: np.ndarray | None = None) -> UpdateResult:
    """The cubature measurement update of a bank.

    x (H, n), P (H, n, n): prior; z (m,): the measurement; ``h(points (N, n)) -> (N, m)``: the
    measurement function, called ONCE with the ``2n`` points of every hypothesis and its mean
    (``H (2n + 1)`` rows; points ``x +- sqrt(n) L e_i``, ``L L^T = P``, weights ``1/(2n)``);
    R (m, m) or (H, m, m): the measurement noise; ``R_chol_T``: ``Lr^T`` with ``Lr Lr^T = R``
    (computed if not given).

    The innovation is taken about ``h(x)`` (not the points' mean, which carries the spread's
    second-order terms as a fixed offset), so the true state is a fixed point of exact data at any
    assumed noise.  The covariance update is ``w [sum_i (dX_i - K dZ_i)(dX_i - K dZ_i)^T + K (R / w) K^T]``
    (the sigma-point Joseph form, equal to ``P - K S K^T`` in exact arithmetic): one Gram matrix,
    positive semi-definite however small R is.  For a linear ``h`` this is the textbook update."""
    H, n = x.shape
    sqrt_n = np.sqrt(n)
    w = 1.0 / (2 * n)
    if R_chol_T is None:
        R_chol_T = np.swapaxes(np.linalg.cholesky(R), -1, -2)
    Lr_tw = R_chol_T * np.sqrt(2.0 * n)                                     # Lr^T / sqrt(w)
    Lt = np.swapaxes(cholesky_psd(P), 1, 2) * sqrt_n                        # (H, n, n)
    # the 2n points of every hypothesis and its mean, in one call
    dX = np.concatenate([Lt, -Lt], axis=1)                                  # (H, 2n, n)
    pts = np.empty((H, 2 * n + 1, n))
    np.add(dX, x[:, None, :], out=pts[:, :2 * n])
    pts[:, 2 * n] = x
    Zall = h(pts.reshape(-1, n)).reshape(H, 2 * n + 1, -1)
    Z = Zall[:, :2 * n]
    z_mean = Z.mean(axis=1)
    dZ = Z - z_mean[:, None, :]
    Pzz0 = w * (np.swapaxes(dZ, 1, 2) @ dZ)
    Pzz = Pzz0 + R
    Pxz = w * (np.swapaxes(dX, 1, 2) @ dZ)
    innov = z[None, :] - Zall[:, 2 * n]                                     # (H, m)
    c = np.linalg.cholesky(Pzz)
    Kt = np.linalg.solve(Pzz, np.swapaxes(Pxz, 1, 2))                       # (H, m, n) = K^T
    x_new = x + np.einsum("hmn,hm->hn", Kt, innov)
    C = np.concatenate([dX - dZ @ Kt, Lr_tw @ Kt], axis=1)                  # (H, 2n + m, n)
    P_new = w * (np.swapaxes(C, 1, 2) @ C)
    P_new = 0.5 * (P_new + np.swapaxes(P_new, 1, 2))
    y = np.linalg.solve(c, innov[:, :, None])[:, :, 0]
    eps = np.einsum("hm,hm->h", y, y)
    return UpdateResult(x_new, P_new, innov, c, eps, Pzz0)
