"""Pure Kalman-filter steps of the model-based estimator: state and covariance in, state and covariance out.

* :func:`predict`: the linear prediction ``x F^T``, ``F P F^T + Q`` for a bank of H hypotheses.
* :func:`cubature_update`: the cubature (unscented, alpha = 1, beta = 0, kappa = 0) measurement
  update for a bank, with any measurement function ``h``.  On a linear ``h(x) = H x`` the cubature
  rule integrates the first two moments exactly, so it is the textbook linear Kalman update
  (``tests/test_estimate_kalman.py`` checks that to 1e-10).
* :func:`cholesky_psd`: Cholesky factors that never raise for a covariance rounding made
  slightly indefinite.

Nothing here holds state or looks at the body model.

Where numba is installed (:mod:`accmocap._jit`), :func:`cubature_update` runs its arithmetic as
three compiled kernels (the points, the moments, the gain and covariance), one pass per hypothesis
with BLAS products inside, instead of some thirty array calls; the numpy code below them is the
reference (``tests/test_estimate_jit.py``: the two agree to 1e-12 relative on random banks).  A
covariance whose Cholesky factorisation fails in the compiled path is handed to the numpy path,
which repairs it (:func:`cholesky_psd`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._jit import jit_enabled, njit

__all__ = ["predict", "cubature_update", "cholesky_psd", "UpdateResult", "block_nis", "huber_noise"]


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


@njit
def _fwd(L, B):
    """``L^-1 B`` for a lower-triangular L (m, m) and B (m, k), rows at a time (in place on a copy)."""
    X = B.copy()
    m, k = X.shape
    for i in range(m):
        for j in range(i):
            lij = L[i, j]
            for c in range(k):
                X[i, c] -= lij * X[j, c]
        inv = 1.0 / L[i, i]
        for c in range(k):
            X[i, c] *= inv
    return X


@njit
def _bwd(L, Y):
    """``L^-T Y`` for a lower-triangular L (m, m) and Y (m, k) (in place)."""
    m, k = Y.shape
    for i in range(m - 1, -1, -1):
        for j in range(i + 1, m):
            lji = L[j, i]
            for c in range(k):
                Y[i, c] -= lji * Y[j, c]
        inv = 1.0 / L[i, i]
        for c in range(k):
            Y[i, c] *= inv
    return Y


@njit
def _cho_solve(L, B):
    """``(L L^T)^-1 B`` (B (m, k)) from the Cholesky factor L."""
    return _bwd(L, _fwd(L, B))


@njit
def _cub_points(x, P, sqrt_n):
    """The cubature points of every hypothesis: ``dX`` (H, 2n, n) = ``+-sqrt(n) L^T`` rows and ``pts``
    (H, 2n + 1, n) = ``x + dX``, then ``x`` itself (raises ``LinAlgError`` where ``P`` is not
    positive definite)."""
    H, n = x.shape
    pts = np.empty((H, 2 * n + 1, n))
    dX = np.empty((H, 2 * n, n))
    for h in range(H):
        L = np.linalg.cholesky(P[h])
        for i in range(n):
            for r in range(n):
                v = L[r, i] * sqrt_n
                dX[h, i, r] = v
                dX[h, n + i, r] = -v
                pts[h, i, r] = v + x[h, r]
                pts[h, n + i, r] = -v + x[h, r]
        for r in range(n):
            pts[h, 2 * n, r] = x[h, r]
    return pts, dX


@njit
def _cub_moments(Zall, z):
    """From the readings of the points (H, 2n + 1, m): their deviations from the mean ``dZ`` (H, 2n, m),
    their spread ``Pzz0`` (H, m, m) and the innovation about the mean's reading (H, m)."""
    H, N1, m = Zall.shape
    n2 = N1 - 1
    w = 1.0 / n2
    dZ = np.empty((H, n2, m))
    Pzz0 = np.empty((H, m, m))
    innov = np.empty((H, m))
    zm = np.empty(m)
    for h in range(H):
        for j in range(m):
            acc = 0.0
            for i in range(n2):
                acc += Zall[h, i, j]
            zm[j] = acc * w
        for i in range(n2):
            for j in range(m):
                dZ[h, i, j] = Zall[h, i, j] - zm[j]
        Pzz0[h] = w * (dZ[h].T @ dZ[h])
        for j in range(m):
            innov[h, j] = z[j] - Zall[h, n2, j]
    return dZ, Pzz0, innov


@njit
def _cub_gain(x, dX, dZ, Pzz0, R, Lr_tw, innov):
    """The update from the moments: R and Lr_tw (``Lr^T / sqrt(w)``) (1 or H, m, m).  Returns
    ``(x_new (H, n), P_new (H, n, n), S_chol (H, m, m), nis (H,), Pxz (H, n, m))``."""
    H, n = x.shape
    n2 = dX.shape[1]
    m = dZ.shape[2]
    w = 1.0 / n2
    x_new = np.empty((H, n))
    P_new = np.empty((H, n, n))
    S_chol = np.empty((H, m, m))
    nis = np.empty(H)
    Pxz_all = np.empty((H, n, m))
    C = np.empty((n2 + m, n))
    for h in range(H):
        hr = h if R.shape[0] > 1 else 0
        Pzz = Pzz0[h] + R[hr]
        Pxz = w * (dX[h].T @ dZ[h])
        Pxz_all[h] = Pxz
        c = np.linalg.cholesky(Pzz)
        S_chol[h] = c
        Kt = _cho_solve(c, np.ascontiguousarray(Pxz.T))                        # (m, n) = K^T
        x_new[h] = x[h] + innov[h] @ Kt
        C[:n2] = dX[h] - dZ[h] @ Kt
        C[n2:] = Lr_tw[hr] @ Kt
        Pn = w * (C.T @ C)
        P_new[h] = 0.5 * (Pn + Pn.T)
        y = _fwd(c, np.ascontiguousarray(innov[h]).reshape(m, 1))
        acc = 0.0
        for j in range(m):
            acc += y[j, 0] * y[j, 0]
        nis[h] = acc
    return x_new, P_new, S_chol, nis, Pxz_all


@dataclass
class UpdateResult:
    """One cubature update of a bank of H hypotheses with m measurements.

    x (H, n), P (H, n, n): the updated state and covariance; innov (H, m): the innovation ``z - h(x)``
    (about the reading at the prior mean); S_chol (H, m, m): lower Cholesky factor of the innovation
    covariance; nis (H,): the normalised innovation squared ``innov^T S^-1 innov``; Pzz_noiseless
    (H, m, m): the points' spread in measurement space, without R (``S - R``); Pxz (H, n, m): the
    cross covariance of state and measurement (``P H^T`` for a linear model)."""

    x: np.ndarray
    P: np.ndarray
    innov: np.ndarray
    S_chol: np.ndarray
    nis: np.ndarray
    Pzz_noiseless: np.ndarray
    Pxz: np.ndarray


def cubature_update(x: np.ndarray, P: np.ndarray, z: np.ndarray, h, R: np.ndarray,
                    R_chol_T: np.ndarray | None = None, reweight=None) -> UpdateResult:
    """The cubature measurement update of a bank.

    x (H, n), P (H, n, n): prior; z (m,): the measurement; ``h(points (N, n)) -> (N, m)``: the
    measurement function, called ONCE with the ``2n`` points of every hypothesis and its mean
    (``H (2n + 1)`` rows; points ``x +- sqrt(n) L e_i``, ``L L^T = P``, weights ``1/(2n)``);
    R (m, m) or (H, m, m): the measurement noise; ``R_chol_T``: ``Lr^T`` with ``Lr Lr^T = R``
    (computed if not given); ``reweight(innov (H, m), Pzz_noiseless (H, m, m), R) -> R'``: called
    once the innovation is known, returns the noise the update then uses (a robust update, see
    :func:`huber_noise`; ``R_chol_T`` is then recomputed).

    The innovation is taken about ``h(x)`` (not the points' mean, which carries the spread's
    second-order terms as a fixed offset), so the true state is a fixed point of exact data at any
    assumed noise.  The covariance update is ``w [sum_i (dX_i - K dZ_i)(dX_i - K dZ_i)^T + K (R / w) K^T]``
    (the sigma-point Joseph form, equal to ``P - K S K^T`` in exact arithmetic): one Gram matrix,
    positive semi-definite however small R is.  For a linear ``h`` this is the textbook update."""
    if R_chol_T is None:
        R_chol_T = np.swapaxes(np.linalg.cholesky(R), -1, -2)
    if jit_enabled():
        try:
            return _cubature_update_compiled(x, P, z, h, R, R_chol_T, reweight)
        except np.linalg.LinAlgError:
            pass                       # a covariance rounding made indefinite: the numpy path repairs it
    return _cubature_update_numpy(x, P, z, h, R, R_chol_T, reweight)


def _as3(A):
    """A (m, m) or (H, m, m) matrix as a contiguous (1 or H, m, m) float64 array."""
    A = np.asarray(A, dtype=float)
    return np.ascontiguousarray(A[None] if A.ndim == 2 else A)


def _cubature_update_compiled(x, P, z, h, R, R_chol_T, reweight) -> UpdateResult:
    """:func:`cubature_update` through the compiled kernels (same steps, same order)."""
    H, n = x.shape
    x = np.ascontiguousarray(x, dtype=float)
    pts, dX = _cub_points(x, np.ascontiguousarray(P, dtype=float), np.sqrt(n))
    Zall = np.ascontiguousarray(h(pts.reshape(-1, n)), dtype=float).reshape(H, 2 * n + 1, -1)
    dZ, Pzz0, innov = _cub_moments(Zall, np.ascontiguousarray(z, dtype=float))
    Lr_tw = R_chol_T * np.sqrt(2.0 * n)
    if reweight is not None:
        R2 = reweight(innov, Pzz0, R)
        if R2 is not R:
            R = R2
            Lr_tw = np.swapaxes(np.linalg.cholesky(R), -1, -2) * np.sqrt(2.0 * n)
    x_new, P_new, c, eps, Pxz = _cub_gain(x, dX, dZ, Pzz0, _as3(R), _as3(Lr_tw), innov)
    return UpdateResult(x_new, P_new, innov, c, eps, Pzz0, Pxz)


def _cubature_update_numpy(x, P, z, h, R, R_chol_T, reweight) -> UpdateResult:
    """:func:`cubature_update` as array calls: the reference path."""
    H, n = x.shape
    sqrt_n = np.sqrt(n)
    w = 1.0 / (2 * n)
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
    innov = z[None, :] - Zall[:, 2 * n]                                     # (H, m)
    if reweight is not None:
        R2 = reweight(innov, Pzz0, R)
        if R2 is not R:
            R = R2
            Lr_tw = np.swapaxes(np.linalg.cholesky(R), -1, -2) * np.sqrt(2.0 * n)
    Pzz = Pzz0 + R
    Pxz = w * (np.swapaxes(dX, 1, 2) @ dZ)
    c = np.linalg.cholesky(Pzz)
    Kt = np.linalg.solve(Pzz, np.swapaxes(Pxz, 1, 2))                       # (H, m, n) = K^T
    x_new = x + np.einsum("hmn,hm->hn", Kt, innov)
    C = np.concatenate([dX - dZ @ Kt, Lr_tw @ Kt], axis=1)                  # (H, 2n + m, n)
    P_new = w * (np.swapaxes(C, 1, 2) @ C)
    P_new = 0.5 * (P_new + np.swapaxes(P_new, 1, 2))
    y = np.linalg.solve(c, innov[:, :, None])[:, :, 0]
    eps = np.einsum("hm,hm->h", y, y)
    return UpdateResult(x_new, P_new, innov, c, eps, Pzz0, Pxz)


def block_nis(innov: np.ndarray, S: np.ndarray, block: int = 3) -> np.ndarray:
    """Normalised innovation squared of each ``block``-sized group of measurements (one unit's three
    axes) against the group's own block of the innovation covariance: innov (H, m), S (H, m, m) ->
    (H, m / block)."""
    H, m = innov.shape
    k = m // block
    v = innov.reshape(H, k, block)
    ar = np.arange(k)
    Sb = S.reshape(H, k, block, k, block)[:, ar, :, ar, :]                  # (k, H, b, b): the diagonal blocks
    Sb = np.swapaxes(Sb, 0, 1)
    y = np.linalg.solve(Sb, v[..., None])[..., 0]
    return np.einsum("hkb,hkb->hk", v, y)


def huber_noise(innov: np.ndarray, Pzz0: np.ndarray, R: np.ndarray, gate: float, block: int = 3):
    """A robust update's noise: each unit whose own normalised innovation squared ``e_k`` (against
    ``Pzz0 + R``, :func:`block_nis`) exceeds ``gate`` gets its noise block scaled by ``e_k / gate``
    (the Huber weight ``gate / e_k`` of an M-estimator on the squared Mahalanobis distance; one
    iteration).  Its weight then falls as ``1 / e_k``: a reading 1000 sd off moves the state by
    about ``gate / 1000`` of what it would have.  Returns ``(R', e)`` with R' (H, m, m) (``R`` itself
    when no unit is above the gate) and ``e`` (H, m / block)."""
    e = block_nis(innov, Pzz0 + R, block)
    over = e > gate
    if not over.any():
        return R, e
    sc = np.repeat(np.where(over, e / gate, 1.0), block, axis=1)              # (H, m)
    sq = np.sqrt(sc)
    return R * sq[:, :, None] * sq[:, None, :], e

