"""Reference-pose calibration (seed section IV): static poses of known orientation.

A fixture (e.g. the ``link2dof`` preset standing for the seed's PUMA robot) holds the units in
poses whose joint angles are known (an angles CSV, ``truth.csv`` format).  In each static pose ``p``
the ideal reading of a unit is ``u_p = R_world_unit(q_p)^T up`` (forward kinematics), and its mean
reading ``r_p`` gives three equations of the unit model:

* ``full``: ``r_p = K u_p + b`` -- linear, 12 unknowns (per axis ``i``: ``r_p,i = K_i . u_p + b_i``,
  4 unknowns), solved by weighted linear least squares; needs >= 4 poses whose ``u_p`` are not
  coplanar-with-the-origin-shifted (the 4-column design matrix ``[u_p^T 1]`` of full rank).
* ``psi``: ``r_p = Psi_s^T u_p`` -- the seed's six misalignment angles (eq. 21-25), no scale, no bias;
  nonlinear least squares (``scipy.optimize.least_squares``).

Standard errors come from the reading noise measured inside the static stretches (the variance of a
pose mean is ``sigma^2 / n``), inflated by the reduced chi-square when the residuals are larger than
that noise explains.  The condition number of the (column-normalised) design matrix is reported; a
large one (poses too alike) raises an :class:`accmocap.errors.ObservabilityWarning`.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from ..errors import CalibrationError, ObservabilityWarning, warn
from ..io.tables import AnglesTable, Recording
from ..kinematics.forward import unit_world_poses
from ..model.body import BodyModel
from ..simulate.errors import psi_from_angles
from ..io.calibration import CalibrationResult, utc_now
from .static import find_static_stretches
from ..model.unit_calibration import UnitCalibration, axis_directions

__all__ = ["calibrate_reference_poses", "reference_stretches", "ideal_static_readings", "ILL_CONDITIONED"]

ILL_CONDITIONED = 30.0
"""Condition number of the column-normalised design matrix above which a warning is issued."""


def ideal_static_readings(model: BodyModel, q_rad: np.ndarray) -> np.ndarray:
    """(P, K, 3) what each unit reads at rest in poses ``q_rad`` (P, ndof): ``R_world_unit^T up``, g."""
    R, _ = unit_world_poses(model, np.atleast_2d(q_rad))
    return np.einsum("pkji,j->pki", R, model.up_world)


def reference_stretches(model: BodyModel, recording: Recording, reference: AnglesTable, *,
                        window_s: float = 0.5, min_s: float = 1.0, tol_g: float | None = None,
                        pose_tol_deg: float = 0.01):
    """Static stretches of ``recording`` in which the reference angles are constant.

    The reference angles are interpolated (linearly) at the recording's times; a stretch never spans
    a change of the reference pose.  Returns ``(stretches, q_rad (P, ndof))``.
    """
    idx = [reference.dof_names.index(n) if n in reference.dof_names else -1 for n in model.dof_names]
    if -1 in idx:
        missing = [n for n, i in zip(model.dof_names, idx) if i < 0]
        raise CalibrationError(f"reference angles lack DOF column(s) {', '.join(missing)} of model "
                               f"'{model.name}'; give the fixture's angles in the truth.csv format")
    t = recording.time_s
    if t[0] < reference.time_s[0] - 1e-9 or t[-1] > reference.time_s[-1] + 1e-9:
        warn(f"the reference angles cover {reference.time_s[0]:g}..{reference.time_s[-1]:g} s but the recording "
             f"{t[0]:g}..{t[-1]:g} s; outside, the first/last reference pose is assumed", ObservabilityWarning)
    from ..report.metrics import resample_truth
    from ..io.tables import AnglesTable
    q = resample_truth(AnglesTable(t, np.zeros((len(t), model.ndof)), model.dof_names),
                       AnglesTable(reference.time_s, reference.q_rad[:, idx], model.dof_names))
    gap = ~np.isfinite(q).all(axis=1)       # a reference with gaps (NaN): those samples are left out, counted
    if gap.any():
        warn(f"the reference angles are NaN at {int(gap.sum())} of {len(t)} recording samples; those samples are "
             "left out of the calibration", ObservabilityWarning)
    with np.errstate(invalid="ignore"):
        moved = np.r_[False, np.abs(np.diff(q, axis=0)).max(axis=1) > np.radians(pose_tol_deg)]
    # each gap sample (and the sample after it) starts a new label: a stretch never contains a gap sample
    moved |= gap | np.r_[False, gap[:-1]]
    labels = np.cumsum(moved)
    st = find_static_stretches(recording.f_g, recording.rate_hz, window_s=window_s, min_s=min_s, tol_g=tol_g,
                               split=labels)
    q_p = np.array([q[s.start:s.stop].mean(axis=0) for s in st]).reshape(len(st), model.ndof)
    return st, q_p


def _fit_full(u, r, n, sigma):
    """Per axis weighted LS ``r_i = K_i u + b_i``; returns K, b, cov (3, 4, 4), residuals, chi2, cond."""
    P = len(u)
    A = np.column_stack([u, np.ones(P)])
    w = np.sqrt(n)[:, None]
    scale = np.linalg.norm(A * w, axis=0)
    cond = float(np.linalg.cond((A * w) / scale)) if P >= 4 else np.inf
    K = np.empty((3, 3))
    b = np.empty(3)
    cov = np.empty((3, 4, 4))
    chi2 = np.empty(3)
    res = np.empty((P, 3))
    AtWA_inv = np.linalg.pinv((A * n[:, None]).T @ A)
    for i in range(3):
        theta, *_ = np.linalg.lstsq(A * w, r[:, i] * w[:, 0], rcond=None)
        K[i], b[i] = theta[:3], theta[3]
        res[:, i] = r[:, i] - A @ theta
        dof = P - 4
        chi2[i] = float(np.sum(n * res[:, i] ** 2) / sigma[i] ** 2 / dof) if dof > 0 else np.nan
        inflate = max(1.0, chi2[i]) if np.isfinite(chi2[i]) else 1.0
        cov[i] = sigma[i] ** 2 * inflate * AtWA_inv
    return K, b, cov, res, chi2, cond


def _fit_psi(u, r, n, sigma):
    """The seed's model ``r = Psi_s^T u``: six angles by nonlinear least squares."""
    w = np.sqrt(n)[:, None] / sigma[None, :]

    def resid(x):
        return ((u @ psi_from_angles(x) - r) * w).ravel()

    sol = least_squares(resid, np.zeros(6), method="lm" if 3 * len(u) >= 6 else "trf")
    J = sol.jac
    s = np.linalg.svd(J, compute_uv=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else np.inf
    dof = 3 * len(u) - 6
    chi2 = float(np.sum(sol.fun ** 2) / dof) if dof > 0 else np.nan
    inflate = max(1.0, chi2) if np.isfinite(chi2) else 1.0
    cov = np.linalg.pinv(J.T @ J) * inflate
    res = u @ psi_from_angles(sol.x) - r
    return sol.x, cov, -res, chi2, cond


def _axis_sd_deg(K, cov_rows):
    """sd of each sensing-axis direction, degrees, from the covariance of the row of K (3, 3)."""
    d = axis_directions(K)
    out = np.empty(3)
    for i in range(3):
        P = np.eye(3) - np.outer(d[i], d[i])
        out[i] = np.degrees(np.sqrt(max(np.trace(P @ cov_rows[i] @ P), 0.0)) / np.linalg.norm(K[i]))
    return out


def calibrate_reference_poses(model: BodyModel, recording: Recording, reference: AnglesTable, *,
                              params: str = "full", window_s: float = 0.5, min_s: float = 1.0,
                              tol_g: float | None = None) -> CalibrationResult:
    """Calibrate every unit of a fixture model from static poses of known joint angles.

    Parameters
    ----------
    model : the fixture (units as mounted on it; their frames define the calibrated frames).
    recording : readings (N, K, 3) in g of the units of ``model``.
    reference : the fixture's joint angles over time (truth.csv format).
    params : ``"full"`` (K and b, 12 per unit) or ``"psi"`` (the seed's six angles, eq. 21-24).

    Returns
    -------
    CalibrationResult with K, b (full) or K = Psi_s^T (psi), standard errors, per-pose residuals in mg
    and the condition number; warns (ObservabilityWarning) when the poses are too few or too alike.
    """
    if params not in ("full", "psi"):
        raise CalibrationError(f"unknown reference-pose model '{params}'; use 'full' (K and b) or 'psi' "
                               "(the seed's six misalignment angles)")
    recording.check_against(model, "calibration recording")
    stretches, q_p = reference_stretches(model, recording, reference, window_s=window_s, min_s=min_s, tol_g=tol_g)
    P = len(stretches)
    need = 4 if params == "full" else 2
    if P < need:
        raise CalibrationError(
            f"found {P} static pose(s) of known orientation in the recording; the '{params}' model needs at least "
            f"{need} (12 well spread are recommended, e.g. alpha in -60, 0, 60 deg times beta in 0, 90, 180, 270 deg)")
    u_all = ideal_static_readings(model, q_p)                    # (P, K, 3)
    n = np.array([s.n for s in stretches], float)
    date = utc_now()
    units, warns, rep_units = {}, [], {}
    for k, name in enumerate(model.unit_names):
        u = u_all[:, k]
        r = np.array([s.mean_g[k] for s in stretches])
        sd = np.array([s.sd_g[k] for s in stretches])
        sigma = np.sqrt(np.sum((n[:, None] - 1) * sd ** 2, axis=0) / np.sum(n - 1))   # pooled noise per axis
        sigma = np.maximum(sigma, 1e-6)
        if params == "full":
            K, b, cov, res, chi2, cond = _fit_full(u, r, n, sigma)
            sdK = np.sqrt(np.array([np.diag(c)[:3] for c in cov]))
            std = {"K": sdK.tolist(), "bias_mg": (1e3 * np.sqrt(cov[:, 3, 3])).tolist(),
                   "axis_direction_deg": _axis_sd_deg(K, cov[:, :3, :3]).tolist()}
            bias = b
        else:
            x, cov, res, chi2, cond = _fit_psi(u, r, n, sigma)
            K = psi_from_angles(x).T
            bias = None
            std = {"psi_angles_deg": np.degrees(np.sqrt(np.diag(cov))).tolist(),
                   "psi_angles_names": ["phi_x", "gamma_x", "phi_y", "gamma_y", "phi_z", "gamma_z"]}
            rows = np.empty((3, 3, 3))
            eps = 1e-7
            Jk = np.empty((9, 6))
            for j in range(6):
                dx = np.zeros(6)
                dx[j] = eps
                Jk[:, j] = ((psi_from_angles(x + dx).T - K) / eps).ravel()
            covK = Jk @ cov @ Jk.T
            for i in range(3):
                rows[i] = covK[3 * i:3 * i + 3, 3 * i:3 * i + 3]
            std["axis_direction_deg"] = _axis_sd_deg(K, rows).tolist()
        unit_warn = []
        if cond > ILL_CONDITIONED:
            msg = (f"unit {name}: the {P} poses leave the '{params}' calibration ill-conditioned (condition number "
                   f"{cond:.3g} > {ILL_CONDITIONED:g}): the poses are too alike; add poses that turn each axis "
                   "up and down (see the standard errors)")
            warn(msg, ObservabilityWarning)
            unit_warn.append(msg)
        Kinv = np.linalg.inv(K)
        noise = Kinv @ np.diag(sigma ** 2) @ Kinv.T
        residuals = {"per_pose_mg": (1e3 * res).round(4).tolist(),
                     "rms_mg": float(1e3 * np.sqrt(np.mean(res ** 2))), "max_mg": float(1e3 * np.abs(res).max()),
                     "reduced_chi2": np.atleast_1d(chi2).tolist(), "condition_number": cond, "poses": P}
        units[name] = UnitCalibration(name=name, K=K, bias_g=bias, noise_cov_g2=noise,
                                      method=f"reference-pose ({params})", date_utc=date, residuals=residuals,
                                      std_errors=std, warnings=tuple(unit_warn))
        warns += unit_warn
        rep_units[name] = {"rms_mg": residuals["rms_mg"], "max_mg": residuals["max_mg"], "condition_number": cond,
                           "noise_sd_mg": (1e3 * sigma).tolist()}
    report = {"poses": P, "poses_deg": np.degrees(q_p).round(4).tolist(),
              "samples_per_pose": n.astype(int).tolist(), "params": params, "units": rep_units}
    return CalibrationResult(f"reference-pose ({params})", units, report, warns)
