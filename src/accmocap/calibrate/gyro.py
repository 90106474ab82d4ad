"""Gyroscope calibration: bias (and g-sensitivity) from static stretches, scale and misalignment from
turns of known angle (Ferraris-style), the accelerometer-gyroscope alignment, a unit's mounting
rotation from its gyroscope during functional motion, and time offsets from angular-rate norms.

Gyroscope model (rad/s, the unit's frame being its calibrated accelerometer frame)::

    reading = K_g omega_unit + b_g + G f_unit          (f_unit: calibrated specific force, g)
    omega_unit = K_g^-1 (reading - b_g - G f_unit)      (what a calibration applies)

Row ``i`` of ``K_g`` is gyroscope axis ``i`` in the accelerometer's frame times its scale: the
accelerometer-gyroscope alignment is part of ``K_g`` (its nearest rotation is reported).

* **Static stretches** (every axis of the accelerometer still, the gyroscope still and not turning:
  its moving mean within ``tol_rate_dps`` of the median still rate): the mean gyroscope reading of
  stretch ``j`` is ``b_g + G f_j``.  With four or more orientations whose ``[f_j, 1]`` have full rank
  the 12 numbers are fitted (weighted least squares, weights ``n_j / sd^2``); otherwise ``G = 0`` and
  the bias is the weighted mean.  The earth's rotation (0.004 deg/s) is not modelled.
* **Turns about the vertical of known angle** ``theta`` (a turntable, or the unit on the faces of a
  box turned by hand as in Ferraris et al. 1995): while the unit turns about the vertical, its
  accelerometer keeps reading "up" ``u_j`` (unit frame), and the integral of the bias-corrected
  reading over the turn is ``W_j = K_g theta_j u_j``.  Three or more turns about axes that span 3-D
  (e.g. about the unit's x, y and z) give ``K_g = W Theta^T (Theta Theta^T)^-1``.  The sense of each
  turn is read from the sign of ``u_j . W_j`` (a gyroscope's scale is positive), so only the size of
  the angle is needed (``turn_deg``, default 360).
* **Standard errors**: from the noise inside the static stretches (white noise: a mean of ``n``
  samples has sd ``sigma / sqrt(n)``), propagated through the least squares; for turns, the noise and
  the bias's error integrated over each turn, or the fit residuals when there are more than three
  turns, whichever is larger.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import CalibrationError, ObservabilityWarning, RecordingFormatError
from ..io.tables import Recording
from ..kinematics.forward import G0_MPS2
from ..io.calibration import CalibrationResult, utc_now
from ..model.unit_calibration import UnitCalibration, procrustes_rotation, rotation_angle_deg
from .static import moving_mean_var, true_runs

__all__ = ["FERRARIS_POSES", "FERRARIS_TURNS", "accel_from_labelled_poses", "labels_from_sections", "GyroStatic", "Turn", "GyroUnitResult", "calibrate_gyro", "find_gyro_static", "find_turns",
           "gyro_bias_fit", "gyro_scale_fit", "read_imu_csv", "time_offset_by_rate_norm",
           "mounting_from_gyro", "apply_time_offset", "compare_with_imucal"]

DEG = np.pi / 180.0


@dataclass(frozen=True)
class GyroStatic:
    """A stretch ``start:stop`` in which the unit was still: mean specific force ``f_g`` (3,), g
    (calibrated), mean gyroscope reading ``w_radps`` (3,), its per-axis sample sd ``sd_radps`` (3,)."""

    start: int
    stop: int
    f_g: np.ndarray
    w_radps: np.ndarray
    sd_radps: np.ndarray

    @property
    def n(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True)
class Turn:
    """Samples ``start:stop`` over which the unit turned about the vertical by ``angle_rad`` (signed,
    right-handed about ``axis_unit``); ``axis_unit`` (3,) "up" in the unit frame; ``integral_rad``
    (3,) the bias-corrected reading integrated over the turn; ``duration_s``."""

    start: int
    stop: int
    axis_unit: np.ndarray
    angle_rad: float
    integral_rad: np.ndarray
    duration_s: float


@dataclass
class GyroUnitResult:
    """One unit's gyroscope calibration with its diagnostics (what goes in the file is
    :meth:`to_unit_calibration`)."""

    name: str
    bias_radps: np.ndarray
    bias_se_radps: np.ndarray
    G_radps_per_g: np.ndarray | None
    G_se: np.ndarray | None
    K: np.ndarray | None
    K_se: np.ndarray | None
    noise_cov_radps2: np.ndarray
    statics: list[GyroStatic]
    turns: list[Turn]
    skipped_gaps: int = 0
    warnings: list[str] = field(default_factory=list)

    @property
    def scale(self) -> np.ndarray | None:
        return None if self.K is None else np.linalg.norm(self.K, axis=1)

    @property
    def scale_se(self) -> np.ndarray | None:
        if self.K is None:
            return None
        s = self.scale
        # gradient of |K_i| is K_i / |K_i|; the rows' errors are independent
        return np.sqrt(np.einsum("ij,ij->i", (self.K / s[:, None]) ** 2, self.K_se ** 2))

    def acc_gyro_rotation(self) -> np.ndarray | None:
        """Nearest rotation ``R_unit_gyro`` to the gyroscope's axes in the accelerometer frame
        (``diag(1/scale) K_g = A``, ``R = polar(A^T)``): the accelerometer-gyroscope misalignment.
        It is the rotation part of the axes: a gyroscope triad's own non-orthogonality has one too,
        which no measurement can tell from a rotation of the whole triad."""
        if self.K is None:
            return None
        A = self.K / self.scale[:, None]          # rows: gyroscope axes in unit coordinates
        return procrustes_rotation(np.eye(3), A.T)

    def to_unit_calibration(self, method: str) -> UnitCalibration:
        se = {"gyro_bias_dps": np.degrees(self.bias_se_radps)}
        res = {"gyro_static_stretches": len(self.statics), "gyro_turns": len(self.turns),
               "gyro_bias_dps": np.degrees(self.bias_radps),
               "gyro_noise_sd_dps": np.degrees(np.sqrt(np.diag(self.noise_cov_radps2)))}
        if self.G_radps_per_g is not None:
            se["gyro_g_sensitivity_dps_per_g"] = np.degrees(self.G_se)
        if self.K is not None:
            se["gyro_K"] = self.K_se
            se["gyro_scale_pct"] = 100 * self.scale_se / self.scale
            R = self.acc_gyro_rotation()
            res["gyro_scale"] = self.scale
            res["acc_gyro_misalignment_deg"] = rotation_angle_deg(np.eye(3), R)
            res["R_unit_gyro"] = R
            res["gyro_turn_angles_deg"] = [float(np.degrees(t.angle_rad)) for t in self.turns]
            fit = [float(np.degrees(np.linalg.norm(np.linalg.solve(self.K, t.integral_rad)))) for t in self.turns]
            res["gyro_turn_angle_residuals_deg"] = [f - abs(float(np.degrees(t.angle_rad))) for f, t in
                                                    zip(fit, self.turns)]
        if self.skipped_gaps:
            res["gyro_gaps_skipped"] = self.skipped_gaps
        return UnitCalibration(name=self.name, gyro_K=self.K, gyro_bias_radps=self.bias_radps,
                               gyro_g_sensitivity_radps_per_g=self.G_radps_per_g,
                               gyro_noise_cov_radps2=self.noise_cov_radps2, method=method, date_utc=utc_now(),
                               residuals=res, std_errors=se, warnings=tuple(self.warnings))


# ---------------------------------------------------------------------------- static stretches
def find_gyro_static(time_s, f_g, w_radps, *, window_s: float = 0.5, min_s: float = 1.0, tol_g: float | None = None,
                     tol_rate_dps: float = 2.0, labels=None, exclude=None) -> list[GyroStatic]:
    """Stretches where one unit is still: accelerometer and gyroscope moving sd below their
    thresholds (default 3 x their quietest 10 %; at least 0.01 g and 0.3 deg/s), and the gyroscope's
    moving mean within ``tol_rate_dps`` of the median rate of those samples (a steady turn about
    the vertical has a quiet accelerometer and a quiet, but large, rate).

    labels : optional (N,) labels; a stretch never spans two.  exclude : optional (N,) bool, samples
    that may not be in a stretch (e.g. labelled turns).
    """
    t = np.asarray(time_s, float)
    f = np.asarray(f_g, float)
    w = np.asarray(w_radps, float)
    n = len(t)
    rate = 1.0 / np.median(np.diff(t)) if n > 1 else 1.0
    win = max(3, int(round(window_s * rate)) | 1)
    if n < win:
        raise CalibrationError(f"recording has {n} samples, fewer than one {window_s:g} s window ({win} samples)")
    _, vf = moving_mean_var(f, win)
    mw, vw = moving_mean_var(w, win)
    sf = np.sqrt(np.clip(vf, 0, None)).max(axis=1)
    sw = np.sqrt(np.clip(vw, 0, None)).max(axis=1)
    tol_f = max(0.01, 3.0 * float(np.percentile(sf, 10))) if tol_g is None else float(tol_g)
    tol_w = max(0.3 * DEG, 3.0 * float(np.percentile(sw, 10)))
    still = (sf < tol_f) & (sw < tol_w)
    if exclude is not None:
        still &= ~np.asarray(exclude, bool)
    if still.any():
        b0 = np.median(mw[still], axis=0)
        still &= np.abs(mw - b0).max(axis=1) < tol_rate_dps * DEG
    if labels is not None:
        lab = np.asarray(labels)
        change = np.r_[False, lab[1:] != lab[:-1]]
        from scipy.ndimage import uniform_filter1d
        still &= ~(uniform_filter1d(change.astype(float), win, mode="constant") > 0)
    min_n = max(2, int(round(min_s * rate)))
    out = []
    for a, b in true_runs(still):
        if b - a >= min_n:
            out.append(GyroStatic(a, b, f[a:b].mean(axis=0), w[a:b].mean(axis=0), w[a:b].std(axis=0, ddof=1)))
    return out


def gyro_bias_fit(statics: list[GyroStatic], g_sensitivity: str = "auto"):
    """``(b (3,), b_se (3,), G (3,3) or None, G_se or None, noise_cov (3,3), notes)`` from static
    stretches (rad/s, rad/s per g).  ``g_sensitivity``: ``auto`` (fit G when four or more stretches
    in orientations that span it, ``[f_j, 1]`` of full rank 4 and condition number below 100),
    ``fit`` (or fail) or ``none``."""
    if not statics:
        raise CalibrationError("no static stretch found: hold the unit still (>= 1 s) at least once, or "
                               "loosen tol_g", option="tol_g")
    n = np.array([s.n for s in statics], float)
    m = np.array([s.w_radps for s in statics])
    sd = np.array([s.sd_radps for s in statics])
    # pooled noise variance per axis, and the full covariance from the deviations inside the stretches
    var = np.sum((n - 1)[:, None] * sd ** 2, axis=0) / max(np.sum(n - 1), 1)
    cov = np.diag(var)
    notes = []
    F = np.column_stack([np.ones(len(statics)), np.array([s.f_g for s in statics])])
    use_G = False
    if g_sensitivity not in ("auto", "fit", "none"):
        raise CalibrationError(f"unknown g_sensitivity '{g_sensitivity}'; use auto, fit or none")
    if g_sensitivity != "none" and len(statics) >= 4:
        sv = np.linalg.svd(F * np.sqrt(n)[:, None] / np.sqrt(n.sum()), compute_uv=False)
        use_G = sv[-1] > 0 and sv[0] / sv[-1] < 100
    if g_sensitivity == "fit" and not use_G:
        raise CalibrationError(f"the g-sensitivity needs static stretches in 4 or more orientations that span "
                               f"3-D; found {len(statics)} stretch(es)")
    if g_sensitivity == "auto" and not use_G:
        notes.append(f"g-sensitivity not fitted: {len(statics)} static stretch(es) do not span 4 orientations")
    if not use_G:
        w = n[:, None] / var
        b = (w * m).sum(axis=0) / w.sum(axis=0)
        return b, np.sqrt(var / n.sum()), None, None, cov, notes
    b, G, b_se, G_se = np.zeros(3), np.zeros((3, 3)), np.zeros(3), np.zeros((3, 3))
    for i in range(3):
        wi = n / var[i]
        A = F * np.sqrt(wi)[:, None]
        x, *_ = np.linalg.lstsq(A, m[:, i] * np.sqrt(wi), rcond=None)
        C = np.linalg.inv(A.T @ A)
        dof = len(statics) - 4
        if dof > 0:   # stretch means scatter more than their noise (e.g. a drifting bias): inflate
            chi2 = float(np.sum((A @ x - m[:, i] * np.sqrt(wi)) ** 2)) / dof
            C = C * max(chi2, 1.0)
        b[i], G[i] = x[0], x[1:]
        b_se[i], G_se[i] = np.sqrt(C[0, 0]), np.sqrt(np.diag(C)[1:])
    return b, b_se, G, G_se, cov, notes


# ---------------------------------------------------------------------------- turns
def _integral(t, x, a, b):
    """Trapezoid integral of x (N, 3) over samples a..b-1 (seconds x units of x)."""
    if b - a < 2:
        return np.zeros(3)
    dt = np.diff(t[a:b])[:, None]
    return np.sum(0.5 * (x[a + 1:b] + x[a:b - 1]) * dt, axis=0)


def find_turns(time_s, f_g, w_corr_radps, statics: list[GyroStatic], turn_deg: float = 360.0, *,
               sections: list[tuple[int, int]] | None = None, max_axis_change_deg: float = 5.0,
               angle_tolerance: float = 0.25) -> tuple[list[Turn], int]:
    """Turns about the vertical of known size ``turn_deg``; returns ``(turns, gaps skipped)``.

    With ``sections`` (sample ranges, e.g. labelled ``x_rot, y_rot, z_rot``): each is one turn, its
    axis "up" the mean calibrated specific force over the section.  Otherwise every gap between two
    consecutive static stretches is a candidate: it is a turn when "up" before and after differ by
    less than ``max_axis_change_deg`` and the integrated rate is within ``angle_tolerance`` (25 %) of
    ``turn_deg``; integrated from the middle of the stretch before to the middle of the one after
    (the still parts add only noise, so the slow start and end of a turn are never cut off).
    ``w_corr_radps``: the reading minus bias and g-sensitivity.
    """
    t = np.asarray(time_s, float)
    f = np.asarray(f_g, float)
    w = np.asarray(w_corr_radps, float)
    theta = abs(float(turn_deg)) * DEG
    out, skipped = [], 0
    if sections is not None:
        for a, b in sections:
            W = _integral(t, w, a, b)
            u = f[a:b].mean(axis=0)
            u = u / np.linalg.norm(u)
            sign = 1.0 if float(u @ W) >= 0 else -1.0
            out.append(Turn(a, b, u, sign * theta, W, float(t[b - 1] - t[a])))
        return out, 0
    for s0, s1 in zip(statics[:-1], statics[1:]):
        u0, u1 = s0.f_g / np.linalg.norm(s0.f_g), s1.f_g / np.linalg.norm(s1.f_g)
        change = np.degrees(np.arccos(np.clip(u0 @ u1, -1, 1)))
        a, b = (s0.start + s0.stop) // 2, (s1.start + s1.stop) // 2
        W = _integral(t, w, a, b)
        size = np.linalg.norm(W)
        if change > max_axis_change_deg or abs(size / theta - 1.0) > angle_tolerance:
            if size > 10 * DEG:   # a real motion that is not a turn of the known size about the vertical
                skipped += 1
            continue
        u = u0 + u1
        u = u / np.linalg.norm(u)
        sign = 1.0 if float(u @ W) >= 0 else -1.0
        out.append(Turn(a, b, u, sign * theta, W, float(t[b - 1] - t[a])))
    return out, skipped


def gyro_scale_fit(turns: list[Turn], noise_var_radps2: np.ndarray, bias_se_radps: np.ndarray, dt_s: float):
    """``(K (3,3), K_se (3,3))`` from turns: ``W_j = K theta_j u_j`` per row of K by least squares."""
    if len(turns) < 3:
        raise CalibrationError(f"scale and misalignment need turns about 3 axes that span 3-D; found {len(turns)} "
                               "turn(s) of the given angle")
    Th = np.array([t.angle_rad * t.axis_unit for t in turns])      # (J, 3)
    W = np.array([t.integral_rad for t in turns])                   # (J, 3)
    sv = np.linalg.svd(Th, compute_uv=False)
    if sv[-1] < 0.2 * sv[0]:
        raise CalibrationError("the turns' axes do not span 3-D (condition number "
                               f"{sv[0] / max(sv[-1], 1e-300):.0f}): turn about three different axes of the unit")
    T = np.array([t.duration_s for t in turns])
    K, K_se = np.zeros((3, 3)), np.zeros((3, 3))
    C0 = np.linalg.inv(Th.T @ Th)
    for i in range(3):
        x, *_ = np.linalg.lstsq(Th, W[:, i], rcond=None)
        # propagated: white noise integrated over each turn, and the bias error times its length
        var_w = noise_var_radps2[i] * T * dt_s + (bias_se_radps[i] * T) ** 2
        Cp = C0 @ (Th.T * var_w) @ Th @ C0
        C = Cp
        if len(turns) > 3:
            r = W[:, i] - Th @ x
            C = np.maximum(Cp, C0 * float(r @ r) / (len(turns) - 3))
        K[i], K_se[i] = x, np.sqrt(np.diag(C))
    return K, K_se


# ---------------------------------------------------------------------------- the whole calibration
def _accel_calibrated(rec: Recording, k: int, accel) -> np.ndarray:
    f = rec.f_g[:, k]
    if accel is None:
        return f
    name = rec.unit_names[k]
    units = accel.units if hasattr(accel, "units") else accel
    c = units.get(name)
    return f if c is None or not c.has_intrinsics else c.apply(f)


def calibrate_gyro(rec: Recording, *, accel=None, labels=None, turn_labels=None, turn_deg: float | None = 360.0,
                   g_sensitivity: str = "auto", window_s: float = 0.5, min_s: float = 1.0,
                   tol_g: float | None = None, tol_rate_dps: float = 2.0) -> CalibrationResult:
    """Calibrate every unit of ``rec`` that has a gyroscope (see the module docstring).

    accel : the accelerometer calibration to apply first (``{name: UnitCalibration}`` or a
        :class:`~accmocap.calibrate.CalibrationSet`); default: the readings as they are.
    labels : optional (N,) section labels (static stretches never span two); ``turn_labels`` the
        labels of the turns (each such section is one turn); without them turns are found between
        static stretches.
    turn_deg : the size of each turn, degrees (its sense is found); None: bias only.
    """
    if rec.omega_radps is None or not rec.has_gyro.any():
        raise RecordingFormatError("the recording has no gyroscope columns (<unit>_gx,_gy,_gz); gyroscope "
                                   "calibration needs them")
    t = rec.time_s
    dt = float(np.median(np.diff(t)))
    lab = None if labels is None else np.asarray(labels)
    turn_mask = None
    sections = None
    if lab is not None and turn_labels:
        turn_mask = np.isin(lab, list(turn_labels))
        # one turn per run of one label (two labelled turns may follow each other)
        edges = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1], True])
        sections = [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if turn_mask[a]]
    units, report, all_warn = {}, {}, []
    for k, name in enumerate(rec.unit_names):
        if not rec.has_gyro[k]:
            continue
        f = _accel_calibrated(rec, k, accel)
        w = rec.omega_radps[:, k]
        statics = find_gyro_static(t, f, w, window_s=window_s, min_s=min_s, tol_g=tol_g, tol_rate_dps=tol_rate_dps,
                                   labels=lab, exclude=turn_mask)
        b, b_se, G, G_se, cov, notes = gyro_bias_fit(statics, g_sensitivity)
        wc = w - b - (0.0 if G is None else f @ G.T)
        unit_warn = list(notes)
        K = K_se = None
        turns, skipped = [], 0
        if turn_deg is not None:
            turns, skipped = find_turns(t, f, wc, statics, turn_deg, sections=sections)
            try:
                K, K_se = gyro_scale_fit(turns, np.diag(cov), b_se, dt)
            except CalibrationError as exc:
                unit_warn.append(f"unit {name}: scale and misalignment not calibrated: {exc}")
        if K is not None and (accel is None or _accel_calibrated(rec, k, accel) is rec.f_g[:, k]):
            unit_warn.append(f"unit {name}: the turns' axes come from the uncalibrated accelerometer; its axis errors "
                             "carry into the gyroscope's scale and axes (0.5 % on imucal's example session): "
                             "calibrate the accelerometer first (--calibration, or --ferraris with labelled poses)")
        for msg in unit_warn:
            warnings.warn(msg, ObservabilityWarning, stacklevel=2)
        r = GyroUnitResult(name, b, b_se, G, G_se, K, K_se, cov, statics, turns, skipped, unit_warn)
        units[name] = r.to_unit_calibration("gyro static + turns" if K is not None else "gyro static")
        report[name] = {"static_stretches": len(statics), "turns": len(turns), "gaps_skipped": skipped,
                        "bias_dps": np.degrees(b).tolist(),
                        "scale": None if K is None else r.scale.tolist()}
        all_warn += unit_warn
    return CalibrationResult("gyro", units, report, all_warn)


# ---------------------------------------------------------------------------- accelerometer from labelled poses
FERRARIS_POSES = {"x_p": (1, 0, 0), "x_a": (-1, 0, 0), "y_p": (0, 1, 0), "y_a": (0, -1, 0), "z_p": (0, 0, 1),
                  "z_a": (0, 0, -1)}
"""imucal's labels of Ferraris's six static poses: the unit's axis that points up (reads +1 g)."""
FERRARIS_TURNS = ("x_rot", "y_rot", "z_rot")
"""imucal's labels of Ferraris's three turns (about the unit's x, y, z held vertical)."""


def accel_from_labelled_poses(rec: Recording, labels, poses: dict | None = None, *, unit: int = 0,
                              window_s: float = 0.5, min_s: float = 1.0, tol_g: float | None = None) -> UnitCalibration:
    """The accelerometer's ``K, b`` (``reading = K up + b``, g) from static poses whose "up" in the
    unit's (box's) frame is known by label (default :data:`FERRARIS_POSES`): linear least squares
    per axis over the still samples of each labelled pose (the reference-pose method with the
    labels as the reference; six poses of a box give Ferraris's accelerometer calibration)."""
    poses = FERRARIS_POSES if poses is None else poses
    lab = np.asarray(labels)
    f = rec.f_g[:, unit]
    w = np.zeros_like(f) if rec.omega_radps is None else np.nan_to_num(rec.omega_radps[:, unit])
    st = find_gyro_static(rec.time_s, f, w, window_s=window_s, min_s=min_s, tol_g=tol_g, labels=lab,
                          exclude=~np.isin(lab, list(poses)))
    U, M, n, sd = [], [], [], []
    for s_ in st:
        U.append(np.asarray(poses[lab[s_.start]], float))
        M.append(s_.f_g)
        n.append(s_.n)
        sd.append(f[s_.start:s_.stop].std(axis=0, ddof=1))
    if len({tuple(u) for u in U}) < 4:
        raise CalibrationError(f"accelerometer from labelled poses: still samples found in {len({tuple(u) for u in U})} "
                               f"of the poses {', '.join(poses)}; at least 4 orientations are needed")
    A = np.column_stack([np.array(U), np.ones(len(U))]) * np.sqrt(n)[:, None]
    Y = np.array(M) * np.sqrt(n)[:, None]
    X, *_ = np.linalg.lstsq(A, Y, rcond=None)
    var = np.sum((np.array(n) - 1)[:, None] * np.array(sd) ** 2, axis=0) / max(sum(n) - len(n), 1)
    C = np.linalg.inv(A.T @ A)
    K, b = X[:3].T, X[3]
    se_K = np.sqrt(np.outer(var, np.diag(C)[:3]))
    se_b = np.sqrt(var * C[3, 3])
    resid = (A @ X - Y) / np.sqrt(n)[:, None]
    return UnitCalibration(name=rec.unit_names[unit], K=K, bias_g=b, noise_cov_g2=np.diag(var),
                           method="labelled poses (Ferraris accelerometer)", date_utc=utc_now(),
                           residuals={"poses": len(U), "rms_mg": float(1000 * np.sqrt(np.mean(resid ** 2)))},
                           std_errors={"K": se_K, "bias_mg": 1000 * se_b})


def labels_from_sections(n: int, sections: dict) -> np.ndarray:
    """(n,) labels from ``{label: {"start": i, "end": j}}`` (imucal's section list; ``end``
    exclusive) or ``{label: (i, j)}``; unlabelled samples get ``""``."""
    lab = np.full(n, "", dtype=object)
    for name, r in sections.items():
        a, b = (r["start"], r["end"]) if isinstance(r, dict) else r
        if not (0 <= int(a) < int(b) <= n):
            raise CalibrationError(f"section '{name}' = {a}..{b} is not inside the recording's {n} samples")
        lab[int(a):int(b)] = str(name)
    return lab.astype(str)


# ---------------------------------------------------------------------------- reading IMU sessions
def read_imu_csv(path, *, acc_columns, gyr_columns, time_column=None, rate_hz=None, acc_units="g",
                 gyr_units="deg/s", counts_per_g=None, counts_per_dps=None, label_column=None,
                 sort_column=None, unit_name="imu"):
    """One 6-axis unit from any CSV: ``(Recording (g, rad/s), labels or None)``.

    acc_units ``g``, ``m/s2`` or ``counts`` (``counts_per_g``); gyr_units ``deg/s``, ``rad/s`` or
    ``counts`` (``counts_per_dps``): first guesses for raw counts, the calibration fits the true
    scale.  ``sort_column``: a sample-number column to put the rows in order (imucal's annotated
    session lists its sections one after another); time is then ``sample / rate_hz``.
    """
    import pyarrow.csv as pacsv
    p = Path(path)
    if not p.exists():
        from ..errors import InputFileError
        raise InputFileError(f"IMU recording '{p}' does not exist")
    try:
        table = pacsv.read_csv(p)
    except Exception as exc:  # pyarrow's ArrowInvalid names the line
        raise RecordingFormatError(f"cannot parse as CSV: {exc}", path=str(p)) from None
    header = table.column_names
    for c in list(acc_columns) + list(gyr_columns) + [x for x in (time_column, label_column, sort_column) if x]:
        if c not in header:
            raise RecordingFormatError(f"no such column; the header has {', '.join(header)}", path=str(p), row=1,
                                       column=c)

    def num(c):
        a = np.asarray(table.column(c).to_numpy(zero_copy_only=False), dtype=float)
        bad = np.flatnonzero(~np.isfinite(a))
        if len(bad):
            raise RecordingFormatError("is empty or not a finite number", path=str(p), row=int(bad[0]) + 2, column=c)
        return a

    acc = np.column_stack([num(c) for c in acc_columns])
    gyr = np.column_stack([num(c) for c in gyr_columns])
    order = np.arange(len(acc))
    if sort_column:
        order = np.argsort(num(sort_column), kind="stable")
    if time_column:
        t = num(time_column)[order]
    elif rate_hz:
        t = (num(sort_column)[order] if sort_column else np.arange(len(acc))) / float(rate_hz)
    else:
        raise RecordingFormatError("no time: give a time column or the rate in Hz", path=str(p))
    if np.any(np.diff(t) <= 0):
        raise RecordingFormatError("time does not increase strictly", path=str(p))
    acc, gyr = acc[order], gyr[order]
    scale_a = {"g": 1.0, "m/s2": 1.0 / G0_MPS2, "counts": None}
    scale_g = {"deg/s": DEG, "rad/s": 1.0, "counts": None}
    if acc_units not in scale_a or gyr_units not in scale_g:
        raise RecordingFormatError(f"units: accelerometer one of {', '.join(scale_a)}, gyroscope one of "
                                   f"{', '.join(scale_g)}; got {acc_units!r}, {gyr_units!r}", path=str(p))
    if acc_units == "counts":
        if not counts_per_g:
            raise RecordingFormatError("accelerometer in counts needs counts_per_g (a first guess)", path=str(p))
        acc = acc / float(counts_per_g)
    else:
        acc = acc * scale_a[acc_units]
    if gyr_units == "counts":
        if not counts_per_dps:
            raise RecordingFormatError("gyroscope in counts needs counts_per_dps (a first guess)", path=str(p))
        gyr = gyr / float(counts_per_dps) * DEG
    else:
        gyr = gyr * scale_g[gyr_units]
    labels = None
    if label_column:
        labels = np.asarray(table.column(label_column).to_pylist(), dtype=object)[order].astype(str)
    rec = Recording(t, acc[:, None, :], [unit_name], gyr[:, None, :], np.array([True]))
    return rec, labels


# ---------------------------------------------------------------------------- time offsets
def time_offset_by_rate_norm(t_a, w_a, t_b, w_b, *, max_offset_s: float = 1.0, rate_hz: float | None = None):
    """Time offset ``d`` (s) that best aligns the angular-rate norms: ``|w_b|(t) ~ |w_a|(t + d)``,
    i.e. b's reading stamped ``t`` shows the state a shows at ``t + d``: ``d`` is b's
    ``time_offset_s`` relative to a (what :func:`apply_time_offset` and ``capture`` undo), by the peak of
    the normalised cross-correlation, refined by a parabola through the peak's neighbours.

    t_a, w_a : (Na,), (Na, 3) rad/s; t_b, w_b : (Nb,), (Nb, 3).  Both are resampled on a common
    grid (``rate_hz``, default the higher of the two rates).  Returns ``(d_s, se_s, peak_corr)``; the
    standard error is from the curvature of the correlation peak (Cramer-Rao-like, white-noise
    assumption) and is at least a tenth of a sample.
    """
    ta, tb = np.asarray(t_a, float), np.asarray(t_b, float)
    na, nb = np.linalg.norm(w_a, axis=1), np.linalg.norm(w_b, axis=1)
    fs = rate_hz or max(1.0 / np.median(np.diff(ta)), 1.0 / np.median(np.diff(tb)))
    lo, hi = max(ta[0], tb[0]), min(ta[-1], tb[-1])
    if hi - lo < 4 * max_offset_s:
        raise CalibrationError(f"the two recordings overlap for {max(hi - lo, 0):.2f} s; the time offset needs "
                               f"at least {4 * max_offset_s:g} s (4 x max_offset_s)")
    g = np.arange(lo, hi, 1.0 / fs)
    xa, xb = np.interp(g, ta, na), np.interp(g, tb, nb)
    xa, xb = xa - xa.mean(), xb - xb.mean()
    m = int(round(max_offset_s * fs))
    lags = np.arange(-m, m + 1)
    n = len(g)
    c = np.empty(len(lags))
    for i, L in enumerate(lags):           # b(t) against a(t + L/fs)
        if L >= 0:
            x, y = xa[L:], xb[:n - L]
        else:
            x, y = xa[:n + L], xb[-L:]
        c[i] = float(x @ y) / (np.linalg.norm(x) * np.linalg.norm(y) + 1e-300)
    i = int(np.argmax(c))
    frac = 0.0
    if 0 < i < len(c) - 1:
        den = c[i - 1] - 2 * c[i] + c[i + 1]
        if den < 0:
            frac = 0.5 * (c[i - 1] - c[i + 1]) / den
    d = (lags[i] + frac) / fs
    # curvature of the correlation at the peak -> standard error (white residual assumption)
    se = 0.1 / fs
    if 0 < i < len(c) - 1:
        curv = -(c[i - 1] - 2 * c[i] + c[i + 1]) * fs ** 2          # 1/s^2
        if curv > 0 and c[i] < 1:
            se = max(se, float(np.sqrt((1 - c[i] ** 2) / (n * curv / fs ** 2)) / fs))
    return float(d), float(se), float(c[i])


def apply_time_offset(time_s, x, offset_s: float):
    """Readings ``x`` (N, ...) stamped ``time_s`` of a unit whose reading stamped ``t`` shows the
    state at ``t + offset_s``: the state at each ``time_s`` (linear interpolation; ends held)."""
    t = np.asarray(time_s, float)
    x = np.asarray(x, float)
    flat = x.reshape(len(t), -1)
    out = np.column_stack([np.interp(t - offset_s, t, flat[:, j]) for j in range(flat.shape[1])])
    return out.reshape(x.shape)


# ---------------------------------------------------------------------------- mounting from the gyroscope
def mounting_from_gyro(model, rec: Recording, q_rad, qd_radps, *, min_rate_dps: float = 20.0,
                       calibration=None) -> CalibrationResult:
    """Each gyroscope unit's mounting rotation ``R_attach`` from its angular velocity during a
    functional motion of known (reference) joint angles ``q_rad`` and rates ``qd_radps`` (N, ndof):
    the nominal unit frame's angular velocity ``w_nom`` (Newton-Euler model) and the measured one
    satisfy ``w_meas = R_attach^T w_nom``: Wahba's problem (Procrustes, SVD) over the samples with
    ``|w| > min_rate_dps``.  Unobservable about a rotation axis if the motion turns about one axis
    only (reported as the ``rotation_sd_deg_about_unit_axes`` that is large, and warned).

    The gyroscope calibration (``calibration``: bias, K, G) is applied first when given.
    """
    from ..kinematics.forward import sensor_model
    sk = sensor_model(model, q_rad, qd_radps, np.zeros_like(np.asarray(q_rad, float)))
    units, warns, rep = {}, [], {}
    cal_units = {} if calibration is None else (calibration.units if hasattr(calibration, "units") else calibration)
    for k, name in enumerate(rec.unit_names):
        if not rec.has_gyro[k]:
            continue
        w = rec.omega_radps[:, k]
        c = cal_units.get(name)
        if c is not None and c.has_gyro:
            f = rec.f_g[:, k] if not c.has_intrinsics else c.apply(rec.f_g[:, k])
            w = c.apply_gyro(w, f)
        wn = sk.omega_unit_radps[:, k]
        use = (np.linalg.norm(wn, axis=1) > min_rate_dps * DEG) & np.isfinite(w).all(axis=1)
        if use.sum() < 10:
            raise CalibrationError(f"unit {name}: only {int(use.sum())} samples turn faster than {min_rate_dps:g} "
                                   "deg/s in the reference motion; move the segment more")
        A, B = wn[use], w[use]
        # R_attach maps measured (true unit) to nominal: wn = R_attach w
        R = procrustes_rotation(B, A).T          # min ||B R^T - A||
        resid = A - B @ R.T
        sigma2 = float(np.mean(np.sum(resid ** 2, axis=1))) / 3
        # information about small rotations: sum over samples of [w]x^T [w]x (unit frame)
        info = np.zeros((3, 3))
        for v in B:
            info += np.dot(v, v) * np.eye(3) - np.outer(v, v)
        ev = np.linalg.eigvalsh(info)
        unit_warn = []
        if ev[0] < 1e-3 * ev[-1]:
            msg = (f"unit {name}: the motion turns the unit about one axis only; its mounting rotation about that "
                   "axis is not determined by the gyroscope (add a static pose: calibrate --mounting)")
            warnings.warn(msg, ObservabilityWarning, stacklevel=2)
            unit_warn.append(msg)
        cov = sigma2 * np.linalg.pinv(info)
        sd = np.degrees(np.sqrt(np.clip(np.diag(cov), 0, None)))
        units[name] = UnitCalibration(name=name, R_attach=R, method="mounting (gyroscope, functional motion)",
                                      date_utc=utc_now(), residuals={"gyro_rms_dps": float(np.degrees(np.sqrt(3 * sigma2))),
                                                                     "samples": int(use.sum()),
                                                                     "rotation_deg": rotation_angle_deg(np.eye(3), R)},
                                      std_errors={"rotation_sd_deg_about_unit_axes": sd}, warnings=tuple(unit_warn))
        rep[name] = {"rotation_deg": rotation_angle_deg(np.eye(3), R), "sd_deg": sd.tolist(), "samples": int(use.sum())}
        warns += unit_warn
    if not units:
        raise RecordingFormatError("no unit of the recording has a gyroscope; the gyroscope mounting calibration "
                                   "needs <unit>_gx,_gy,_gz columns")
    return CalibrationResult("mounting (gyroscope)", units, rep, warns)


# ---------------------------------------------------------------------------- comparison with imucal
def compare_with_imucal(cal: UnitCalibration, imucal_json, *, gyr_reading_per_dps: float = 1.0) -> dict:
    """Our gyroscope calibration beside an imucal Ferraris result of the same session.

    imucal: ``gyr_raw = K_g R_g w + K_ga acc + b_g`` (raw units, w in deg/s; R_g's rows unit
    vectors).  Ours: ``reading = gyro_K w + b + G f`` (rad/s after dividing raw by
    ``gyr_reading_per_dps`` and converting to rad/s).  Compared: each axis's scale (raw units per
    deg/s: the row norms) and its bias expressed as a rate (bias / scale, deg/s) -- both independent
    of the frame each tool refers its axes to.  Returns plain numbers (lists of 3)."""
    import json
    d = json.loads(Path(imucal_json).read_text())
    try:
        K_g, R_g, b_g = (np.asarray(d[k], float) for k in ("K_g", "R_g", "b_g"))
    except KeyError as exc:
        raise CalibrationError(f"{imucal_json}: not an imucal calibration with K_g, R_g, b_g (missing {exc})") from None
    if cal.gyro_K is None or cal.gyro_bias_radps is None:
        raise CalibrationError(f"unit {cal.name}: no gyroscope K and bias to compare")
    s_ref = np.diag(K_g) * np.linalg.norm(R_g, axis=1)
    s = np.linalg.norm(cal.gyro_K, axis=1) * gyr_reading_per_dps
    b_ref = b_g / s_ref
    b = np.degrees(cal.gyro_bias_radps) * gyr_reading_per_dps / s
    return {"scale_ours": s.tolist(), "scale_imucal": s_ref.tolist(), "scale_diff_pct": (100 * (s / s_ref - 1)).tolist(),
            "bias_dps_ours": b.tolist(), "bias_dps_imucal": b_ref.tolist(), "bias_diff_dps": (b - b_ref).tolist()}
