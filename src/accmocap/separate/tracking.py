"""A causal smoother for separated vectors: the steady-state Kalman filter of a constant-acceleration model.

Each component ``y`` of a separated vector is modelled as position, rate and acceleration driven by
white jerk (``jerk_g_ps3``, g/s^3) and measured with white noise of sd ``sd_g``.  The steady-state
filter is a fixed linear recursive (IIR) filter, so it runs vectorised over time with
:func:`scipy.signal.lfilter` and its state (``zi``) carries across chunks exactly.  Its output has
no lag for signals quadratic in time; ``noise_gain`` is its white-noise sd ratio ``sqrt(sum h_k^2)``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.linalg import solve_discrete_are
from scipy.signal import lfilter, lfilter_zi, ss2tf

__all__ = ["ca_tracker"]


def ca_tracker(dt_s: float, sd_g: float, jerk_g_ps3: float):
    """``(b, a, zi_unit, var_factor)`` of the steady-state constant-acceleration filter (read-only
    arrays, cached: every capture run builds its method anew, and the Riccati solution costs ~7 ms).

    ``zi_unit`` (order,) times a first sample gives the filter state of a signal that has been
    constant at that value (so the output starts without a transient).  ``var_factor`` (L,): the
    output's white-noise variance over the input's at sample k after that start,
    ``sum_{j<k} h_j^2 + (1 - sum_{j<k} h_j)^2`` (the start weighs the first sample by the rest of the
    step response); its last value is the steady state ``sum h^2`` and holds for every later sample.
    """
    return _ca_tracker(float(dt_s), float(sd_g), float(jerk_g_ps3))


@lru_cache(maxsize=256)
def _ca_tracker(dt_s, sd_g, jerk_g_ps3):
    F = np.array([[1.0, dt_s, dt_s ** 2 / 2], [0.0, 1.0, dt_s], [0.0, 0.0, 1.0]])
    G = np.array([[dt_s ** 3 / 6], [dt_s ** 2 / 2], [dt_s]])
    Qn = G @ G.T * jerk_g_ps3 ** 2
    H = np.array([[1.0, 0.0, 0.0]])
    R = np.array([[max(sd_g, 1e-9) ** 2]])
    P = solve_discrete_are(F.T, H.T, Qn, R)               # prior covariance, steady state
    L = P @ H.T / (H @ P @ H.T + R)                        # Kalman gain (3, 1)
    A = (np.eye(3) - L @ H) @ F                            # x_k = A x_{k-1} + L y_k
    b, a = ss2tf(A, L, H @ A, H @ L)
    b = np.asarray(b)[0]
    zi = lfilter_zi(b, a)
    imp = lfilter(b, a, np.r_[1.0, np.zeros(19999)])
    c1 = np.r_[0.0, np.cumsum(imp)[:-1]]
    c2 = np.r_[0.0, np.cumsum(imp ** 2)[:-1]]
    v = c2 + (1.0 - c1) ** 2
    settled = np.nonzero(np.abs(v - v[-1]) > 1e-12 * v[-1])[0]
    stop = int(settled[-1]) + 2 if len(settled) else 1
    out = (b, a, zi, v[:stop].copy())
    for x in out:
        x.setflags(write=False)
    return out
