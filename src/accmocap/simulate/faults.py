"""Faults of real recordings that :func:`accmocap.simulate.simulate` does not make, as small
functions applied to a simulated recording afterwards (each returns a new array; the simulator's own
behaviour is unchanged).  Readings are ``(N, K, 3)`` in g, unit frames; times in seconds.

* :func:`soft_tissue_wobble`: the unit rocks on soft tissue, a damped resonance (8-15 Hz) excited
  by white noise, added to the reading (``amplitude_mg`` is its sd);
* :func:`timing_jitter`: each sample taken at ``t + d``, ``d ~ N(0, sd_ms)``, to first order
  ``f(t) + f'(t) d`` (``f'`` by central differences of the reading);
* :func:`sample_and_hold`: the unit updates only every ``hold`` rows and repeats its value in between
  (RepoIMU: ~25 Hz accelerometer in ~90 Hz rows);
* :func:`spikes`: single-sample spikes on one axis of one unit (``size_g``);
* :func:`dropouts`: runs of missing samples (NaN) in one unit, what a lost radio packet gives.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

__all__ = ["soft_tissue_wobble", "timing_jitter", "sample_and_hold", "spikes", "dropouts"]


def soft_tissue_wobble(f_g: np.ndarray, rate_hz: float, amplitude_mg: float, rng: np.random.Generator,
                       freq_hz: tuple[float, float] = (8.0, 15.0), damping: float = 0.2) -> np.ndarray:
    """Add a per-unit damped resonance (frequency drawn in ``freq_hz``, damping ratio ``damping``)
    driven by white noise, scaled so that its sd is ``amplitude_mg`` per axis."""
    out = np.array(f_g, float)
    n, k, _ = out.shape
    if amplitude_mg <= 0 or n < 3:
        return out
    dt = 1.0 / rate_hz
    for u in range(k):
        w0 = 2 * np.pi * rng.uniform(*freq_hz)
        r = np.exp(-damping * w0 * dt)
        a = [1.0, -2 * r * np.cos(w0 * dt * np.sqrt(max(1 - damping ** 2, 1e-6))), r * r]
        x = lfilter([1.0], a, rng.standard_normal((n, 3)), axis=0)
        sd = x.std(axis=0)
        out[:, u] += x / np.where(sd > 0, sd, 1.0) * amplitude_mg / 1000.0
    return out


def timing_jitter(t_s: np.ndarray, f_g: np.ndarray, sd_ms: float, rng: np.random.Generator) -> np.ndarray:
    """Readings as if each sample of each unit were taken ``d ~ N(0, sd_ms)`` off its time stamp."""
    out = np.array(f_g, float)
    if sd_ms <= 0 or len(t_s) < 3:
        return out
    df = np.gradient(out, np.asarray(t_s, float), axis=0)
    d = rng.standard_normal(out.shape[:2]) * sd_ms / 1000.0
    return out + df * d[..., None]


def sample_and_hold(f_g: np.ndarray, hold: int) -> np.ndarray:
    """Each unit's value updates every ``hold`` rows and is repeated in between (``hold`` >= 1)."""
    out = np.array(f_g, float)
    if hold <= 1:
        return out
    idx = (np.arange(len(out)) // int(hold)) * int(hold)
    return out[idx]


def spikes(f_g: np.ndarray, count: int, size_g: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` single-sample spikes of +-``size_g`` on one random axis of one random unit.
    Returns ``(readings, where (N, K) bool)``."""
    out = np.array(f_g, float)
    where = np.zeros(out.shape[:2], bool)
    n, k, _ = out.shape
    for _ in range(int(count)):
        i, u, a = rng.integers(n), rng.integers(k), rng.integers(3)
        out[i, u, a] += size_g * rng.choice([-1.0, 1.0])
        where[i, u] = True
    return out, where


def dropouts(f_g: np.ndarray, count: int, max_len: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` runs of 1..``max_len`` missing samples (NaN, all three axes) in one random unit each.
    Returns ``(readings, where (N, K) bool)``."""
    out = np.array(f_g, float)
    where = np.zeros(out.shape[:2], bool)
    n, k, _ = out.shape
    for _ in range(int(count)):
        i, u = rng.integers(n), rng.integers(k)
        ln = int(rng.integers(1, max(int(max_len), 1) + 1))
        out[i:i + ln, u] = np.nan
        where[i:i + ln, u] = True
    return out, where
