"""Per-unit noise model: a full 3x3 covariance ``Q_i`` (g^2, in the unit's own frame) of each unit's
reading, estimated from the static stretches of a recording (seed eq. 14-17 need it).

Static stretches are found automatically or given as time intervals:

* the white-noise level of each axis is first measured from second differences, which motion at
  human rates hardly touches: ``Var(x[n+1] - 2 x[n] + x[n-1]) = 6 sigma^2`` (robust: median of
  absolute values times 1.4826);
* a sample is static when, in the window of ``window_s`` centred on it, every axis' variance is
  below the 99.9 % chi-square bound for that white-noise level, ``| |mean f| - 1 g |`` is below
  ``norm_tol_g``, and no sample of the window is invalid (saturated / missing / flagged);
* ``Q_i`` is the pooled within-stretch covariance: each contiguous static stretch has its own mean
  removed (so several poses can be pooled), divided by ``sum(n_stretch - 1)``.

This detector differs on purpose from calibration's :func:`accmocap.calibrate.find_static_stretches`
(all units together, no 1 g test: readings there are not calibrated yet); both share the moving
window and run primitives of :mod:`accmocap.calibrate.static`.

Too few static samples (``min_samples``) -> the documented default :data:`DEFAULT_NOISE_SD_MG`
(isotropic), and the estimate says so.  Eigenvalues are floored at ``(0.05 mg)^2`` so that ``Q_i``
can always be inverted (a quantised axis that never changes would otherwise give 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.stats import chi2

from ..calibrate.static import moving_mean_var, true_runs
from ..errors import AccmocapError, AccmocapWarning, warn

__all__ = ["DEFAULT_NOISE_SD_MG", "NoiseModelError", "NoiseEstimate", "default_noise_cov_g2", "find_static",
           "estimate_noise_cov", "resolve_noise_cov", "static_mask_from_intervals"]

DEFAULT_NOISE_SD_MG = 5.0
"""Default white noise per axis, mg (isotropic): an ADXL-class low-cost MEMS unit at 100 Hz, the same
level as the simulator's ``REALISTIC`` model.  Used when no covariance is given or found."""

_FLOOR_G2 = (0.05e-3) ** 2


class NoiseModelError(AccmocapError, ValueError):
    """A noise covariance (``noise_cov_g2``) or a static interval is invalid."""


def default_noise_cov_g2() -> np.ndarray:
    """The default ``Q`` (3, 3) in g^2: ``(DEFAULT_NOISE_SD_MG / 1000)^2 I``."""
    return np.eye(3) * (DEFAULT_NOISE_SD_MG * 1e-3) ** 2


@dataclass
class NoiseEstimate:
    """cov_g2: unit name -> (3, 3) covariance in g^2 (unit frame); static_samples: unit -> count;
    source: unit -> 'static' (estimated), 'intervals' (from given intervals) or 'default'."""

    cov_g2: dict[str, np.ndarray]
    static_samples: dict[str, int]
    source: dict[str, str]
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        """Plain data for ``summary.json``: per unit the noise sd per axis in mg and the static count."""
        units = {}
        for u, Q in self.cov_g2.items():
            units[u] = {"sd_mg": [float(x) for x in np.sqrt(np.diag(Q)) * 1e3],
                        "static_samples": int(self.static_samples.get(u, 0)), "source": self.source[u]}
        return {"source": _overall(self.source), "units": units, "notes": list(self.notes),
                "default_sd_mg": DEFAULT_NOISE_SD_MG}


def _overall(source: dict[str, str]) -> str:
    kinds = set(source.values())
    return kinds.pop() if len(kinds) == 1 else "mixed"


def _floor_psd(Q: np.ndarray) -> np.ndarray:
    w, U = np.linalg.eigh(0.5 * (Q + Q.T))
    return (U * np.maximum(w, _FLOOR_G2)) @ U.T


def find_static(time_s: np.ndarray, f_g: np.ndarray, valid: np.ndarray | None = None, *,
                window_s: float = 0.5, norm_tol_g: float = 0.1, quantile: float = 0.999) -> np.ndarray:
    """(N, K) bool: True where unit k is at rest (see the module docstring).

    time_s : (N,) s; f_g : (N, K, 3) readings in g; valid : (N, K) bool or None (all valid).
    """
    f = np.asarray(f_g, float)
    n, k, _ = f.shape
    if n < 5:
        return np.zeros((n, k), bool)
    dt = np.median(np.diff(time_s)) if n > 1 else 1.0
    w = int(max(5, round(window_s / dt)))
    w = min(w, n) | 1                                    # odd, centred
    ok = np.isfinite(f).all(axis=2)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    x = np.where(ok[..., None], f, 0.0)
    bad_in_window = uniform_filter1d((~ok).astype(float), w, axis=0, mode="constant", cval=1.0) > 1e-9
    mean, var = moving_mean_var(x, w)
    var *= w / (w - 1.0)                                # sample variance (ddof=1)
    out = np.zeros((n, k), bool)
    ratio = chi2.ppf(quantile, w - 1) / (w - 1)
    for u in range(k):
        d2 = x[2:, u] - 2 * x[1:-1, u] + x[:-2, u]
        good = ok[2:, u] & ok[1:-1, u] & ok[:-2, u]
        if good.sum() < 3:
            continue
        sig2 = (1.4826 * np.median(np.abs(d2[good]), axis=0)) ** 2 / 6.0        # (3,) per axis, g^2
        sig2 = np.maximum(sig2, _FLOOR_G2)
        quiet = (var[:, u] <= ratio * sig2).all(axis=1)
        near_1g = np.abs(np.linalg.norm(mean[:, u], axis=1) - 1.0) < norm_tol_g
        out[:, u] = quiet & near_1g & ~bad_in_window[:, u] & ok[:, u]
    return out


def static_mask_from_intervals(time_s: np.ndarray, intervals_s, n_units: int) -> np.ndarray:
    """(N, K) bool mask of samples inside any of the given ``[(t0, t1), ...]`` intervals (s)."""
    t = np.asarray(time_s, float)
    mask = np.zeros(len(t), bool)
    for i, iv in enumerate(intervals_s):
        try:
            t0, t1 = (float(v) for v in iv)
        except (TypeError, ValueError):
            raise NoiseModelError(f"static interval {i} is {iv!r}; expected a pair (start_s, stop_s)") from None
        if not t1 > t0:
            raise NoiseModelError(f"static interval {i} is [{t0}, {t1}] s; the stop must be after the start")
        mask |= (t >= t0) & (t <= t1)
    return np.repeat(mask[:, None], n_units, axis=1)


def estimate_noise_cov(time_s: np.ndarray, f_g: np.ndarray, unit_names: list[str], valid: np.ndarray | None = None,
                       *, intervals_s=None, min_samples: int = 50, **detect) -> NoiseEstimate:
    """Estimate each unit's ``Q`` (3, 3) in g^2 from the static stretches of a recording.

    intervals_s : optional ``[(t0, t1), ...]`` seconds where the body is known to be at rest; otherwise
        the stretches are found by :func:`find_static` (``detect`` options go there).
    min_samples : fewer static samples than this for a unit -> the default ``Q`` for that unit.
    """
    f = np.asarray(f_g, float)
    k = f.shape[1]
    if intervals_s is not None:
        mask = static_mask_from_intervals(time_s, intervals_s, k)
        ok = np.isfinite(f).all(axis=2) & (True if valid is None else np.asarray(valid, bool))
        mask &= ok
        kind = "intervals"
    else:
        mask = find_static(time_s, f, valid, **detect)
        kind = "static"
    cov, count, source, notes = {}, {}, {}, []
    for u, name in enumerate(unit_names):
        S = np.zeros((3, 3))
        dof = 0
        used = 0
        for a, b in true_runs(mask[:, u]):
            if b - a < 2:
                continue
            seg = f[a:b, u]
            d = seg - seg.mean(axis=0)
            S += d.T @ d
            dof += b - a - 1
            used += b - a
        count[name] = used
        if used < min_samples or dof < 1:
            cov[name] = default_noise_cov_g2()
            source[name] = "default"
            notes.append(f"unit {name}: {used} static samples (< {min_samples}); using the default noise "
                         f"{DEFAULT_NOISE_SD_MG:g} mg per axis")
        else:
            cov[name] = _floor_psd(S / dof)
            source[name] = kind
    return NoiseEstimate(cov, count, source, notes)


def resolve_noise_cov(unit_names: list[str], noise_cov_g2: dict | None) -> tuple[np.ndarray, list[str]]:
    """Validate ``noise_cov_g2`` (unit name -> (3, 3) g^2, or None) and return ``(Q (K, 3, 3), defaulted)``:
    the covariance of every unit in model order, and the names that got the default."""
    k = len(unit_names)
    Q = np.repeat(default_noise_cov_g2()[None], k, axis=0)
    if noise_cov_g2 is None:
        return Q, list(unit_names)
    if not isinstance(noise_cov_g2, dict):
        raise NoiseModelError(f"noise_cov_g2 must be a dict unit name -> 3x3 covariance in g^2, got "
                              f"{type(noise_cov_g2).__name__}")
    unknown = [u for u in noise_cov_g2 if u not in unit_names]
    if unknown:
        raise NoiseModelError(f"noise_cov_g2 names unknown unit(s) {', '.join(map(str, unknown))}; the model's units "
                              f"are {', '.join(unit_names)}")
    defaulted = []
    for i, u in enumerate(unit_names):
        if u not in noise_cov_g2 or noise_cov_g2[u] is None:
            defaulted.append(u)
            continue
        try:
            q = np.asarray(noise_cov_g2[u], float)
        except (TypeError, ValueError):
            raise NoiseModelError(f"noise_cov_g2['{u}'] is not numeric; give a 3x3 covariance in g^2") from None
        if q.shape != (3, 3) or not np.isfinite(q).all():
            raise NoiseModelError(f"noise_cov_g2['{u}'] has shape {q.shape}; expected a finite 3x3 covariance "
                                  "in g^2 (e.g. (0.005**2) * numpy.eye(3) for 5 mg per axis)")
        if not np.allclose(q, q.T, rtol=1e-6, atol=1e-15):
            raise NoiseModelError(f"noise_cov_g2['{u}'] is not symmetric; a covariance must equal its transpose")
        if np.linalg.eigvalsh(q).min() < -1e-12 * max(np.trace(q), 1e-30):
            raise NoiseModelError(f"noise_cov_g2['{u}'] has a negative eigenvalue; a covariance must be positive "
                                  "semi-definite")
        Q[i] = _floor_psd(q)
    if defaulted and len(defaulted) < k:
        warn(f"noise_cov_g2 gives no covariance for unit(s) {', '.join(defaulted)}; using the default "
             f"{DEFAULT_NOISE_SD_MG:g} mg per axis for them", AccmocapWarning)
    return Q, defaulted
