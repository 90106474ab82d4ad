"""The unit model ``reading = K ideal + b`` and one unit's calibration.

``K`` (3, 3) is misalignment times scale: row ``i`` of ``K`` is the real sensing axis of accelerometer
``i`` (in the unit's nominal frame) times its scale factor.  The seed's ``Psi_s`` (eq. 21-24, six small
angles, columns the real axes) is the constrained case ``K = Psi_s^T`` (no scale, no bias); the
simulator draws ``K = diag(scale) Psi_s^T``.  Applying a calibration gives ``ideal = K^-1 (reading - b)``
(seed eq. 26 in column form, plus the bias).  All readings in g.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import CalibrationError

__all__ = ["UnitCalibration", "axis_directions", "axis_angle_errors_deg", "rotation_angle_deg",
           "canonical_lower", "procrustes_rotation"]


@dataclass(frozen=True)
class UnitCalibration:
    """What is known about one unit.  ``None`` fields are not calibrated (identity / unchanged).

    K : (3, 3) or None -- reading = K ideal + bias_g (dimensionless, nominal unit frame).
    bias_g : (3,) or None -- g.
    R_attach : (3, 3) or None -- the unit really sits at ``R_segment_unit @ R_attach`` on its segment.
    noise_cov_g2 : (3, 3) or None -- covariance of the reading noise, g^2 (after calibration).
    range_g : float or None -- measurement range, +-g.
    position_m : (3,) or None -- the unit's position in its segment's frame, metres (its lever arm from the
        segment's joint centre; geometry calibration), replacing the model's ``position``.
    method, date_utc : provenance (per unit, since files can be combined).
    residuals : dict of residual summaries (method-specific, plain JSON).
    std_errors : dict of parameter standard errors (plain JSON; names say the unit).
    gyro_K : (3, 3) or None -- gyroscope: reading = gyro_K omega + gyro_bias_radps + G f (rad/s, the
        unit's calibrated accelerometer frame; rows: gyroscope axes times scale).
    gyro_bias_radps : (3,) or None -- rad/s.
    gyro_g_sensitivity_radps_per_g : (3, 3) or None -- G, rad/s per g of calibrated specific force.
    gyro_noise_cov_radps2 : (3, 3) or None -- covariance of the gyroscope noise, (rad/s)^2.
    time_offset_s : float or None -- the unit's reading stamped t shows the state at t + time_offset_s
        (relative to the reference it was measured against).
    """

    name: str
    K: np.ndarray | None = None
    bias_g: np.ndarray | None = None
    R_attach: np.ndarray | None = None
    noise_cov_g2: np.ndarray | None = None
    range_g: float | None = None
    position_m: np.ndarray | None = None
    method: str = ""
    date_utc: str = ""
    residuals: dict = field(default_factory=dict)
    std_errors: dict = field(default_factory=dict)
    warnings: tuple = ()
    gyro_K: np.ndarray | None = None
    gyro_bias_radps: np.ndarray | None = None
    gyro_g_sensitivity_radps_per_g: np.ndarray | None = None
    gyro_noise_cov_radps2: np.ndarray | None = None
    time_offset_s: float | None = None

    @property
    def has_gyro(self) -> bool:
        """True when this calibration corrects a gyroscope (bias, K or g-sensitivity)."""
        return (self.gyro_K is not None or self.gyro_bias_radps is not None
                or self.gyro_g_sensitivity_radps_per_g is not None)

    def apply_gyro(self, reading_radps: np.ndarray, f_g: np.ndarray | None = None) -> np.ndarray:
        """``omega = gyro_K^-1 (reading - b - G f)`` for gyroscope readings (N, 3) in rad/s; ``f_g``
        (N, 3) the calibrated specific force in g (needed only with a g-sensitivity)."""
        w = np.asarray(reading_radps, float)
        if self.gyro_bias_radps is not None:
            w = w - np.asarray(self.gyro_bias_radps, float)
        if self.gyro_g_sensitivity_radps_per_g is not None and f_g is not None:
            w = w - np.asarray(f_g, float) @ np.asarray(self.gyro_g_sensitivity_radps_per_g, float).T
        if self.gyro_K is not None:
            w = w @ np.linalg.inv(np.asarray(self.gyro_K, float)).T
        return w

    @property
    def has_intrinsics(self) -> bool:
        return self.K is not None or self.bias_g is not None

    def K_or_identity(self) -> np.ndarray:
        return np.eye(3) if self.K is None else np.asarray(self.K, float)

    def bias_or_zero(self) -> np.ndarray:
        return np.zeros(3) if self.bias_g is None else np.asarray(self.bias_g, float)

    def apply(self, reading_g: np.ndarray) -> np.ndarray:
        """``ideal = K^-1 (reading - b)`` for readings (N, 3) in g."""
        Kinv = np.linalg.inv(self.K_or_identity())
        return (np.asarray(reading_g, float) - self.bias_or_zero()) @ Kinv.T

    def distort(self, ideal_g: np.ndarray) -> np.ndarray:
        """``reading = K ideal + b`` (the inverse of :meth:`apply`)."""
        return np.asarray(ideal_g, float) @ self.K_or_identity().T + self.bias_or_zero()

    def merged(self, other: "UnitCalibration") -> "UnitCalibration":
        """This calibration with the fields ``other`` defines taken from ``other``."""
        upd = {}
        for f in ("K", "bias_g", "R_attach", "noise_cov_g2", "range_g", "gyro_K", "gyro_bias_radps",
                  "gyro_g_sensitivity_radps_per_g", "gyro_noise_cov_radps2", "time_offset_s", "position_m"):
            v = getattr(other, f)
            if v is not None:
                upd[f] = v
        methods = [m for m in (self.method, other.method) if m]
        upd["method"] = " + ".join(dict.fromkeys(methods))
        upd["date_utc"] = other.date_utc or self.date_utc
        upd["residuals"] = {**self.residuals, **other.residuals}
        upd["std_errors"] = {**self.std_errors, **other.std_errors}
        upd["warnings"] = tuple(self.warnings) + tuple(other.warnings)
        return replace(self, **upd)


def axis_directions(K: np.ndarray) -> np.ndarray:
    """(3, 3): row i is the unit vector of sensing axis i (rows of K normalised)."""
    K = np.asarray(K, float)
    return K / np.linalg.norm(K, axis=1, keepdims=True)


def axis_angle_errors_deg(K_est: np.ndarray, K_true: np.ndarray) -> np.ndarray:
    """(3,) angle between estimated and true sensing axes, degrees."""
    a, b = axis_directions(K_est), axis_directions(K_true)
    c = np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)
    return np.degrees(np.arccos(c))


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle of the rotation ``R_a^T R_b``, degrees."""
    c = (np.trace(np.asarray(R_a).T @ np.asarray(R_b)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def canonical_lower(K: np.ndarray) -> np.ndarray:
    """``K = L Q`` with L lower triangular (positive diagonal), Q a rotation: returns L.

    This is the frame the reference-free calibration uses: x along sensing axis x, y in the plane of
    sensing axes x and y (the rotation Q cannot be observed from |gravity| alone).
    """
    # K^T = Q^T L^T: QR of K^T gives Q^T (orthonormal) and L^T (upper triangular)
    q, r = np.linalg.qr(np.asarray(K, float).T)
    s = np.sign(np.diag(r))
    s[s == 0] = 1
    return (np.diag(s) @ r).T


def procrustes_rotation(K_from: np.ndarray, K_to: np.ndarray) -> np.ndarray:
    """The rotation Q minimising ``||K_from Q - K_to||`` (orthogonal Procrustes, det +1)."""
    u, _, vt = np.linalg.svd(np.asarray(K_from, float).T @ np.asarray(K_to, float))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def check_matrix(value, shape, where: str, field_name: str, *, rotation: bool = False,
                 invertible: bool = False) -> np.ndarray:
    """Validate a matrix/vector from a file; raise CalibrationError naming where and the field."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}: field '{field_name}' must be numbers of shape {shape}, got {value!r}") from None
    if a.shape != tuple(shape) or not np.all(np.isfinite(a)):
        raise CalibrationError(f"{where}: field '{field_name}' must be finite numbers of shape {shape} "
                               f"(rows of {shape[-1]}), got shape {a.shape}")
    if rotation and (not np.allclose(a.T @ a, np.eye(3), atol=1e-5) or np.linalg.det(a) < 0):
        raise CalibrationError(f"{where}: field '{field_name}' must be a proper rotation matrix "
                               "(orthonormal rows, determinant +1)")
    if invertible:
        c = np.linalg.cond(a)
        if not np.isfinite(c) or c > 1e6:
            raise CalibrationError(f"{where}: field '{field_name}' is singular (condition number {c:.3g}); "
                                   "K must be invertible (about the identity for a real unit)")
    return a
