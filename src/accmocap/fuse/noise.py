"""Per-unit noise model: a full 3x3 covariance ``Q_i`` (g^2, in the unit's own frame) of each unit's
reading, estimated from the static stretches of a recording (seed eq. 14-17 need it).

Static stretches are found automatically or given as time intervals:

* the white-noise level of each axis is first measured from second differences, which motion at
  human rates hardly touches: ``Var(x[n+1] - 2 x[n] + x[n-1]) = 6 sigma^2`` (robust: median of
  absolute values times 1.4826, over at most :data:`NOISE_LEVEL_SAMPLES` evenly spaced samples);
* windows of ``window_s`` overlapping by half (from sums over half windows; the last window ends at
  the last sample) are tested: a window is static when every axis' sample variance in it is below
  the 99.9 % chi-square bound for that white-noise level, ``| |mean f| - 1 g |`` is below
  ``norm_tol_g``, and none of its samples is invalid (saturated / missing / flagged, or not finite).
  A sample is static when a static window covers it, so each has passed the test itself; the cost is
  a few passes over the data (a window centred on every sample costs ten times more, for nearly the
  same mask);
* ``Q_i`` is the pooled within-stretch covariance: each contiguous static stretch has its own mean
  removed (so several poses can be pooled), divided by ``sum(n_stretch - 1)``.

This detector differs on purpose from calibration's :func:`accmocap.calibrate.find_static_stretches`
(all units together, no 1 g test: readings there are not calibrated yet, a moving window at every
sample); this one is per unit and tests half-overlapping windows, which is enough for a noise
estimate and much cheaper on the capture path.

Too few static samples (``min_samples``) -> the documented default :data:`DEFAULT_NOISE_SD_MG`
(isotropic), and the estimate says so.  Eigenvalues are floored at ``(0.05 mg)^2`` so that ``Q_i``
can always be inverted (a quantised axis that never changes would otherwise give 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from ..errors import AccmocapError, AccmocapWarning, warn
from ..errors import NoiseModelError  # noqa: F401 (defined in errors.py, importable here too)

__all__ = ["DEFAULT_NOISE_SD_MG", "NoiseModelError", "NoiseEstimate", "default_noise_cov_g2", "find_static",
           "estimate_noise_cov", "resolve_noise_cov", "static_mask_from_intervals"]

DEFAULT_NOISE_SD_MG = 5.0
"""Default white noise per axis, mg (isotropic): an ADXL-class low-cost MEMS unit at 100 Hz, the same
level as the simulator's ``REALISTIC`` model.  Used when no covariance is given or found."""

_FLOOR_G2 = (0.05e-3) ** 2

NOISE_LEVEL_SAMPLES = 10_000
"""Most samples per axis used for the white-noise level (the median of absolute second differences):
its relative standard error is then about 1.2 % (the static test has a 99.9 % bound: a few % in
the level moves it by little), and a long recording costs no more than a short one."""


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
    window_s : window length, s (at least 6 samples); windows overlap by half.
    """
    return _find_static(time_s, f_g, valid, window_s=window_s, norm_tol_g=norm_tol_g, quantile=quantile)[0]


def _find_static(time_s, f_g, valid=None, *, window_s=0.5, norm_tol_g=0.1, quantile=0.999):
    """``(mask (N, K), starts (N, K))``: the static mask and True at the first sample of each static
    stretch (a run of overlapping static windows); two stretches can touch where one non-static window
    lies between them (e.g. an instant pose change), so runs of the mask alone would join them."""
    f = np.asarray(f_g, float)
    n, k, _ = f.shape
    out = np.zeros((n, k), bool)
    starts = np.zeros((n, k), bool)
    if n < 5:
        return out, starts
    dt = np.median(np.diff(time_s)) if n > 1 else 1.0
    h = max(3, int(round(window_s / dt / 2)))                  # half window, samples
    ok = np.ones((n, k), bool) if valid is None else np.asarray(valid, bool)
    all_ok = bool(ok.all())
    sig2 = _white_noise_var(f, ok, all_ok)                     # (K, 3) g^2, NaN: too few samples
    nh = n // h
    if nh < 2:                                                 # shorter than one window: one window of everything
        out[:] = _still(f[None], ok[None], sig2, norm_tol_g, quantile)[0]
        return out, starts
    # sums over half windows; the variance from sums of squares loses ~1e-16 w / (w sigma^2 / 1 g^2)
    # relative to itself, below 1e-7 even at the 0.05 mg floor: nothing next to the chi-square bound
    x = f[:nh * h].reshape(nh, h, k * 3)
    s1 = np.ones(h) @ x                                        # (nh, 3K)
    s2 = np.einsum("bhc,bhc->bc", x, x)
    w = 2 * h
    S1 = (s1[:-1] + s1[1:]).reshape(-1, k, 3)                  # windows of two halves, hop h
    S2 = (s2[:-1] + s2[1:]).reshape(-1, k, 3)
    still = _decide(S1, S2, w, sig2, norm_tol_g, quantile)     # (nh - 1, K)
    if not all_ok:
        bad = (~ok[:nh * h]).reshape(nh, h, k).any(axis=1)     # (nh, K)
        still &= ~(bad[:-1] | bad[1:])
    half = np.zeros((nh, k), bool)
    half[:-1] |= still
    half[1:] |= still
    out[:nh * h] = np.repeat(half, h, axis=0)
    starts[h:(nh - 1) * h:h] = still[1:] & ~still[:-1]         # a run of static windows starts at half j
    if n > nh * h:                                             # the last window ends at the last sample
        # it overlaps the last two regular windows: joined to a static one without a jump between
        out[n - w:] |= _still(f[None, n - w:], ok[None, n - w:], sig2, norm_tol_g, quantile)[0]
    return out, starts


def _still(fw, okw, sig2, norm_tol_g, quantile):
    """Decision for whole windows fw (M, w, K, 3), okw (M, w, K): (M, K) bool."""
    S1, S2 = fw.sum(axis=1), np.einsum("mwki,mwki->mki", fw, fw)
    return _decide(S1, S2, fw.shape[1], sig2, norm_tol_g, quantile) & okw.all(axis=1)


def _decide(S1, S2, w, sig2, norm_tol_g, quantile):
    """Static test for windows of w samples from the sums (M, K, 3) of f and f^2."""
    ratio = chi2.ppf(quantile, w - 1) / (w - 1)
    with np.errstate(invalid="ignore", over="ignore"):         # NaN / inf / 1e300 readings: NaN or inf sums -> not still
        var = (S2 - S1 * S1 / w) / (w - 1.0)                   # sample variance (ddof=1)
        still = (var <= ratio * sig2).all(axis=2)              # NaN noise level -> False
        mean = S1 / w
        norm = np.sqrt(np.einsum("mki,mki->mk", mean, mean))
        return still & (np.abs(norm - 1.0) < norm_tol_g)


def _white_noise_var(f, ok, all_ok=False):
    """(K, 3) white-noise variance per unit and axis, g^2, from second differences (NaN: fewer than 3
    valid triples), floored at (0.05 mg)^2.  At most NOISE_LEVEL_SAMPLES evenly spaced triples."""
    n, k, _ = f.shape
    step = max(1, -(-(n - 2) // NOISE_LEVEL_SAMPLES))
    m = len(range(1, n - 1, step))
    with np.errstate(invalid="ignore"):
        d2 = np.abs(f[2::step][:m] - 2 * f[1:-1:step][:m] + f[:-2:step][:m])      # (M, K, 3)
    sig2 = np.full((k, 3), np.nan)
    if all_ok and np.isfinite(d2.sum()):
        if m >= 3:
            sig2 = (1.4826 * np.median(d2, axis=0)) ** 2 / 6.0
    else:
        good = ok[2::step][:m] & ok[1:-1:step][:m] & ok[:-2:step][:m]            # (M, K)
        good &= np.isfinite(d2).all(axis=2)
        for u in range(k):
            g = good[:, u]
            if g.sum() >= 3:
                sig2[u] = (1.4826 * np.median(d2[g, u], axis=0)) ** 2 / 6.0
    return np.maximum(sig2, _FLOOR_G2)


def _pooled_cov(x: np.ndarray, mask: np.ndarray, starts: np.ndarray | None = None):
    """Pooled within-stretch scatter of x (N, 3) over the runs of True in ``mask`` (N,) (split also
    where ``starts`` is True), each run's own mean removed; runs shorter than 2 samples are left out.
    Returns ``(S (3, 3), dof, samples used)``."""
    idx = np.flatnonzero(mask)
    if len(idx) < 2:
        return np.zeros((3, 3)), 0, 0
    first = np.r_[True, np.diff(idx) != 1]
    if starts is not None:
        first |= starts[idx]
    run = np.cumsum(first) - 1                                        # run number of every static sample
    length = np.bincount(run)
    keep = length[run] >= 2
    idx, run = idx[keep], run[keep]
    if len(idx) == 0:
        return np.zeros((3, 3)), 0, 0
    _, run = np.unique(run, return_inverse=True)
    length = np.bincount(run)
    seg = x[idx]
    means = np.stack([np.bincount(run, seg[:, c]) for c in range(3)], axis=1) / length[:, None]
    d = seg - means[run]
    return d.T @ d, int(len(idx) - len(length)), int(len(idx))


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
        starts = np.zeros_like(mask)
        kind = "intervals"
    else:
        mask, starts = _find_static(time_s, f, valid, **detect)
        kind = "static"
    cov, count, source, notes = {}, {}, {}, []
    for u, name in enumerate(unit_names):
        S, dof, used = _pooled_cov(f[:, u], mask[:, u], starts[:, u])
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
