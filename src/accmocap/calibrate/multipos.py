"""Reference-free (multi-position) calibration: a unit held still in many orientations.

At rest a calibrated unit reads gravity alone, ``|K^-1 (r - b)| = 1 g``, whatever its orientation.
Each static stretch ``p`` (mean reading ``r_p``) gives one equation; nonlinear least squares
(``scipy.optimize.least_squares``) finds:

* ``full`` (9 parameters): bias ``b`` (3) and ``K`` lower triangular (3 scales, 3 non-orthogonality
  terms).  A rotation of the whole unit leaves every ``|f|`` unchanged and so cannot be observed: the
  calibrated frame is fixed to the sensing axes -- x along sensing axis x, y in the plane of sensing
  axes x and y (``K = L``, see :func:`accmocap.model.unit_calibration.canonical_lower`).  Needs at least 9
  orientations; 12 or more, spread over the sphere (the six axis-up/axis-down poses plus six poses
  between them), are recommended.  The non-orthogonality terms are *second order* at axis-aligned
  poses: six axis-up/down poses alone cannot determine them.
* ``bias-scale`` (6): bias and the three scales only; needs at least 6 orientations with every
  axis both up and down.
* ``auto``: ``full`` when the orientations determine it (the Jacobian has full rank and its smallest
  relative singular value exceeds 1e-3), otherwise ``bias-scale``, with a warning saying which
  parameters the orientations leave unobservable.

Standard errors come from the Jacobian and the noise measured inside the stretches (the standard
deviation of ``|mean reading|`` of a stretch of n samples is about ``sigma / sqrt(n)``), inflated by
the reduced chi-square when there are more orientations than parameters.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.optimize import least_squares

from ..errors import CalibrationError, ObservabilityWarning, warn
from ..io.tables import Recording
from ..io.calibration import CalibrationResult, utc_now
from .static import Stretch, distinct_directions, find_static_stretches
from ..model.unit_calibration import UnitCalibration

__all__ = ["calibrate_multi_position", "g_norm_spread", "MIN_ORIENTATIONS", "PARAM_NAMES"]

MIN_ORIENTATIONS = {"full": 9, "bias-scale": 6}
RECOMMENDED_ORIENTATIONS = 12
PARAM_NAMES = {
    "full": ["b_x", "b_y", "b_z", "K_xx", "K_yx", "K_yy", "K_zx", "K_zy", "K_zz"],
    "bias-scale": ["b_x", "b_y", "b_z", "K_xx", "K_yy", "K_zz"],
}
_TRIL = np.tril_indices(3)   # (0,0) (1,0) (1,1) (2,0) (2,1) (2,2): matches PARAM_NAMES["full"][3:]


def _unpack_inv(x, params):
    """Parameters -> (A, b) with ``f = A (r - b)``, A = K^-1 lower triangular (or diagonal)."""
    b = x[:3]
    A = np.zeros((3, 3))
    if params == "full":
        A[_TRIL] = x[3:]
    else:
        A[np.diag_indices(3)] = x[3:]
    return A, b


def _pack_inv(A, b, params):
    return np.r_[b, A[_TRIL]] if params == "full" else np.r_[b, np.diag(A)]


def _to_kb(x, params):
    """The reported parameters ``(b, K[tril] or diag K)`` from the fitted ``(b, A)``."""
    A, b = _unpack_inv(x, params)
    return _pack_inv(np.linalg.inv(A), b, params)


def _resid_fn(r, w, params):
    def resid(x):
        A, b = _unpack_inv(x, params)
        return (np.linalg.norm((r - b) @ A.T, axis=1) - 1.0) * w
    return resid


def _fit(r, w, params, x0=None):
    """Least squares on ``|A (r_p - b)| - 1`` (polynomial in the parameters: well behaved)."""
    if x0 is None:
        s = float(np.median(np.linalg.norm(r, axis=1)))
        x0 = _pack_inv(np.eye(3) / s, np.zeros(3), params)
    return least_squares(_resid_fn(r, w, params), x0, method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12,
                         max_nfev=2000)


def _jacobian(fun, x, eps=1e-7):
    f0 = fun(x)
    J = np.empty((len(f0), len(x)))
    for j in range(len(x)):
        dx = np.zeros(len(x))
        dx[j] = eps
        J[:, j] = (fun(x + dx) - f0) / eps
    return J


def _kb_cov(x, cov_x, params):
    """Covariance of the reported ``(b, K)`` parameters by first-order propagation (numeric Jacobian)."""
    y0 = _to_kb(x, params)
    G = np.empty((len(y0), len(x)))
    for j in range(len(x)):
        dx = np.zeros(len(x))
        dx[j] = 1e-7
        G[:, j] = (_to_kb(x + dx, params) - y0) / 1e-7
    return G @ cov_x @ G.T


def _null_params(J, params, rel_tol=1e-3):
    """Names of the parameters the orientations cannot determine (from the small singular vectors)."""
    _, s, vt = np.linalg.svd(J, full_matrices=True)
    s_full = np.zeros(J.shape[1])
    s_full[:len(s)] = s
    weak = s_full < rel_tol * (s_full[0] if s_full[0] > 0 else 1.0)
    names = set()
    for v in vt[weak]:
        for i in np.flatnonzero(np.abs(v) > 0.3):
            names.add(PARAM_NAMES[params][i])
    return sorted(names, key=PARAM_NAMES[params].index), s_full


def g_norm_spread(f_g: np.ndarray, stretches: list[Stretch], cal: UnitCalibration | None = None,
                  unit: int = 0) -> dict:
    """|f| over the static stretches, before (cal None) or after a calibration, in g.

    Returns ``mean``, ``sd_over_poses`` (standard deviation of the per-stretch mean |f|),
    ``max_dev_over_poses`` (largest |mean |f| - 1|), and ``sd_over_samples`` (over every static sample).
    """
    means, samples = [], []
    for s in stretches:
        f = f_g[s.start:s.stop, unit]
        if cal is not None:
            f = cal.apply(f)
        nrm = np.linalg.norm(f, axis=1)
        means.append(nrm.mean())
        samples.append(nrm)
    means = np.array(means)
    allv = np.concatenate(samples)
    return {"mean": float(means.mean()), "sd_over_poses": float(means.std(ddof=1)) if len(means) > 1 else 0.0,
            "max_dev_over_poses": float(np.abs(means - 1.0).max()), "sd_over_samples": float(allv.std(ddof=1)),
            "poses": len(stretches)}


def calibrate_multi_position(recording: Recording, *, params: str = "auto", window_s: float = 0.5,
                             min_s: float = 1.0, tol_g: float | None = None) -> CalibrationResult:
    """Reference-free calibration of every unit in ``recording`` (readings in g).

    Each unit is treated on its own: its static stretches are found (:func:`find_static_stretches`),
    their mean readings must all have norm 1 g after calibration.  ``params``: ``auto``, ``full`` or
    ``bias-scale`` (see the module docstring).  Warns (ObservabilityWarning) when the orientations are
    too few or too alike; raises CalibrationError when fewer than the smallest model needs.
    """
    if params not in ("auto", "full", "bias-scale"):
        raise CalibrationError(f"unknown multi-position model '{params}'; use auto, full or bias-scale")
    date = utc_now()
    units, warns, rep = {}, [], {}
    for k, name in enumerate(recording.unit_names):
        f = recording.f_g[:, k:k + 1]
        st = find_static_stretches(f, recording.rate_hz, window_s=window_s, min_s=min_s, tol_g=tol_g)
        r = np.array([s.mean_g[0] for s in st]).reshape(-1, 3)
        n = np.array([s.n for s in st], float)
        n_dir = distinct_directions(r) if len(r) else 0
        unit_warn = []

        def note(msg):
            warn(msg, ObservabilityWarning)
            unit_warn.append(msg)

        if n_dir < MIN_ORIENTATIONS["bias-scale"]:
            raise CalibrationError(
                f"unit {name}: found {len(st)} static stretch(es) in {n_dir} distinct orientation(s); the "
                f"reference-free calibration needs at least {MIN_ORIENTATIONS['bias-scale']} (bias and scales) or "
                f"{MIN_ORIENTATIONS['full']} (also non-orthogonality), {RECOMMENDED_ORIENTATIONS}+ recommended. "
                "Hold the unit still (>= 1 s) in more orientations, or loosen tol_g", option="tol_g")
        sd = np.array([s.sd_g[0] for s in st])
        sigma = float(np.sqrt(np.mean(sd ** 2)))            # per-axis reading noise, g
        w = np.sqrt(n) / max(sigma, 1e-6)                    # 1 / sd of |mean reading|
        chosen, sol = params, None
        if params in ("auto", "full"):
            if n_dir < MIN_ORIENTATIONS["full"]:
                msg = (f"unit {name}: {n_dir} distinct orientations are too few for the full model (bias, scales "
                       f"and non-orthogonality need >= {MIN_ORIENTATIONS['full']}, {RECOMMENDED_ORIENTATIONS}+ "
                       "recommended)")
                if params == "full":
                    raise CalibrationError(msg + "; use params='bias-scale' or record more orientations", option="params")
                note(msg + "; fitted bias and scales only (non-orthogonality not estimated)")
                chosen = "bias-scale"
            else:
                # observability is judged at the (robust) bias-and-scale solution, which also starts the full fit
                bs = _fit(r, w, "bias-scale")
                A0, b0 = _unpack_inv(bs.x, "bias-scale")
                x_full0 = _pack_inv(A0, b0, "full")
                weak, s_full = _null_params(_jacobian(_resid_fn(r, w, "full"), x_full0), "full")
                if weak:
                    msg = (f"unit {name}: the {n_dir} orientations are too alike to determine "
                           f"{', '.join(weak)} (relative singular values down to {s_full[-1] / s_full[0]:.1e}); "
                           "add orientations between the axis-up/axis-down poses")
                    if params == "full":
                        note(msg)
                        sol = _fit(r, w, "full", x_full0)
                        chosen = "full"
                    else:
                        note(msg + "; fitted bias and scales only")
                        chosen, sol = "bias-scale", bs
                else:
                    chosen, sol = "full", _fit(r, w, "full", x_full0)
        if sol is None:
            sol = _fit(r, w, chosen)
        if chosen == "bias-scale":
            weak, s_full = _null_params(sol.jac, "bias-scale")
            if weak:
                note(f"unit {name}: the orientations cannot determine {', '.join(weak)}: turn each axis both up "
                     "and down")
        elif n_dir < RECOMMENDED_ORIENTATIONS:
            note(f"unit {name}: only {n_dir} distinct orientations; {RECOMMENDED_ORIENTATIONS}+ are recommended "
                 "for the full model (standard errors below say how well each parameter is determined)")
        A, b = _unpack_inv(sol.x, chosen)
        K = np.linalg.inv(A)
        J = sol.jac
        dof = len(r) - J.shape[1]
        chi2 = float(np.sum(sol.fun ** 2) / dof) if dof > 0 else float("nan")
        cov = _kb_cov(sol.x, np.linalg.pinv(J.T @ J) * (max(1.0, chi2) if np.isfinite(chi2) else 1.0), chosen)
        sdp = np.sqrt(np.clip(np.diag(cov), 0, None))
        std = {nm: float(v) for nm, v in zip(PARAM_NAMES[chosen], sdp)}
        std = {"bias_mg": [1e3 * std["b_x"], 1e3 * std["b_y"], 1e3 * std["b_z"]],
               "params": std, "params_unit": "b_* in g, K_* dimensionless"}
        cal = UnitCalibration(name=name, K=K, bias_g=b, noise_cov_g2=np.linalg.inv(K) @ np.diag(np.full(3, sigma ** 2))
                              @ np.linalg.inv(K).T, method=f"multi-position ({chosen})", date_utc=date,
                              std_errors=std, warnings=tuple(unit_warn))
        before = g_norm_spread(f, st, None)
        after = g_norm_spread(f, st, cal)
        res_mg = 1e3 * sol.fun / w
        residuals = {"per_pose_norm_mg": res_mg.round(4).tolist(), "rms_mg": float(np.sqrt(np.mean(res_mg ** 2))),
                     "reduced_chi2": chi2, "orientations": n_dir, "stretches": len(st),
                     "g_norm_before": before, "g_norm_after": after}
        cal = replace(cal, residuals=residuals)
        units[name] = cal
        warns += unit_warn
        rep[name] = {"params": chosen, "stretches": [[s.start, s.stop] for s in st], "orientations": n_dir,
                     "noise_sd_mg": 1e3 * sigma, "g_norm_before": before, "g_norm_after": after}
    return CalibrationResult("multi-position", units, {"units": rep}, warns)
