"""Geometry from motion: joint centres and each unit's lever arm to its joint (``calibrate --geometry``).

Method (Seel, Schauer & Raisch, "Joint axis and position estimation from inertial measurement data for
motion analysis", IEEE ICRA 2012, in specific-force form).  For a point ``c`` fixed on a rigid segment and
a unit on it at ``c - o`` (``o``: the vector from the unit to ``c``, in the unit's frame), the specific force
at ``c`` is, in the unit's frame,

    f_c = f_unit + (w x (w x o) + w' x o) / g0 = f_unit + K(w, w') o / g0

with ``w`` the unit's angular rate (gyroscope, rad/s) and ``w'`` its derivative.  A joint centre belongs to
both segments, so the vectors ``f_c`` the parent's and the child's units give are one vector in two
frames: their **norms** are equal at every sample, whatever the joint angles are:

    r_t = |g0 f_1 + K_1 o_1| - |g0 f_2 + K_2 o_2| = 0      (m/s^2)

For a root joint on a fixed base (parent ``world``, not free) the joint centre does not accelerate, so
``|g0 f_2 + K_2 o_2| = g0``.  The lever arms ``o`` of every unit of the joint's two segments are found
together by least squares (Gauss-Newton from the model's nominal geometry).  Standard errors (gyroscope
path): a sandwich ``(J^T J)^+ S (J^T J)^+`` with ``S`` the Newey-West long-run covariance of the
per-sample scores (residuals of unequal size, correlated between a joint's pairs and over time), plus
the units' residual intrinsic errors (:class:`IntrinsicPriors`) carried through the fit's Jacobian;
a joint whose standard error exceeds ``max_sd_m`` (20 mm) is not estimated (``docs/calibration.md``,
"How certain it is (with gyroscopes)").

A hinge (1 DOF) leaves the position **along its axis** unobservable (moving every ``o`` along the axis
changes no residual): that direction is found from the Jacobian's null space, the estimate is moved along
it to the point nearest the units (Seel's rule: the smallest ``sum |o|^2``), and its standard error is
reported for the observable directions only (``axial: null`` in the report).

``w'`` is a Savitzky-Golay derivative (quadratic, ~0.1 s window) of the gyroscope.  Without gyroscope
columns, :func:`calibrate_geometry_accel` takes ``w`` and ``w'`` from the model-based estimator's smoothed
angles, rates and accelerations (through the Newton-Euler recursion) and iterates estimator and fit
towards their fixed point, then refines the geometry by Gauss-Newton on the forward filter's whitened
innovations with the filter re-run for every geometry (the prediction-error method: the readings'
likelihood under the filter's model); it refuses a recording whose motion does
not excite the lever arms (``docs/calibration.md``, "Without gyroscopes").  The report's ``path`` names
the path taken.

Results (metres): each unit's ``position_m`` in its segment's frame (minus ``R_segment_unit o``), and each
joint's ``origin_m`` in its parent's frame (the parent units' positions plus ``R_segment_unit o``),
written in the one calibration file format; ``capture --calibration`` applies them to the model.
"""

from __future__ import annotations

import functools
import itertools
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from ..errors import CalibrationError, ObservabilityWarning
from ..io.tables import Recording
from ..kinematics.forward import G0_MPS2
from ..model.body import WORLD, BodyModel
from ..io.calibration import CalibrationResult, utc_now
from ..model.unit_calibration import UnitCalibration
from ..kinematics.forward import sensor_model

__all__ = ["calibrate_geometry", "calibrate_geometry_accel", "PATH_GYRO", "PATH_ACCEL", "lever_arm_residuals", "angular_acceleration", "NULL_REL", "split_half_agreement",
           "IntrinsicPriors", "NO_PRIORS", "long_run_covariance"]

PATH_GYRO = "gyroscope"
PATH_ACCEL = "accelerometer-only"

NULL_REL = 1e-2
"""A direction of the lever arms whose singular value (of the residuals' Jacobian) is below this fraction
of the largest is taken as unobservable (a hinge's axis: exactly null without noise, ~1e-3 with it)."""


def angular_acceleration(omega: np.ndarray, rate_hz: float, window_s: float = 0.1) -> np.ndarray:
    """``w'`` (N, 3) rad/s^2 of rates ``omega`` (N, 3) rad/s: Savitzky-Golay derivative, quadratic."""
    n = len(omega)
    w = max(5, int(round(window_s * rate_hz)) | 1)
    if n < w:
        raise CalibrationError(f"geometry needs at least {w} samples, got {n}")
    return savgol_filter(omega, w, 2, deriv=1, delta=1.0 / rate_hz, axis=0)


def _K_times(w, wd, o):
    """K(w, w') o = w x (w x o) + w' x o, rows (N, 3)."""
    return np.cross(w, np.cross(w, o)) + np.cross(wd, o)


def lever_arm_residuals(f_mps2, w, wd, o, pairs, fixed):
    """Residuals (m/s^2) for lever arms ``o`` (K, 3): per pair (i, k) ``|f_i + K_i o_i| - |f_k + K_k o_k|``,
    per fixed-base unit ``|f_k + K_k o_k| - g0``; f (N, K, 3) in m/s^2."""
    c = [np.linalg.norm(f_mps2[:, k] + _K_times(w[:, k], wd[:, k], o[k]), axis=1) for k in range(len(o))]
    out = [c[i] - c[k] for i, k in pairs] + [c[k] - G0_MPS2 for k in fixed]
    return np.concatenate(out) if out else np.zeros(0)


def _eff_factor(r: np.ndarray, blocks: int) -> float:
    """``(1 + rho) / (1 - rho)`` from the lag-1 autocorrelation of the residual blocks (>= 1)."""
    rs = r.reshape(blocks, -1)
    num = np.sum(rs[:, 1:] * rs[:, :-1])
    den = np.sum(rs * rs)
    rho = float(num / den) if den > 0 else 0.0
    rho = min(max(rho, 0.0), 0.99)
    return (1 + rho) / (1 - rho)


@dataclass(frozen=True)
class IntrinsicPriors:
    """How well the units' intrinsics are known when geometry is calibrated: standard deviations, per axis
    and unit, of what an intrinsic calibration leaves (or of the factory calibration's errors).

    ``acc_bias_mg`` (mg), ``acc_scale_pct`` (%), ``gyro_bias_dps`` (deg/s), ``gyro_scale_pct`` (%).  The
    defaults are generic for MEMS units after a calibration (a few mg, half a percent, a fraction of a
    deg/s), not fitted to any recording; 0 leaves a source out.  A uniform error of half-width ``a`` (as
    the simulator draws them) has ``sd = a / sqrt(3)``."""

    acc_bias_mg: float = 2.0
    acc_scale_pct: float = 0.3
    gyro_bias_dps: float = 0.3
    gyro_scale_pct: float = 0.3

    def __post_init__(self):
        for name in ("acc_bias_mg", "acc_scale_pct", "gyro_bias_dps", "gyro_scale_pct"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise CalibrationError(f"intrinsic prior {name} must be a finite number >= 0 (0 leaves it out), "
                                       f"got {v!r}")

    def sd_vector(self) -> np.ndarray:
        """(12,) per unit: accelerometer bias (m/s^2) and scale (1), gyroscope bias (rad/s) and scale (1),
        three axes each, in :data:`NUISANCE_ORDER`."""
        return np.repeat([self.acc_bias_mg * 1e-3 * G0_MPS2, self.acc_scale_pct / 100.0,
                          np.radians(self.gyro_bias_dps), self.gyro_scale_pct / 100.0], 3)


NO_PRIORS = IntrinsicPriors(0.0, 0.0, 0.0, 0.0)
"""Intrinsics taken as exact (the standard errors are the noise's only)."""

NUISANCE_ORDER = ("acc_bias", "acc_scale", "gyro_bias", "gyro_scale")
N_NUIS = 12
"""Nuisance parameters per unit (:meth:`IntrinsicPriors.sd_vector`)."""


def _nuisance_jacobian(fj, wj, wdj, o, pairs, fixed, sd):
    """``dr / dtheta`` (m, 12 K): the residuals' change per unit change of each unit's intrinsic errors,
    by central differences over +-1 prior sd (so it is the secant over the prior's range); columns of a
    source whose sd is 0 are 0.  ``fj`` (N, K, 3) m/s^2, ``wj`` / ``wdj`` (N, K, 3) rad/s, rad/s^2.
    Unit ``k``'s errors change only its own norm ``c_k = |f_k + K_k o_k|``, which enters each residual
    block with the sign it has there (:func:`lever_arm_residuals`)."""
    N, K = fj.shape[0], fj.shape[1]
    blocks = [(i, k) for i, k in pairs] + [(k, None) for k in fixed]
    Jn = np.zeros((N * len(blocks), N_NUIS * K))
    for k in range(K):
        signs = [(b, 1.0 if i == k else (-1.0 if k2 == k else 0.0)) for b, (i, k2) in enumerate(blocks)]
        signs = [(b, sg) for b, sg in signs if sg != 0.0]
        if not signs:
            continue
        for q in range(N_NUIS):
            h = sd[q]
            if h <= 0:
                continue
            src, a = divmod(q, 3)
            c = []
            for sgn in (1.0, -1.0):
                f2, w2, wd2 = fj[:, k], wj[:, k], wdj[:, k]
                if src == 0:
                    f2 = f2.copy(); f2[:, a] += sgn * h
                elif src == 1:
                    f2 = f2.copy(); f2[:, a] *= 1 + sgn * h
                elif src == 2:
                    w2 = w2.copy(); w2[:, a] += sgn * h
                else:
                    w2 = w2.copy(); w2[:, a] *= 1 + sgn * h
                    wd2 = wd2.copy(); wd2[:, a] *= 1 + sgn * h
                c.append(np.linalg.norm(f2 + _K_times(w2, wd2, o[k]), axis=1))
            dc = (c[0] - c[1]) / (2 * h)
            for b, sg in signs:
                Jn[b * N:(b + 1) * N, N_NUIS * k + q] = sg * dc
    return Jn


def _ar1_bandwidth(g: np.ndarray) -> int:
    """Bartlett-kernel lag truncation for the long-run covariance of the score series ``g`` (T, p):
    Andrews (1991, Econometrica 59, eq. 6.4) with an AR(1) fitted to each standardised column,
    ``L = 1.1447 (alpha(1) T)^(1/3)``, at most ``T / 4``."""
    T = len(g)
    if T < 8:
        return 0
    sd = g.std(axis=0)
    z = g[:, sd > 0] / sd[sd > 0]
    if z.shape[1] == 0:
        return 0
    rho = np.clip(np.sum(z[1:] * z[:-1], axis=0) / np.sum(z[:-1] ** 2, axis=0), -0.97, 0.97)
    s2 = np.mean((z[1:] - rho * z[:-1]) ** 2, axis=0)
    num = np.sum(4 * rho ** 2 * s2 ** 2 / ((1 - rho) ** 6 * (1 + rho) ** 2))
    den = np.sum(s2 ** 2 / (1 - rho) ** 4)
    alpha = num / den if den > 0 else 0.0
    return int(min(np.floor(1.1447 * (alpha * T) ** (1.0 / 3.0)), T // 4))


def long_run_covariance(g: np.ndarray, lags: int | None = None) -> tuple[np.ndarray, int]:
    """Newey-West (1987) estimate of ``sum_l E[g_t g_{t+l}^T]`` from the series ``g`` (T, p): the
    lag-``l`` autocovariances (sums over t, not means) weighted by the Bartlett kernel ``1 - l / (L + 1)``
    up to ``L`` (:func:`_ar1_bandwidth` unless ``lags`` is given).  Returns ``(S (p, p), L)``: ``S`` is
    the covariance of ``sum_t g_t`` (heteroscedasticity- and autocorrelation-consistent)."""
    g = np.asarray(g, float)
    L = _ar1_bandwidth(g) if lags is None else int(lags)
    S = g.T @ g
    for lag in range(1, L + 1):
        G = g[lag:].T @ g[:-lag]
        S += (1.0 - lag / (L + 1.0)) * (G + G.T)
    return S, L


def calibrate_geometry(model: BodyModel, recording: Recording, *, window_s: float = 0.1,
                       min_rate_radps: float = 0.0, accel_options: dict | None = None,
                       priors: IntrinsicPriors | None = None, max_sd_m: float | None = None) -> CalibrationResult:
    """Joint centres and unit lever arms of ``model`` from ``recording`` (accelerometer and gyroscope).

    A recording without gyroscope columns takes the accelerometer-only path,
    :func:`calibrate_geometry_accel` (``accel_options``: its keyword options); the report's ``path`` says
    which was used (:data:`PATH_GYRO` or :data:`PATH_ACCEL`).

    Returns a :class:`CalibrationResult` whose units carry ``position_m`` (and ``std_errors``) and whose
    report has ``joints``: ``{name: {"origin_m", "origin_sd_m", "units", "rms_residual_mps2", ...}}``.
    ``min_rate_radps``: samples where every unit of the joint turns slower than this are left out (they
    carry no lever-arm information, only noise); 0 keeps all.

    Gyroscope path: the standard errors (``std_errors["position_m"]``, ``origin_sd_m``) are the noise's
    (heteroscedasticity- and autocorrelation-consistent: ``position_noise_m``, ``origin_sd_noise_m``) and
    the units' intrinsic errors' (``priors``, default :class:`IntrinsicPriors`; :data:`NO_PRIORS` leaves
    them out), see :func:`_fit_lever_arms`.  A joint whose worst standard error (a unit position on its
    segment, or its centre) exceeds ``max_sd_m`` (metres, default :data:`ACCEL_MAX_SD_M`, 20 mm, as on the
    accelerometer-only path) is not estimated: its units keep the model's geometry, and one line in
    ``warnings`` (an :class:`~accmocap.errors.ObservabilityWarning`) and the joint's ``skipped`` say why;
    when no joint is left, :class:`CalibrationError` says it.
    """
    return _calibrate_geometry(model, recording, window_s=window_s, min_rate_radps=min_rate_radps,
                               accel_options=accel_options, priors=priors, max_sd_m=max_sd_m)[0]


def _calibrate_geometry(model, recording, *, window_s=0.1, min_rate_radps=0.0, accel_options=None,
                        priors=None, max_sd_m=None):
    """:func:`calibrate_geometry`, and the covariance parts ``{"unit U" | "joint J": (cov_noise (3, 3),
    D (3, 12 K))}`` (empty on the accelerometer-only path)."""
    recording.check_against(model, "recording")
    if recording.omega_radps is None or not np.any(recording.has_gyro):
        return calibrate_geometry_accel(model, recording, **(accel_options or {})), {}
    priors = IntrinsicPriors() if priors is None else priors
    max_sd_m = ACCEL_MAX_SD_M if max_sd_m is None else float(max_sd_m)
    rate = recording.rate_hz
    w_all = recording.omega_radps
    wd_all = np.full_like(w_all, np.nan)
    for u in model.units:
        if recording.has_gyro[u.index]:
            wd_all[:, u.index] = angular_acceleration(np.nan_to_num(w_all[:, u.index]), rate, window_s)
    positions, joint_report = _fit_lever_arms(model, recording.f_g * G0_MPS2, w_all, wd_all,
                                              np.asarray(recording.has_gyro, bool), min_rate_radps,
                                              priors=priors, max_sd_m=max_sd_m)
    weak = [r["skipped"] for r in joint_report.values() if r.get("weak")]
    if not positions:
        if weak:
            why = "; ".join(f"{jn}: {r['weak']}" for jn, r in joint_report.items() if r.get("weak"))
            raise CalibrationError(f"geometry: {WEAK_MOTION} on any joint ({why}; above max_sd_m="
                                   f"{1e3 * max_sd_m:g} mm); {WEAK_FIX}")
        raise CalibrationError("geometry: no joint could be estimated (each needs units with gyroscopes on its "
                               f"segment and, for a child joint, on its parent): {joint_report}")
    parts = {f"unit {n}": (t[2], t[3]) for n, t in positions.items()}
    for jn, r in joint_report.items():
        if "_origin_parts" in r:
            parts[f"joint {jn}"] = r.pop("_origin_parts")
    res = _result(positions, joint_report, rate, "Seel 2012 norm equality, gyroscope", PATH_GYRO,
                  extra={"intrinsic_priors": {"acc_bias_mg": priors.acc_bias_mg, "acc_scale_pct": priors.acc_scale_pct,
                                              "gyro_bias_dps": priors.gyro_bias_dps,
                                              "gyro_scale_pct": priors.gyro_scale_pct},
                         "max_sd_m": max_sd_m})
    for msg in weak:
        res.warnings.append("geometry: " + msg)
        warnings.warn("geometry: " + msg, ObservabilityWarning, stacklevel=3)
    return res, parts


def _result(positions, joint_report, rate, method, path, extra=None) -> CalibrationResult:
    now = utc_now()
    units = {}
    for name, t in positions.items():
        se = {"position_m": np.sqrt(np.maximum(np.diag(t[1]), 0)).tolist()}
        if len(t) > 2:
            se["position_noise_m"] = np.sqrt(np.maximum(np.diag(t[2]), 0)).tolist()
        units[name] = UnitCalibration(name=name, position_m=t[0], method="geometry", date_utc=now, std_errors=se)
    report = {"joints": joint_report, "rate_hz": rate, "method": method, "path": path}
    report.update(extra or {})
    return CalibrationResult("geometry", units, report=report, warnings=[])


def _fit_lever_arms(model, f, w_all, wd_all, has_w, min_rate_radps, eff_factor=None, model_nulls=False,
                    priors: IntrinsicPriors | None = None, max_sd_m: float | None = None):
    """The norm-equality fit, joint by joint.  ``f`` (N, K, 3) m/s^2, ``w_all`` / ``wd_all`` (N, K, 3) each
    unit's angular rate (rad/s) and acceleration (rad/s^2) in its own frame, ``has_w`` (K,) the units that
    have them.  Returns ``(positions, joint_report)``: unit -> (position (3,), covariance (3, 3)) in its
    segment's frame (metres), and the per-joint report.  ``model_nulls``: a hinge has at least one
    unobservable direction (the smallest singular value's) whatever the singular values' sizes (the
    accelerometer-only path: its rates' errors blur the threshold ``NULL_REL`` for the hinge's axis, and a
    direction that is null in one iteration and not in the next would make the iteration jump).

    Covariance.  ``priors`` None (the accelerometer-only path): the Gauss-Newton covariance
    ``s^2 (J^T J)^+`` with the residual variance inflated by ``eff_factor`` (default the lag-1 factor
    :func:`_eff_factor`).  ``priors`` given (the gyroscope path): the sandwich
    ``(J^T J)^+ S (J^T J)^+`` with ``S`` the Newey-West long-run covariance of the per-sample scores
    ``g_t = sum_b J_bt r_bt`` (:func:`long_run_covariance`: residuals of unequal size, correlated between
    the pairs of one sample and over time), plus the intrinsic errors marginalised,
    ``D Sigma D^T`` with ``D = -(J^T J)^+ J^T dr/dtheta`` and ``Sigma`` the priors' variances
    (:func:`_nuisance_jacobian`).  Each position then carries ``(p, cov, cov_noise, D_global)``:
    ``D_global`` (3, 12 K) its sensitivity to every unit's intrinsic errors (unit ``k``'s at columns
    ``12 k .. 12 k + 11``), so that two estimates sharing units can be compared (:func:`split_half_agreement`)."""
    eff_factor = eff_factor or _eff_factor
    K_all = len(model.units)
    sd_prior = None if priors is None else priors.sd_vector()
    ok_rows = np.isfinite(f).all(axis=(1, 2))
    units_by_seg = {s: [u for u in model.units_on(s) if has_w[u.index]] for s in model.segments}
    positions: dict[str, tuple] = {}   # unit -> (p (3,), cov (3,3)[, cov_noise, D (3, 12 K)]) in segment frame
    seg_mean_cov: dict[str, np.ndarray] = {}     # segment -> noise covariance of its units' mean position
    to_joint: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}   # (unit, joint) -> (o, cov) unit frame
    joint_report: dict = {}
    for j in model.joints:
        child = units_by_seg[j.segment]
        if j.parent == WORLD and j.free:
            joint_report[j.name] = {"skipped": "a free root has no fixed centre"}
            continue
        if not child:
            joint_report[j.name] = {"skipped": f"no unit with a gyroscope on segment '{j.segment}'"}
            continue
        parent = [] if j.parent == WORLD else units_by_seg[j.parent]
        if j.parent != WORLD and not parent:
            joint_report[j.name] = {"skipped": f"no unit with a gyroscope on segment '{j.parent}'"}
            continue
        us = parent + child
        idx = [u.index for u in us]
        rows = ok_rows & np.isfinite(w_all[:, idx]).all(axis=(1, 2))
        if min_rate_radps > 0:
            rows &= np.linalg.norm(w_all[:, idx], axis=2).max(axis=1) >= min_rate_radps
        n = int(rows.sum())
        if n < 20:
            joint_report[j.name] = {"skipped": f"only {n} usable samples"}
            continue
        fj, wj, wdj = f[rows][:, idx], w_all[rows][:, idx], wd_all[rows][:, idx]
        npar = len(parent)
        pairs = ([(0, npar + k) for k in range(len(child))] + [(i, npar) for i in range(1, npar)]) if parent else []
        fixed = [] if parent else list(range(len(child)))
        # start: the nominal geometry (unit -> joint centre, unit frame)
        o0 = []
        for u in parent:
            p_nom = positions.get(u.name, (u.position_m, None))[0]
            o0.append(u.R_segment_unit.T @ (j.origin_m - p_nom))
        for u in child:
            o0.append(-(u.R_segment_unit.T @ u.position_m))
        x0 = np.concatenate(o0)

        def fun(x):
            return lever_arm_residuals(fj, wj, wdj, x.reshape(-1, 3), pairs, fixed)

        sol = least_squares(fun, x0, method="lm" if len(fun(x0)) > len(x0) else "trf", x_scale=0.1)
        x = sol.x
        J = sol.jac
        U, s, Vt = np.linalg.svd(J, full_matrices=False)
        tol = s[0] * NULL_REL if len(s) else 0.0
        if model_nulls and len(s) and j.ndof == 1:
            tol = max(tol, s[-1] * (1 + 1e-12))
        joint_sv = (s / s[0]).tolist() if len(s) else []
        null = Vt[s <= tol] if len(s) else np.zeros((0, len(x)))
        axial = False
        if len(null):
            # unobservable directions (a hinge's axis): move to the smallest sum |o|^2 along them
            for v in null:
                x = x - (x @ v) / (v @ v) * v
            axial = True
        r = fun(x)
        m = len(r)
        dof = max(m - (len(x) - len(null)), 1)
        blocks = max(len(pairs) + len(fixed), 1)
        s_inv = np.where(s > tol, 1.0 / np.where(s > tol, s, 1.0), 0.0)
        H_pinv = (Vt.T * s_inv ** 2) @ Vt                  # (J^T J)^+ on the observable directions
        extra_rep = {}
        if priors is None:
            s2 = float(r @ r / dof) * eff_factor(r, blocks)
            cov = H_pinv * s2
            cov_noise, Dg = cov, None
        else:
            scores = np.einsum("btp,bt->tp", J.reshape(blocks, n, -1), r.reshape(blocks, n))
            S_lr, lags = long_run_covariance(scores)
            cov_noise = H_pinv @ S_lr @ H_pinv * (m / dof)
            Jn = _nuisance_jacobian(fj, wj, wdj, x.reshape(-1, 3), pairs, fixed, sd_prior)
            D = -H_pinv @ (J.T @ Jn)                         # d x / d theta, (3 U, 12 U)
            cov = cov_noise + (D * sd_prior[np.tile(np.arange(N_NUIS), len(us))] ** 2) @ D.T
            Dg = np.zeros((len(x), N_NUIS * K_all))
            for k, u in enumerate(us):
                Dg[:, N_NUIS * u.index:N_NUIS * u.index + N_NUIS] = D[:, N_NUIS * k:N_NUIS * k + N_NUIS]
            extra_rep = {"hac_lags": lags}
        o = x.reshape(-1, 3)
        for k, u in enumerate(us):
            ck = cov[3 * k:3 * k + 3, 3 * k:3 * k + 3]
            to_joint[(u.name, j.name)] = (o[k], ck)
            if k >= npar:        # a unit on the joint's own segment: its position is minus R o
                R = u.R_segment_unit
                if priors is None:
                    positions[u.name] = (-(R @ o[k]), R @ ck @ R.T)
                else:
                    cn = cov_noise[3 * k:3 * k + 3, 3 * k:3 * k + 3]
                    positions[u.name] = (-(R @ o[k]), R @ ck @ R.T, R @ cn @ R.T, -(R @ Dg[3 * k:3 * k + 3]))
        if priors is not None:
            # the noise covariance of the mean position of this segment's units (cross terms kept), for
            # the next joint's centre, which is placed from them
            Rc = np.zeros((3, 3 * len(child)))
            for k, u in enumerate(child):
                Rc[:, 3 * k:3 * k + 3] = u.R_segment_unit / len(child)
            cb = slice(3 * npar, 3 * (npar + len(child)))
            seg_mean_cov[j.segment] = Rc @ cov_noise[cb, cb] @ Rc.T
        origins = []
        for k, u in enumerate(parent):
            prev = positions.get(u.name)
            R = u.R_segment_unit
            ck = cov[3 * k:3 * k + 3, 3 * k:3 * k + 3]
            if prev is None:
                p, pc, pcn, pD = u.position_m, np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, N_NUIS * K_all))
            else:
                p, pc = prev[0], prev[1]
                pcn, pD = (prev[2], prev[3]) if len(prev) > 2 else (pc, None)
            if priors is None:
                origins.append((p + R @ o[k], pc + R @ ck @ R.T))
            else:
                origins.append((p + R @ o[k], None, pcn, pD + R @ Dg[3 * k:3 * k + 3]))
        rep = {"units": [u.name for u in us], "samples": n, "singular_values_rel": joint_sv, "rms_residual_mps2": float(np.sqrt(np.mean(r ** 2))),
               "axial": None if axial else "observed",
               "lever_arms_m": {u.name: o[k].tolist() for k, u in enumerate(us)},
               "lever_arms_sd_m": {u.name: np.sqrt(np.maximum(np.diag(cov)[3 * k:3 * k + 3], 0)).tolist()
                                   for k, u in enumerate(us)}}
        if axial:
            rep["axial"] = None
            rep["note"] = ("a hinge: the position along its axis is not observable; set to the point nearest the "
                           "units (standard errors for the other directions)")
        rep.update(extra_rep)
        if origins:
            # the parent units agree on one joint centre: their mean (covariance of the mean of the estimates)
            po = np.mean([t[0] for t in origins], axis=0)
            if priors is None:
                pcov = np.mean([t[1] for t in origins], axis=0) / len(origins)
            else:
                # this fit's part exactly (the parent units' lever arms are correlated), plus the parent
                # units' mean position's (their own fit, cross terms kept; the two fits' correlation, from
                # the parent units' readings used in both, is left out); the intrinsic errors through the
                # mean's sensitivity
                P = len(origins)
                Rs = np.zeros((3, 3 * P))
                for k, u in enumerate(parent):
                    Rs[:, 3 * k:3 * k + 3] = u.R_segment_unit / P
                prev_mean = seg_mean_cov.get(j.parent)
                if prev_mean is None or any(u.name not in positions for u in parent):
                    prev_mean = np.mean([t[2] for t in origins], axis=0)
                pcn = Rs @ cov_noise[:3 * P, :3 * P] @ Rs.T + prev_mean
                pD = np.mean([t[3] for t in origins], axis=0)
                pcov = pcn + (pD * np.tile(sd_prior, K_all) ** 2) @ pD.T
                rep["origin_sd_noise_m"] = np.sqrt(np.maximum(np.diag(pcn), 0)).tolist()
                rep["_origin_parts"] = (pcn, pD)
            rep["origin_m"] = po.tolist()
            rep["origin_sd_m"] = np.sqrt(np.maximum(np.diag(pcov), 0)).tolist()
        else:
            rep["origin_m"] = list(map(float, j.origin_m))     # a fixed base: the origin is the world's choice
            rep["origin_sd_m"] = None
        if max_sd_m is not None:
            # a hinge's centre is any point of its axis: only the components across the axis count
            # (the axis: a in the parent frame, F^T a in the segment's, F the joint's frame rotation)
            Pa = Ps = np.eye(3)
            if j.ndof == 1:
                ax = j.axis_vectors[0]
                axs = np.asarray(j.frame_rotation).T @ ax
                Pa, Ps = np.eye(3) - np.outer(ax, ax), np.eye(3) - np.outer(axs, axs)
            worst = max([(_sd_across(positions[u.name][1], Ps), f"unit {u.name}") for u in child]
                        + ([(_sd_across(pcov, Pa), f"joint {j.name}")] if origins else []))
            if not np.isfinite(worst[0]) or worst[0] > max_sd_m:
                size = f"{1e3 * worst[0]:.3g} mm" if np.isfinite(worst[0]) and worst[0] < 1.0 else "above 1 m"
                for u in child:
                    positions.pop(u.name, None)
                seg_mean_cov.pop(j.segment, None)
                for u in us:
                    to_joint.pop((u.name, j.name), None)
                joint_report[j.name] = {
                    "skipped": (f"joint {j.name} not estimated: {WEAK_MOTION} (standard error {size} on {worst[1]}, "
                                f"above max_sd_m={1e3 * max_sd_m:g} mm); its units keep the model's geometry; "
                                f"{WEAK_FIX}"),
                    "weak": f"standard error {size} on {worst[1]}", "worst_sd_m": worst[0], "samples": n}
                continue
        joint_report[j.name] = rep
    return positions, joint_report


WEAK_MOTION = "the motion does not excite the lever arms enough"
WEAK_FIX = "record faster motion (every joint turning, about 1 rad/s or more)"


def _sd_across(cov: np.ndarray, P: np.ndarray) -> float:
    """The largest standard error (metres) of a coordinate of ``P x``, ``x`` of covariance ``cov``."""
    return float(np.sqrt(np.max(np.maximum(np.diag(P @ cov @ P.T), 0))))


ACCEL_MAX_SD_M = 2e-2
"""Accelerometer-only path: the largest standard error (any observable component of any unit position or
joint centre, metres) accepted; above it the motion does not excite the lever arms enough."""


ANDERSON_MAX_JUMP_M = 0.05
"""The farthest (metres, any coordinate) an Anderson extrapolation may land from the plain iteration's step;
farther, the plain step is taken."""

ESTIMATOR_DEFAULTS = {"warn_unobservable": False, "nis_gate": 0.0, "adapt_noise": False, "honest_sd": False,
                      "monitor_sigma": 0.0, "static_startup": False}
"""The model-based estimator's options on the accelerometer-only path (``estimator_options`` overrides)."""


def _geometry_vector(model: BodyModel) -> np.ndarray:
    """Every unit position (segment frame) and every joint origin (parent frame), metres, flattened."""
    return np.concatenate([u.position_m for u in model.units] + [j.origin_m for j in model.joints])


def _with_geometry(model: BodyModel, x: np.ndarray) -> BodyModel:
    """``model`` with the geometry vector ``x`` (:func:`_geometry_vector`'s layout)."""
    k = len(model.units)
    d = model.to_dict()
    for i, u in enumerate(d["units"]):
        u["position"] = x[3 * i:3 * i + 3].tolist()
    for i, j in enumerate(d["joints"]):
        j["origin"] = x[3 * (k + i):3 * (k + i) + 3].tolist()
    return BodyModel.build(model.name, d["joints"], d["units"], d["gravity"], model.source, model.description)


def _eff_factor_iat(r: np.ndarray, blocks: int) -> float:
    """Variance inflation ``1 + 2 sum_k rho_k`` (the integrated autocorrelation time, Geyer's initial
    positive sequence: summed while consecutive pairs of autocorrelations stay positive), >= 1.

    The accelerometer-only path's residuals carry the estimator's errors in the rates, slow compared with
    the sampling; the lag-1 AR(1) factor of the gyroscope path undercounts their correlation."""
    rs = r.reshape(blocks, -1)
    rs = rs - rs.mean(axis=1, keepdims=True)
    n = rs.shape[1]
    den = float(np.sum(rs * rs))
    if den <= 0 or n < 4:
        return 1.0
    nfft = 1 << (2 * n - 1).bit_length()
    spec = np.fft.rfft(rs, nfft, axis=1)
    acf = np.fft.irfft(spec * np.conj(spec), nfft, axis=1)[:, :n].sum(axis=0) / den
    tau = 1.0
    for k in range(1, n - 1, 2):
        pair = acf[k] + acf[k + 1]
        if pair <= 0:
            break
        tau += 2 * pair
    return max(tau, 1.0)


def _fixed_point_inflation(m: BodyModel, pos: dict, rep: dict, hx: np.ndarray, hf: np.ndarray) -> float:
    """Carry the fit's covariances (rates held fixed) through the fixed point, in place.

    The geometry ``x*`` solves ``x* = F(x*, data)`` (``F``: estimator, then fit).  A change of the data
    that moves one fit by ``d`` moves the fixed point by ``(I - A)^-1 d``, ``A = dF/dx``: along a
    direction the iteration contracts slowly (``A`` near 1) the estimator and the fit trade the lever arms
    against the trajectory, and the fixed point is that much less certain than one fit says.  ``A`` is
    estimated from the iterates' secants (``F(x_k) - F(x_0)`` against ``x_k - x_0``, least squares), so it
    is known on the directions the iteration moved along and taken as 0 elsewhere.  Returns the largest
    factor by which a standard error grew (>= 1)."""
    k = len(m.units)
    n = 3 * (k + len(m.joints))
    C = np.zeros((n, n))
    for u in m.units:
        if u.name in pos:
            C[3 * u.index:3 * u.index + 3, 3 * u.index:3 * u.index + 3] = pos[u.name][1]
    jcov = {}
    for i, j in enumerate(m.joints):
        r = rep.get(j.name, {})
        if r.get("origin_sd_m") is not None:
            jcov[j.name] = np.diag(np.square(r["origin_sd_m"]))
            C[3 * (k + i):3 * (k + i) + 3, 3 * (k + i):3 * (k + i) + 3] = jcov[j.name]
    A = np.zeros((n, n))
    if len(hx) > 1:
        dX = (hx[1:] - hx[0]).T
        dF = (hf[1:] - hf[0]).T
        U, s, Vt = np.linalg.svd(dX, full_matrices=False)
        keep = s > 1e-3 * s[0] if len(s) and s[0] > 0 else np.zeros(len(s), bool)
        if keep.any():
            A = dF @ (Vt[keep].T / s[keep]) @ U[:, keep].T
    try:
        Minv = np.linalg.inv(np.eye(n) - A)
    except np.linalg.LinAlgError:
        Minv = np.full((n, n), np.inf)
    cov = Minv @ C @ Minv.T
    amp = 1.0
    for u in m.units:
        if u.name in pos:
            sl = slice(3 * u.index, 3 * u.index + 3)
            c = 0.5 * (cov[sl, sl] + cov[sl, sl].T)
            amp = max(amp, float(np.nanmax(np.sqrt(np.diag(c)) / np.sqrt(np.maximum(np.diag(C[sl, sl]), 1e-30)))))
            pos[u.name] = (pos[u.name][0], c)
    for i, j in enumerate(m.joints):
        if j.name in jcov:
            sl = slice(3 * (k + i), 3 * (k + i) + 3)
            rep[j.name]["origin_sd_m"] = np.sqrt(np.maximum(np.diag(cov[sl, sl]), 0)).tolist()
            rep[j.name]["origin_sd_fit_m"] = np.sqrt(np.diag(jcov[j.name])).tolist()
    return amp


def _refine_parameters(model: BodyModel):
    """The accelerometer-only refinement's parameters: indices into :func:`_geometry_vector` (every unit
    position, every non-root joint origin; a fixed root's origin moves no reading) and an orthonormal basis
    ``Q`` (P, P - H) of the directions that move the readings: each hinge's axis is taken out (its centre
    and the units and joint origins of its segment moved together along it change no reading)."""
    k = len(model.units)
    idx = list(range(3 * k))
    for i, j in enumerate(model.joints):
        if j.parent != WORLD:
            idx.extend(range(3 * (k + i), 3 * (k + i) + 3))
    where = {g: n for n, g in enumerate(idx)}
    nulls = []
    for i, j in enumerate(model.joints):
        if j.ndof != 1:
            continue
        a = j.axis_vectors[0]                                  # parent frame
        a_s = np.asarray(j.frame_rotation).T @ a               # segment frame
        v = np.zeros(len(idx))
        if j.parent != WORLD:
            v[[where[3 * (k + i) + c] for c in range(3)]] = a
        for u in model.units_on(j.segment):
            v[[where[3 * u.index + c] for c in range(3)]] = -a_s
        for i2, j2 in enumerate(model.joints):
            if j2.parent == j.segment:
                v[[where[3 * (k + i2) + c] for c in range(3)]] = -a_s
        nulls.append(v / np.linalg.norm(v))
    if nulls:
        N = np.linalg.qr(np.array(nulls).T)[0]
        U = np.linalg.svd(np.eye(len(idx)) - N @ N.T)[0]
        Q = U[:, :len(idx) - N.shape[1]]
    else:
        Q = np.eye(len(idx))
    return np.array(idx), Q


REFINE_EDGE_S = 1.0
"""Seconds left out at the start of the recording by the accelerometer-only refinement: the filter's
start-up bank has no one-step predictions, and its first second is still settling from the start-up
prior.  On a recording shorter than 4 s, a quarter of it."""

REFINE_HANDOVER_M = 1e-3
"""With the refinement on, the fixed-point iteration hands over once no coordinate changes by more than
this (metres), or after ``REFINE_MAX_FIXED_POINT`` iterations: it only supplies the starting point."""

REFINE_MAX_FIXED_POINT = 4
"""Iterations of the fixed-point stage at most, with the refinement on.  Its iterates do not converge to
the truth (they settle 4-15 mm off on the simulated arm), so more of them only cost time: from 3-4 cm off
the refinement reaches the same point after 4 as after 12 (within 0.6 mm, under half a standard
error; seeds 1-5, 20 and 60 s; measured with the earlier smoothed-residual refinement)."""

REFINE_STOP_CHI2 = 0.1
"""The refinement stops when its next step would lower the residuals' sum of squares by less than this
many residual variances, each inflated by the residuals' integrated autocorrelation time as in the
covariance (the step then lies within ``sqrt(0.1)``, a third, of a standard error)."""

REFINE_STALL_CHI2 = 1.0
"""Where no step along the Gauss-Newton direction lowers the sum of squares (the line search down to a
sixteenth), the refinement counts as converged if that direction's predicted step is within this many
squared standard errors (one standard error), else it stops unconverged."""

REFINE_MAX_INNOVATION_VARIANCE = 4.0
"""The refinement's answer is refused when the filter's whitened innovations have a variance above this
at the end (1 where the filter's model describes the readings; 0.7-0.8 on the simulated arm): beyond it
the filter does not track the chain with that geometry (a lost lock, a start too far off, a model or
units that do not match), and the covariance of the fit, whose variance it scales, describes a misfit,
not the geometry's uncertainty (simulated chain3, seed 3: 0.2-0.4 m off with standard errors of 0.03 mm
at a variance of several hundred)."""

REFINE_STEP_M = 1e-3
"""Finite-difference step (metres) of the accelerometer-only refinement's Jacobian."""


def _innovation_neg2_loglik(r: np.ndarray, weights) -> float:
    """-2 log-likelihood (less a constant) of the filter's readings: the whitened innovations' sum of
    squares plus ``sum log det S_t`` over the frames used (``weights``: the inverse Cholesky factors of
    ``S_t`` and the frames, as ``residuals`` returns them)."""
    L_inv, use = weights
    diag = np.diagonal(L_inv[use], axis1=1, axis2=2)
    return float(r @ r) - 2.0 * float(np.sum(np.log(diag)))


def _refinement_start(x_model: np.ndarray, x_fp: np.ndarray, residuals) -> tuple[np.ndarray, str, dict, float]:
    """Where the refinement starts: the fixed point, unless the model's own geometry gives the readings a
    higher likelihood under the filter (the fixed point can run away from a good start: it is not the
    minimum of anything the readings say).  Returns ``(x, "fixed point" or "the model's geometry",
    {"model": -2 log L, "fixed point": -2 log L}, the whitened innovations' variance at x)``; two filter
    runs."""
    nll, var = {}, {}
    for name, xv in (("model", x_model), ("fixed point", x_fp)):
        r, _, w = residuals(xv)
        nll[name] = _innovation_neg2_loglik(r, w)
        var[name] = float(r @ r) / max(len(r), 1)
    if np.isfinite(nll["model"]) and not nll["model"] >= nll["fixed point"]:
        return x_model.copy(), "the model's geometry", nll, var["model"]
    return x_fp, "fixed point", nll, var["fixed point"]


REFINE_TEMPER_STAGES = 6
"""At most this many tempered refinements before the final one (:func:`_tempered_start`)."""


def _tempered_start(model: BodyModel, x: np.ndarray, residuals, s2: float, progress=None):
    """Where the filter does not track the chain from the refinement's start (whitened-innovation variance
    ``s2`` above ``REFINE_MAX_INNOVATION_VARIANCE`` with its own noise model), refine first with the filter's
    measurement noise widened to match the misfit, then narrowed stage by stage (annealing): the first
    scale ``c`` is where the whitened innovations have variance about 1 (``c <- c v(c)`` from ``s2``, at
    most 4 filter runs); each stage is 3 Gauss-Newton steps at ``c``, and the next stage's scale is ``c``
    times the variance those steps left (what the misfit now needs; at most ten times smaller than
    ``c``), until it reaches 1 (at most ``REFINE_TEMPER_STAGES`` stages); a stage whose next scale would
    be above half its own ends the tempering (the misfit does not come from the geometry).  A wider noise
    lets the filter follow the chain despite the geometry's error, so that its innovations vary smoothly
    with the geometry (with its own noise it loses the chain on a third of the frames of a simulated
    chain3 started 3 cm off); each stage starts the next one nearer, and the untempered refinement that
    follows polishes.  ``residuals(x, weights, noise_scale=c)`` runs the filter with its measurement noise
    times ``c``; ``progress(k, change_m)`` is called after each Gauss-Newton step.  Returns ``(x,
    stages)``: the last point, and one dict per stage (``noise_scale``, ``variance_after`` at that noise)."""
    stages = []
    if s2 <= REFINE_MAX_INNOVATION_VARIANCE:
        return x, stages

    def variance(scale):
        r = residuals(x, noise_scale=scale)[0]
        return float(r @ r) / max(len(r), 1)

    scale = s2
    for _ in range(4):                             # the noise at which the innovations have variance ~1
        v = variance(scale)
        if 0.7 < v < 1.4:
            break
        scale = max(scale * v, 1.0)
    while scale > 1.0 and len(stages) < REFINE_TEMPER_STAGES:
        try:
            x, _, info = _refine_on_innovations(
                model, x, functools.partial(residuals, noise_scale=scale), max_steps=3, progress=progress)
        except (np.linalg.LinAlgError, ValueError):
            break
        stages.append({"noise_scale": scale, "variance_after": info["innovation_variance"]})
        # the misfit left says how far the noise can come down; at most tenfold per stage (faster, the
        # filter lost the chain again on simulated chain3 seed 1: 105 -> 3.8 gave a variance of 15)
        nxt = max(scale * info["innovation_variance"], scale / 10.0, 1.0)
        if nxt > 0.5 * scale:
            break                    # the misfit stays: it is not the geometry's (RepoIMU: x64, then x46, x46, ...)
        scale = nxt
    return x, stages


def _refine_on_innovations(model: BodyModel, x: np.ndarray, residuals, *, max_steps: int = 4, tol_m: float = 5e-5,
                    progress=None):
    """Gauss-Newton on the whitened innovations ``r(x)`` of the model-based filter run with geometry ``x``
    (``residuals(x, weights)`` returns ``(r, blocks, weights)``; the whitening ``weights``, the inverse
    Cholesky factors of the innovations' covariances, are computed at the current point and held fixed
    for its Jacobian and line search, then recomputed at the next point), over the directions that move the
    readings (:func:`_refine_parameters`).  Holding them fixed is consistent: the terms of the exact
    likelihood's gradient that come from the covariances' own dependence on ``x`` cancel in expectation.
    The Jacobian is taken by forward differences (``REFINE_STEP_M``) at every step (a step is halved
    while the sum of squares grows, down to a sixteenth; at most ``max_steps``), until no coordinate moves
    more than ``tol_m`` or the next step would lower the sum of squares by less than ``REFINE_STOP_CHI2``
    (effective) residual variances.
    Returns ``(x, cov (n, n) over the whole geometry vector, info)``; ``cov`` is
    ``s^2 Q (J^T J)^-1 Q^T`` with ``s^2`` the whitened residuals' variance (at least 1, the filter's own
    noise model) times their integrated autocorrelation time (:func:`_eff_factor_iat`; about 1 for
    innovations), zero off the parameters and along the hinges' axes.  ``info["innovation_variance"]``: ``s^2`` without the autocorrelation factor
    (1 where the filter's model describes the readings)."""
    idx, Q = _refine_parameters(model)
    r, blocks, W = residuals(x)
    cost = float(r @ r)
    steps, evals, converged, stalled = [], 1, False, False

    central = False

    def jacobian(x, r, W):
        J = np.empty((len(r), Q.shape[1]))
        for c in range(Q.shape[1]):
            xp = x.copy()
            xp[idx] += REFINE_STEP_M * Q[:, c]
            if central:
                xm = x.copy()
                xm[idx] -= REFINE_STEP_M * Q[:, c]
                J[:, c] = (residuals(xp, W)[0] - residuals(xm, W)[0]) / (2 * REFINE_STEP_M)
            else:
                J[:, c] = (residuals(xp, W)[0] - r) / REFINE_STEP_M
        return J

    J = jacobian(x, r, W)
    evals += Q.shape[1]
    for _ in range(max_steps):
        d = -np.linalg.lstsq(J, r, rcond=None)[0]
        s2_now = cost / max(len(r) - Q.shape[1], 1) * _eff_factor_iat(r, blocks)
        if float(np.sum((J @ d) ** 2)) <= REFINE_STOP_CHI2 * s2_now:
            converged = True                 # |J d|^2 / s2 is the step's squared length in standard errors
            break                            # (the covariance below): within a third of a standard error
        lam = 1.0
        while True:
            xn = x.copy()
            xn[idx] += lam * (Q @ d)
            rn = residuals(xn, W)[0]
            evals += 1
            cn = float(rn @ rn)
            if cn <= cost or lam < 0.1:
                break
            lam *= 0.5
        if cn > cost:
            # no step along d lowers the sum.  First time: the forward-difference Jacobian may be what is
            # off (the filter is re-run at every geometry, and is not linear over 1 mm): take it again by
            # central differences from here on and try once more.  Then: the objective's own roughness is
            # reached; where the predicted step lies within REFINE_STALL_CHI2 (one) standard error, that
            # is as near as the readings say: converged
            if not central:
                central = True
                J = jacobian(x, r, W)
                evals += 2 * Q.shape[1]
                continue
            converged = float(np.sum((J @ d) ** 2)) <= REFINE_STALL_CHI2 * s2_now
            stalled = True
            break
        step = float(np.max(np.abs(lam * (Q @ d))))
        x = xn
        r, blocks, W = residuals(x)          # the whitening at the new point
        cost = float(r @ r)
        evals += 1
        steps.append(step)
        if progress is not None:
            progress(len(steps), step)
        if step <= tol_m:
            converged = True
        J = jacobian(x, r, W)                # for the next step, or the covariance at this point
        evals += Q.shape[1]
        if converged:
            break
    m, p = len(r), Q.shape[1]
    s2_white = cost / max(m - p, 1)
    # never below the filter's own noise model: a variance under 1 says its prior (the white-jerk part of
    # S) is wide, not that the readings are less noisy, and scaling by it shrank the standard errors
    # below the errors (simulated chain3: variance 0.44, |err|/sd up to 3.1; with the floor 2.1)
    s2 = max(s2_white, 1.0) * _eff_factor_iat(r, blocks)
    sv, Vt = np.linalg.svd(J, full_matrices=False)[1:]
    cov = np.zeros((len(x), len(x)))
    if len(sv) and sv[-1] > sv[0] * 1e-8:
        cov[np.ix_(idx, idx)] = Q @ ((Vt.T / sv ** 2) @ Vt) @ Q.T * s2
    else:                                    # a direction the readings do not see: no standard error
        cov[np.ix_(idx, idx)] = np.inf
    return x, cov, {"steps_m": steps, "evaluations": evals, "converged": converged,
                    "innovation_variance": float(s2_white), "line_search_stalled": stalled,
                    "central_differences": central}


def calibrate_geometry_accel(model: BodyModel, recording: Recording, *, max_iter: int = 40, tol_m: float = 2e-4,
                             max_sd_m: float = ACCEL_MAX_SD_M, anderson: int = 5,
                             estimator_options: dict | None = None, progress=None, refine: bool = True,
                             refine_steps: int = 8) -> CalibrationResult:
    """Joint centres and unit lever arms from accelerometers alone (no gyroscope), in two stages.

    1. The start.  Each iteration: the model-based estimator (:class:`accmocap.estimate.ModelBasedMethod`,
       forward filter and Rauch-Tung-Striebel smoother) gives the chain's angles, rates and accelerations
       with the current geometry; the Newton-Euler recursion turns them into each unit's angular rate and
       acceleration in its own frame; the norm-equality fit of the gyroscope path gives the new geometry.
       Anderson mixing (depth ``anderson``; 0: plain iteration) from the model's nominal geometry.  With
       ``refine`` it hands over once no unit position or joint origin changes by more than
       ``REFINE_HANDOVER_M`` (1 mm) or after ``REFINE_MAX_FIXED_POINT`` (4) iterations; without, it runs
       until ``tol_m`` (metres) or ``max_iter`` iterations (then :class:`CalibrationError`).
    2. ``refine`` (default): :func:`_refine_on_innovations`, Gauss-Newton (at most ``refine_steps`` steps) on the
       forward filter's innovations (the readings, g, minus the readings predicted from each frame's
       one-step state prediction, :meth:`ModelBasedMethod.predictions`), whitened by their covariance
       ``H P_pred H^T + R``, the filter re-run at every geometry; the first ``REFINE_EDGE_S`` seconds left
       out.  The fixed point of stage 1 is not the minimum of anything the readings say and lies up to
       15 mm from the truth on the simulated arm, where the refinement is within about 3 mm
       (``docs/calibration.md``).  Its standard errors are the Gauss-Newton covariance of the whitened
       innovations (their variance, about 1 where the filter's model fits, times their integrated
       autocorrelation time, about 1 for innovations); the fixed point's are kept in the report
       (``origin_sd_fixed_point_m``, ``refinement.fixed_point_units``).

    Without ``refine``, the standard errors are the norm-equality fit's, with the residual variance
    inflated by the integrated autocorrelation time of the residuals (:func:`_eff_factor_iat`) and carried
    through the fixed point (:func:`_fixed_point_inflation`).  "Where the motion allows it": when
    any observable component's standard error exceeds ``max_sd_m`` (metres), at the first iteration or at
    the end, :class:`CalibrationError` says the motion does not excite the lever arms and names the fix;
    so does a refinement that does not converge.  ``estimator_options``: options of the model-based
    estimator (e.g. ``noise_cov_g2``).  ``progress``: called as ``progress(iteration, largest_change_m)``
    after each iteration of stage 1 and each Gauss-Newton step of the tempering and of the refinement
    (numbered on from stage 1's).
    """
    from ..estimate.model_method import ModelBasedMethod       # same layer (calibrate, estimate)
    if any(j.free for j in model.joints):
        raise CalibrationError(f"geometry from accelerometers alone: model '{model.name}' has a free root "
                               "(its translation is unknown without gyroscopes and a position reference); use "
                               "a recording with gyroscope columns, or a model whose root is fixed")
    f_mps2 = recording.f_g * G0_MPS2
    valid = np.isfinite(recording.f_g).all(axis=2)
    f_in = np.where(valid[..., None], recording.f_g, 0.0)
    has = np.ones(len(model.units), bool)
    # the estimator as a fixed smoother: no innovation-driven inflation, noise adaptation or closed-form
    # monitor, so that its output is a smooth function of the geometry (the fixed point iteration needs it)
    opts = dict(ESTIMATOR_DEFAULTS, **(estimator_options or {}))

    def F(m: BodyModel):
        import warnings as _w
        with _w.catch_warnings():
            _w.simplefilter("ignore")
            (q, qd, qdd), _ = ModelBasedMethod(m, **opts).smooth_states(recording.time_s, f_in, valid)
        sk = sensor_model(m, q, qd, qdd)
        pos, rep = _fit_lever_arms(m, f_mps2, sk.omega_unit_radps, sk.alpha_unit_radps2, has, 0.0,
                                   eff_factor=_eff_factor_iat, model_nulls=True)
        if not pos:
            raise CalibrationError(f"geometry from accelerometers alone: no joint could be estimated: {rep}")
        return pos, rep

    def to_vector(m, pos, rep):
        x = _geometry_vector(m).copy()
        k = len(m.units)
        for u in m.units:
            if u.name in pos:
                x[3 * u.index:3 * u.index + 3] = pos[u.name][0]
        for i, j in enumerate(m.joints):
            r = rep.get(j.name, {})
            if r.get("origin_sd_m") is not None:
                x[3 * (k + i):3 * (k + i) + 3] = r["origin_m"]
        return x

    def worst_sd(pos, rep):
        """(largest sd, where) over unit positions and joint centres."""
        worst = (0.0, "")
        for name, (_, c) in pos.items():
            sd = float(np.sqrt(np.max(np.diag(c))))
            worst = max(worst, (sd, f"unit {name}"))
        for jn, r in rep.items():
            if r.get("origin_sd_m") is not None:
                worst = max(worst, (float(np.max(r["origin_sd_m"])), f"joint {jn}"))
        return worst

    def refuse_if_weak(pos, rep, when):
        sd, where = worst_sd(pos, rep)
        if not np.isfinite(sd) or sd > max_sd_m:
            size = f"{1e3 * sd:.3g} mm" if np.isfinite(sd) and sd < 1.0 else "above 1 m"
            raise CalibrationError(
                f"geometry from accelerometers alone: the motion does not excite the lever arms enough "
                f"({when}, standard error {size} on {where}, above max_sd_m={1e3 * max_sd_m:g} mm); "
                "record faster motion (every joint turning, about 1 rad/s or more), or add gyroscopes")

    m = model
    x = _geometry_vector(m)
    pos, rep = F(m)
    refuse_if_weak(pos, rep, "first iteration")
    xs, gs, steps = [], [], []
    hist_x, hist_f = [], []
    converged = False
    it = 1
    while True:
        fx = to_vector(m, pos, rep)
        hist_x.append(x)
        hist_f.append(fx)
        g = fx - x
        steps.append(float(np.max(np.abs(g))))
        if progress is not None:
            progress(it, steps[-1])
        if steps[-1] <= (max(tol_m, REFINE_HANDOVER_M) if refine else tol_m):
            converged = True
            break
        if it >= (min(max_iter, REFINE_MAX_FIXED_POINT) if refine else max_iter):
            break
        xs.append(x)
        gs.append(g)
        xs, gs = xs[-(anderson + 1):], gs[-(anderson + 1):]
        x_new = fx
        if anderson and len(gs) > 1:
            dG = np.stack([gs[i + 1] - gs[i] for i in range(len(gs) - 1)], axis=1)
            dX = np.stack([xs[i + 1] - xs[i] for i in range(len(xs) - 1)], axis=1)
            gamma = np.linalg.lstsq(dG, g, rcond=None)[0]
            x_new = x + g - (dX + dG) @ gamma
            if not np.all(np.isfinite(x_new)) or np.max(np.abs(x_new - fx)) > ANDERSON_MAX_JUMP_M:
                x_new = fx                        # an extrapolation far off the plain step: take the plain step
        x = x_new
        m = _with_geometry(model, x)
        pos, rep = F(m)
        it += 1
    if not converged and not refine:
        raise CalibrationError(
            f"geometry from accelerometers alone did not converge in max_iter={max_iter} iterations (last change "
            f"{1e3 * steps[-1]:.3g} mm, tol_m={1e3 * tol_m:g} mm): the motion does not pin the lever arms down; "
            "record faster motion (every joint turning), or add gyroscopes")
    amp = _fixed_point_inflation(m, pos, rep, np.array(hist_x), np.array(hist_f))
    extra = {"iterations": it, "changes_m": steps, "sd_inflation_max": amp}
    method = "Seel 2012 norm equality, rates from the model-based estimator (accelerometers only)"
    if refine:
        rows = valid.all(axis=1)
        edge = min(int(round(REFINE_EDGE_S * recording.rate_hz)), len(rows) // 4)   # a quarter at most
        rows[:edge] = False

        R_own = ModelBasedMethod(model, **opts).R_unit            # the filter's own noise, (K, 3, 3) g^2

        def residuals(xg, weights=None, noise_scale=1.0):
            """The filter's innovations with geometry ``xg``, whitened by ``weights``: the inverse Cholesky
            factors (N, 3K, 3K) of their covariances ``S = H P_pred H^T + R`` and the frames used (N,) (both
            computed here at ``xg`` when None, and held fixed for the Jacobian; a frame used there without a
            prediction here, at a restart, counts zero).  ``noise_scale``: the filter run with its
            measurement noise times this (the tempering, :func:`_tempered_start`)."""
            mg = _with_geometry(model, xg)
            run_opts = opts if noise_scale == 1.0 else dict(
                opts, noise_cov_g2={u: noise_scale * R_own[i] for i, u in enumerate(model.unit_names)})
            meth = ModelBasedMethod(mg, **run_opts)
            if meth.n != 3 * mg.ndof:
                raise CalibrationError("the accelerometer-only geometry takes the estimator's angle states only; "
                                       "leave out estimator options that add states (moving_root, estimate_bias)")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                xp, Pp, has = meth.predictions(recording.time_s, f_in, valid)
            d, N = mg.ndof, len(xp)
            h0 = sensor_model(mg, xp[:, :d], xp[:, d:2 * d], xp[:, 2 * d:]).f_unit_g.reshape(N, -1)
            e = recording.f_g.reshape(N, -1) - h0                                   # g, (N, 3K)
            e[~has] = 0.0
            if weights is None:
                use = rows & has
                H = np.empty((N, h0.shape[1], 3 * d))
                for c in range(3 * d):                     # d h / d state, forward differences per frame
                    xq = xp.copy()
                    xq[:, c] += 1e-6
                    H[:, :, c] = (sensor_model(mg, xq[:, :d], xq[:, d:2 * d], xq[:, 2 * d:]).f_unit_g.reshape(N, -1)
                                  - h0) / 1e-6
                R = np.zeros((h0.shape[1], h0.shape[1]))
                for kk in range(len(mg.units)):
                    R[3 * kk:3 * kk + 3, 3 * kk:3 * kk + 3] = meth.R_unit[kk]
                S = np.einsum("nij,njk,nlk->nil", H, Pp, H) + R
                S[~use] = np.eye(h0.shape[1])
                weights = (np.linalg.inv(np.linalg.cholesky(S)), use)
            L_inv, use = weights
            w = np.einsum("nij,nj->ni", L_inv[use], e[use])                          # whitened, (n, 3K)
            return w.T.reshape(-1), w.shape[1], weights

        x_fp = to_vector(m, pos, rep)
        fp_units = {name: {"position_m": t[0].tolist(), "sd_m": np.sqrt(np.maximum(np.diag(t[1]), 0)).tolist()}
                    for name, t in pos.items()}
        x_start, start, nll, s2_start = _refinement_start(_geometry_vector(model), x_fp, residuals)
        numbers = itertools.count(it + 1)   # every tempering and refinement step, numbered on from stage 1's

        def step_progress(_k, change_m):
            n = next(numbers)
            if progress is not None:
                progress(n, change_m)
        x_start, temper = _tempered_start(model, x_start, residuals, s2_start, progress=step_progress)
        xr, cov, info = _refine_on_innovations(model, x_start, residuals, max_steps=refine_steps,
                                               progress=step_progress)
        info["tempering"] = temper
        if info["innovation_variance"] > REFINE_MAX_INNOVATION_VARIANCE:
            raise CalibrationError(
                f"geometry from accelerometers alone: the model-based filter does not track the chain with the "
                f"estimated geometry (its whitened innovations have variance {info['innovation_variance']:.3g}, 1 "
                f"expected, above {REFINE_MAX_INNOVATION_VARIANCE:g}; after {it} fixed-point iterations and "
                f"{len(info['steps_m'])} refinement steps from {start}): start from a model nearer the body, "
                "calibrate the units first, record faster motion (every joint turning), or add gyroscopes")
        if not info["converged"]:
            last = f"{1e3 * info['steps_m'][-1]:.3g} mm" if info["steps_m"] else "no step lowered the residuals"
            raise CalibrationError(
                f"geometry from accelerometers alone did not converge (refinement: {len(info['steps_m'])} of "
                f"refine_steps={refine_steps} steps, last {last}, after {it} fixed-point iterations): the motion "
                "does not pin the lever arms down; record faster motion (every joint turning), or add gyroscopes")
        k = len(model.units)
        for u in model.units:
            if u.name in pos:
                sl = slice(3 * u.index, 3 * u.index + 3)
                pos[u.name] = (xr[sl], cov[sl, sl])
        for i, j in enumerate(model.joints):
            r_j = rep.get(j.name, {})
            if r_j.get("origin_sd_m") is not None:
                sl = slice(3 * (k + i), 3 * (k + i) + 3)
                r_j["origin_fixed_point_m"] = r_j["origin_m"]
                r_j["origin_sd_fixed_point_m"] = r_j["origin_sd_m"]
                r_j["origin_m"] = xr[sl].tolist()
                r_j["origin_sd_m"] = np.sqrt(np.maximum(np.diag(cov[sl, sl]), 0)).tolist()
        extra["refinement"] = dict(info, fixed_point_m=x_fp.tolist(), fixed_point_units=fp_units, start=start,
                                   start_neg2_loglik=nll)
        method += ", refined on the filter's whitened innovations (prediction error)"
    refuse_if_weak(pos, rep, "at convergence")
    return _result(pos, rep, recording.rate_hz, method, PATH_ACCEL, extra=extra)


def split_half_agreement(model: BodyModel, recording: Recording, **options) -> list[dict]:
    """Geometry from the first and the second half of ``recording``: per unit position and joint
    origin, the two estimates, their difference and ``z = |diff| / se`` per component.

    ``se`` is the standard error of the difference.  On the gyroscope path the two halves share the
    units, so their intrinsic errors are the same in both: the difference's covariance is
    ``C_noise,1 + C_noise,2 + (D_1 - D_2) Sigma (D_1 - D_2)^T`` (``D``: each half's sensitivity to the
    intrinsic errors, ``Sigma`` the priors'), not the sum of the two total covariances (which would count
    a common error as two independent ones); ``se_indep_m`` is that naive ``sqrt(se1^2 + se2^2)``.  On
    the accelerometer-only path ``se`` is ``sqrt(se1^2 + se2^2)``.  For a hinge, the component along its
    axis (not observable) is left out (``z`` NaN there; for a hinge about a coordinate axis of its
    segment, as in the shipped models).  A joint either half does not estimate is left out.
    ``options``: :func:`calibrate_geometry`'s."""
    n = len(recording)
    h = n // 2
    (a, pa_), (b, pb_) = (_calibrate_geometry(model, recording.slice(s, e), **options) for s, e in ((0, h), (h, n)))
    pri = options.get("priors")
    sd_prior = np.tile((IntrinsicPriors() if pri is None else pri).sd_vector(), len(model.units))
    rows = []

    def axial_mask(joint, segment_frame=False):
        if joint.ndof == 1:          # a hinge (also on a fixed base: its whole axis is still)
            ax = joint.axis_vectors[0]             # parent frame; in the segment's: F^T a
            if segment_frame:
                ax = np.asarray(joint.frame_rotation).T @ ax
            return np.abs(ax) > 0.9        # a hinge about a coordinate axis: that component
        return np.zeros(3, bool)

    def diff_se(key, se1, se2):
        naive = np.hypot(se1, se2)
        if key not in pa_ or key not in pb_:
            return naive, naive
        (c1, d1), (c2, d2) = pa_[key], pb_[key]
        dd = d1 - d2
        c = c1 + c2 + (dd * sd_prior ** 2) @ dd.T
        return np.sqrt(np.maximum(np.diag(c), 0)), naive

    for u in model.units:
        if u.name not in a.units or u.name not in b.units:
            continue
        pa, pb = a.units[u.name].position_m, b.units[u.name].position_m
        se, naive = diff_se(f"unit {u.name}", a.units[u.name].std_errors["position_m"],
                            b.units[u.name].std_errors["position_m"])
        z = np.abs(pa - pb) / np.maximum(se, 1e-12)
        z[axial_mask(model.joint_of_segment(u.segment), segment_frame=True)] = np.nan
        rows.append({"what": f"unit {u.name}", "half1_m": pa.tolist(), "half2_m": pb.tolist(), "se_m": se.tolist(),
                     "se_indep_m": naive.tolist(), "z": z.tolist()})
    for j in model.joints:
        ra, rb = a.report["joints"][j.name], b.report["joints"][j.name]
        if "skipped" in ra or "skipped" in rb or ra.get("origin_sd_m") is None or rb.get("origin_sd_m") is None:
            continue
        se, naive = diff_se(f"joint {j.name}", ra["origin_sd_m"], rb["origin_sd_m"])
        z = np.abs(np.subtract(ra["origin_m"], rb["origin_m"])) / np.maximum(se, 1e-12)
        z[axial_mask(j)] = np.nan
        rows.append({"what": f"joint {j.name}", "half1_m": ra["origin_m"], "half2_m": rb["origin_m"],
                     "se_m": se.tolist(), "se_indep_m": naive.tolist(), "z": z.tolist()})
    return rows
