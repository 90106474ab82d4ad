"""Finding the static stretches of a recording (the unit held still), vectorised over time.

Two detectors exist on purpose:

* :func:`find_static_stretches` (this module, for calibration): all units still *together*, a
  threshold on the moving standard deviation relative to the quietest part of the recording, no
  test on ``|f|`` (uncalibrated units read 1 g only up to their scale error), optional pose labels
  that a stretch may not span, a shortest length; it returns stretches with their means.
* :func:`accmocap.fuse.noise.find_static` (for the noise model): a per-unit (N, K) mask, a
  chi-square bound on the variance in half-overlapping windows against that unit's white-noise level
  measured from second differences, ``|mean f|`` near 1 g, and invalid samples excluded.  It is the
  stricter test, but it assumes calibrated readings and would change every calibration result;
  so calibration keeps its own rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import uniform_filter1d

from ..errors import CalibrationError

__all__ = ["Stretch", "find_static_stretches", "moving_std_g", "moving_mean_var", "true_runs", "distinct_directions"]


@dataclass(frozen=True)
class Stretch:
    """Samples ``start:stop`` (stop exclusive) of a recording in which every unit was still.

    mean_g (K, 3): mean reading per unit; sd_g (K, 3): sample standard deviation per axis;
    n: number of samples.
    """

    start: int
    stop: int
    mean_g: np.ndarray
    sd_g: np.ndarray

    @property
    def n(self) -> int:
        return self.stop - self.start


def moving_mean_var(x: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and (population, ``ddof=0``) variance of ``x`` along time (axis 0) in a centred window of
    ``window`` samples; the ends repeat the first/last sample.  Same shape as ``x``, same units
    (variance squared).  The variance is not clipped: rounding can leave it slightly below 0."""
    m = uniform_filter1d(x, window, axis=0, mode="nearest")
    m2 = uniform_filter1d(x * x, window, axis=0, mode="nearest")
    return m, m2 - m * m


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` (stop exclusive) of each run of True in a 1-D bool array, in order."""
    edges = np.flatnonzero(np.diff(np.r_[0, np.asarray(mask).astype(np.int8), 0]))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def moving_std_g(f_g: np.ndarray, window: int) -> np.ndarray:
    """(N,) the largest per-axis standard deviation over all units in a centred window of samples."""
    _m, var = moving_mean_var(np.asarray(f_g, float).reshape(len(f_g), -1), window)
    return np.sqrt(np.clip(var, 0.0, None)).max(axis=1)


def find_static_stretches(f_g: np.ndarray, rate_hz: float, *, window_s: float = 0.5, min_s: float = 1.0,
                          tol_g: float | None = None, split: np.ndarray | None = None) -> list[Stretch]:
    """Stretches where all units are still.

    Parameters
    ----------
    f_g : (N, K, 3) readings in g.
    rate_hz : sampling rate.
    window_s : length of the moving window whose per-axis standard deviation decides "still".
    min_s : shortest stretch kept, seconds.
    tol_g : largest moving standard deviation counted as still; default ``max(0.01, 3 x`` the 10th
        percentile of the moving standard deviation) -- three times the quietest noise level.
    split : optional (N,) integer labels (e.g. a reference pose index); a stretch never spans two labels.
    """
    f = np.asarray(f_g, float)
    n = len(f)
    w = max(3, int(round(window_s * rate_hz)) | 1)
    if n < w:
        raise CalibrationError(f"recording has {n} samples, fewer than one {window_s:g} s window ({w} samples)")
    s = moving_std_g(f, w)
    if tol_g is None:
        tol_g = max(0.01, 3.0 * float(np.percentile(s, 10)))
    still = s < tol_g
    if split is not None:
        change = np.r_[False, np.diff(np.asarray(split)) != 0]
        # a window that contains a label change is not still: mark w//2 samples on each side
        near = uniform_filter1d(change.astype(float), w, mode="constant") > 0
        still &= ~near
    out = []
    min_n = max(2, int(round(min_s * rate_hz)))
    for a, b in true_runs(still):
        if b - a >= min_n:
            seg = f[a:b]
            out.append(Stretch(a, b, seg.mean(axis=0), seg.std(axis=0, ddof=1)))
    return out


def distinct_directions(vectors: np.ndarray, min_angle_deg: float = 10.0) -> int:
    """How many of the vectors (P, 3) point in directions at least ``min_angle_deg`` apart (greedy)."""
    v = np.asarray(vectors, float)
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    reps: list[np.ndarray] = []
    c = np.cos(np.radians(min_angle_deg))
    for x in v:
        if all(x @ r < c for r in reps):
            reps.append(x)
    return len(reps)
