"""Units and conventions at the door: refuse, before any angle is computed, a recording that is plainly
not in g or has a unit upside down against the model (``capture``, ``stream`` and ``batch`` call it).

Decided on the still samples (every unit quiet, :func:`accmocap.calibrate.static.find_static_stretches`,
as ``accmocap check`` does; without any still stretch, on the median over all samples):

* **m/s^2**: a unit's median ``|f|`` at rest is within 20 % of 9.80665;
* **counts**: it is above 50 (no body-worn accelerometer in g reads 50 g at rest);
* **upside down**: its mean direction at rest cannot be produced by any pose within the model's limits
  (more than 90 deg from the rest reading of every one of ``n_poses`` poses drawn within the limits)
  while the opposite direction can (within 30 deg): a unit mounted the other way round, or an axis
  convention with the opposite sign.  A joint without limits allows every direction, so this never
  fires for it.  Only gross errors are refused; ``accmocap check`` lists the finer ones.
"""

from __future__ import annotations

import numpy as np

from ..errors import CalibrationError, UnitsAtTheDoorError
from ..io.tables import Recording
from ..kinematics.forward import G0_MPS2
from ..model.body import BodyModel
from .reference import ideal_static_readings
from .static import find_static_stretches

__all__ = ["UnitsAtTheDoorError", "check_at_the_door", "rest_readings"]


def rest_readings(recording: Recording, *, window_s: float = 0.5, min_s: float = 1.0):
    """``(|f| at rest (K,), mean reading of the longest still stretch (K, 3), where)``: the median of
    ``|f|`` over every still sample (all units quiet), or over all samples where none is still (then the
    direction is the median reading); ``where`` says which samples.  A unit with no value at all (every
    sample NaN, e.g. a stream's first frames from a unit that does not answer) gets NaN, silently."""
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # numpy's "All-NaN slice" for such a unit
        return _rest_readings(recording, window_s=window_s, min_s=min_s)


def _rest_readings(recording: Recording, *, window_s: float, min_s: float):
    f = recording.f_g
    n = len(f)
    norm = np.linalg.norm(f, axis=2)
    if n < 3:
        return np.nanmedian(norm, axis=0), np.nanmedian(f, axis=0), "all samples"
    scale = float(np.nanmedian(norm))
    scale = scale if np.isfinite(scale) and scale > 0 else 1.0
    try:
        st = find_static_stretches(np.nan_to_num(f / scale), recording.rate_hz, window_s=window_s, min_s=min_s)
    except CalibrationError:
        st = []
    if st:
        idx = np.concatenate([np.arange(s.start, s.stop) for s in st])
        t = recording.time_s
        longest = max(st, key=lambda x: x.n)
        return (np.nanmedian(norm[idx], axis=0), np.nanmean(f[longest.start:longest.stop], axis=0),
                f"{len(idx)} still samples (t = {t[idx[0]]:.2f}-{t[idx[-1]]:.2f} s)")
    return np.nanmedian(norm, axis=0), np.nanmedian(f, axis=0), "the median of all samples (no still stretch found)"


def check_at_the_door(model: BodyModel, recording: Recording, source: str = "recording", *,
                      n_poses: int = 4096, seed: int = 0, directions: bool = True) -> None:
    """Raise :class:`UnitsAtTheDoorError` (one line: what was seen and what to do) for a recording in
    m/s^2 or counts, or (``directions``) with a unit upside down against ``model``; return None otherwise."""
    if len(recording) == 0 or not model.units:
        return
    norms, r, where = rest_readings(recording)
    names = list(recording.unit_names)
    mps2 = [u for u, x in zip(names, norms) if 0.8 * G0_MPS2 < x < 1.2 * G0_MPS2]
    counts = [u for u, x in zip(names, norms) if x > 50.0]
    fix = f"`accmocap check MODEL {source}` lists every finding; `accmocap import` converts (docs/import.md)"
    if mps2:
        seen = ", ".join(f"{u} |f| = {norms[names.index(u)]:.3f}" for u in mps2)
        raise UnitsAtTheDoorError(
            f"{source}: readings look like m/s^2, not g ({seen} at rest, over {where}); divide by 9.80665 "
            f"(accmocap recordings are in g); {fix}")
    if counts:
        seen = ", ".join(f"{u} |f| = {norms[names.index(u)]:.4g}" for u in counts)
        raise UnitsAtTheDoorError(
            f"{source}: readings look like raw counts, not g ({seen} at rest, over {where}); divide by the "
            f"counts per g (import it with units 'counts' and its counts_per_g); {fix}")
    if not directions:
        return
    lim = model.limits_rad()      # a DOF without limits is sampled over a full turn
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(lim[:, 0]), lim[:, 0], -np.pi)
    hi = np.where(np.isfinite(lim[:, 1]), lim[:, 1], np.pi)
    q = np.vstack([np.clip(np.zeros(model.ndof), lo, hi), rng.uniform(lo, hi, (n_poses, model.ndof))])
    e = ideal_static_readings(model, q)                       # (P, K, 3), unit vectors
    upside = []
    for k, u in enumerate(names):
        if norms[k] < 0.5 or not np.isfinite(norms[k]):
            continue          # a unit that reads ~0 at rest is not judged here (check reports it)
        d = r[k] / max(float(np.linalg.norm(r[k])), 1e-12)
        cos = e[:, k] @ d
        best, best_flip = float(cos.max()), float((-cos).max())
        if best < np.cos(np.radians(90.0)) and best_flip > np.cos(np.radians(30.0)):
            upside.append((u, float(np.degrees(np.arccos(np.clip(best, -1, 1))))))
    if upside:
        seen = ", ".join(f"{u} ({a:.0f} deg from every pose the limits allow)" for u, a in upside)
        raise UnitsAtTheDoorError(
            f"{source}: unit(s) read upside down against model '{model.name}': {seen}, at rest over {where}; "
            f"the reading reversed fits. Turn the unit's 'rotation' half a turn in the model, or negate two "
            f"axes on import; {fix}")
