"""Gyroscope error models: what a real unit's gyroscope adds to the true angular velocity.

The true angular velocity ``omega_unit`` (rad/s, in the unit's own frame as it really sits:
``R_segment_unit @ R_attach``) comes from the Newton-Euler model (``SensorKinematics.omega_unit_radps``).
A unit's gyroscope reads

    omega_read = clip(quantise(K_g omega_unit + b + b_rw(t) + G f_unit + noise), +-range)

* ``K_g = diag(scale) Psi_g^T R_unit_gyro^T``: the gyroscope triad sits rotated by ``R_unit_gyro``
  from the accelerometer's (unit) frame (the accelerometer-gyroscope misalignment, roll-pitch-yaw
  ``acc_gyro_rpy_deg``), its three axes are off orthogonal by ``Psi_g`` (six small angles, the same
  parametrisation as the accelerometer's, seed eq. 21-24) and each has a scale factor;
* ``b`` a constant bias (rad/s); ``b_rw(t)`` a bias random walk, ``b_rw(0) = 0``, increments of sd
  ``bias_rw_radps_per_sqrt_s * sqrt(dt)``;
* ``G`` (3, 3) the g-sensitivity, rad/s per g of the true specific force ``f_unit`` (in g, unit frame);
* white noise of sd ``noise_sd_radps`` per sample and axis;
* saturation at ``+-range_radps`` and quantisation to ``lsb_radps``.

Every source is drawn from its own generator (see :func:`gyro_rng`), so switching the gyroscope on
leaves the accelerometer readings of the same seed unchanged.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..kinematics.rotations import rotation_from_rpy_deg
from .errors import SimulationError, psi_from_angles

__all__ = ["GyroErrors", "GyroErrorModel", "GYRO_IDEAL", "GYRO_REALISTIC", "gyro_readings", "gyro_rng",
           "FerrarisMotion", "ferraris_model", "FERRARIS_BOX_TOML"]


@dataclass
class GyroErrors:
    """The true gyroscope errors of one simulated unit (written to ``errors.json`` under ``gyro``)."""

    noise_sd_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bias_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bias_rw_radps_per_sqrt_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    misalignment_rad: np.ndarray = field(default_factory=lambda: np.zeros(6))
    acc_gyro_rpy_deg: np.ndarray = field(default_factory=lambda: np.zeros(3))
    g_sensitivity_radps_per_g: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    range_radps: float = float("inf")
    lsb_radps: float = 0.0

    @property
    def R_unit_gyro(self) -> np.ndarray:
        """Rotation from the gyroscope triad's frame to the unit (accelerometer) frame."""
        return rotation_from_rpy_deg(self.acc_gyro_rpy_deg)

    @property
    def K(self) -> np.ndarray:
        """``diag(scale) Psi_g^T R_unit_gyro^T``: reading = K omega_unit + ... (row i: sensing axis i
        in unit coordinates, times its scale)."""
        return np.diag(self.scale) @ psi_from_angles(self.misalignment_rad).T @ self.R_unit_gyro.T

    def to_dict(self) -> dict:
        d = {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(self).items()}
        d["K"] = self.K.tolist()
        d["R_unit_gyro"] = self.R_unit_gyro.tolist()
        d["range_radps"] = None if not np.isfinite(self.range_radps) else self.range_radps
        return d


@dataclass(frozen=True)
class GyroErrorModel:
    """Sizes of each gyroscope error source (deg/s in the names, as data sheets give them);
    :meth:`draw` turns them into per-unit :class:`GyroErrors`.

    Bias, scale, misalignment, g-sensitivity and accelerometer-gyroscope misalignment are drawn
    uniformly in ``[-size, +size]`` per component; the random-walk density and the noise are the
    same for every unit.  Zero switches a source off.
    """

    noise_dps: float = 0.1                  # white noise sd per sample, deg/s
    bias_dps: float = 1.0                   # constant bias up to +-, deg/s
    bias_rw_dps_per_sqrt_s: float = 0.005   # bias random walk, deg/s/sqrt(s)
    scale_pct: float = 1.0                  # scale error up to +-, %
    misalign_deg: float = 0.5               # axis non-orthogonality angles up to +-, deg
    acc_gyro_deg: float = 0.5               # accelerometer-gyroscope misalignment up to +- per axis, deg
    g_sens_dps_per_g: float = 0.1           # g-sensitivity matrix entries up to +-, deg/s per g
    range_dps: float = 2000.0               # saturation, +-deg/s (0 = none)
    adc_bits: int = 16                      # quantisation over the range (0 = none)

    def __post_init__(self):
        for name in ("noise_dps", "bias_dps", "bias_rw_dps_per_sqrt_s", "scale_pct", "misalign_deg",
                     "acc_gyro_deg", "g_sens_dps_per_g", "range_dps", "adc_bits"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise SimulationError(f"gyroscope error size {name} must be a finite number >= 0 "
                                      f"(0 switches it off), got {v!r}")
        if self.adc_bits and not self.range_dps:
            raise SimulationError(f"gyroscope quantisation ({self.adc_bits} bits) needs a range: give "
                                  "range_dps (--gyro-range-dps) or set adc_bits = 0")

    @classmethod
    def from_options(cls, ideal: bool = False, **sizes) -> "GyroErrorModel":
        """CLI-style: ``ideal`` switches every source off; sizes that are not None override."""
        base = GYRO_IDEAL if ideal else GYRO_REALISTIC
        return replace(base, **{k: v for k, v in sizes.items() if v is not None})

    def draw(self, n_units: int, rng: np.random.Generator) -> list[GyroErrors]:
        out = []
        for _ in range(n_units):
            u = lambda size, *n: float(size) * rng.uniform(-1.0, 1.0, n) + 0.0  # noqa: E731
            rng_r = np.radians(self.range_dps) if self.range_dps else float("inf")
            lsb = 2 * rng_r / 2 ** self.adc_bits if (self.adc_bits and np.isfinite(rng_r)) else 0.0
            out.append(GyroErrors(
                noise_sd_radps=np.full(3, np.radians(self.noise_dps)),
                bias_radps=np.radians(u(self.bias_dps, 3)),
                bias_rw_radps_per_sqrt_s=np.full(3, np.radians(self.bias_rw_dps_per_sqrt_s)),
                scale=1.0 + u(self.scale_pct / 100.0, 3),
                misalignment_rad=np.radians(u(self.misalign_deg, 6)),
                acc_gyro_rpy_deg=u(self.acc_gyro_deg, 3),
                g_sensitivity_radps_per_g=np.radians(u(self.g_sens_dps_per_g, 3, 3)),
                range_radps=float(rng_r), lsb_radps=float(lsb)))
        return out


GYRO_IDEAL = GyroErrorModel(noise_dps=0, bias_dps=0, bias_rw_dps_per_sqrt_s=0, scale_pct=0, misalign_deg=0,
                            acc_gyro_deg=0, g_sens_dps_per_g=0, range_dps=0, adc_bits=0)
"""Every gyroscope error source off: the reading is the true angular velocity."""

GYRO_REALISTIC = GyroErrorModel()
"""A consumer MEMS gyroscope (BMI160/MPU-6050 class, +-2000 deg/s, 16-bit): 0.1 deg/s noise,
+-1 deg/s bias, 0.005 deg/s/sqrt(s) bias random walk, +-1 % scale, +-0.5 deg misalignment."""


def gyro_rng(seed) -> np.random.Generator:
    """The gyroscope's own generator for simulation seed ``seed`` (None: fresh entropy)."""
    return np.random.default_rng(None if seed is None else [int(seed) & 0xFFFFFFFF, 0x67797230])


def gyro_readings(omega_unit_radps: np.ndarray, f_unit_g: np.ndarray, time_s: np.ndarray,
                  errors: GyroErrors, rng: np.random.Generator) -> np.ndarray:
    """The gyroscope reading (N, 3), rad/s, of one unit.

    omega_unit_radps : (N, 3) true angular velocity in the unit frame, rad/s.
    f_unit_g : (N, 3) true specific force in the unit frame, g (for the g-sensitivity).
    time_s : (N,) sample times, s (for the bias random walk).
    """
    w = np.asarray(omega_unit_radps, float)
    n = len(w)
    out = w @ errors.K.T + errors.bias_radps + np.asarray(f_unit_g, float) @ errors.g_sensitivity_radps_per_g.T
    dt = np.diff(np.asarray(time_s, float), prepend=time_s[0] if n else 0.0)
    steps = rng.standard_normal((n, 3)) * errors.bias_rw_radps_per_sqrt_s * np.sqrt(dt)[:, None]
    out = out + np.cumsum(steps, axis=0) + rng.standard_normal((n, 3)) * errors.noise_sd_radps
    if errors.lsb_radps > 0:
        out = np.round(out / errors.lsb_radps) * errors.lsb_radps
    if np.isfinite(errors.range_radps):
        out = np.clip(out, -errors.range_radps, errors.range_radps)
    return out


# ---------------------------------------------------------------------------- a Ferraris session
FERRARIS_BOX_TOML = """
name = "ferraris-box"
description = "one unit in a box on a table: the box turns about the vertical (box_1), its faces by box_2, box_3"

[[joints]]
name = "box"
parent = "world"
segment = "box"
origin = [0.0, 0.0, 0.0]
axes = "yzx"
branch = "plus"

[[units]]
name = "imu"
segment = "box"
position = [0.0, 0.0, 0.0]
"""
"""A unit in a box: ``R_world_unit = Ry(q1) Rz(q2) Rx(q3)``; ``q1`` turns about the vertical."""

_FACE_DEG = {"x_p": (90.0, 0.0), "x_a": (-90.0, 0.0), "y_p": (0.0, 0.0), "y_a": (0.0, 180.0),
             "z_p": (0.0, -90.0), "z_a": (0.0, 90.0)}


@dataclass
class FerrarisMotion:
    """A Ferraris calibration session for :data:`FERRARIS_BOX_TOML`: six static poses (each unit
    axis up, then down; ``hold_s`` each), then a turn of ``turn_deg`` about the vertical with the
    unit's x, y, z up in turn; ``move_s`` minimum-jerk moves between (zero rate and acceleration at
    every key pose).  :meth:`labels` gives imucal's section names (``x_p`` ... ``z_rot``, ``""``
    while moving between poses)."""

    hold_s: float = 3.0
    move_s: float = 1.5
    turn_s: float = 4.0
    turn_deg: float = 360.0
    ndof: int = 3

    def __post_init__(self):
        keys, labels = [(0.0, 0.0, 0.0)], []
        times = [0.0]

        def add(q, dur, label):
            keys.append(q)
            times.append(times[-1] + dur)
            labels.append(label)

        keys[0] = (0.0, *_FACE_DEG["x_p"])
        for i, face in enumerate(_FACE_DEG):
            q = (0.0, *_FACE_DEG[face])
            if i:
                add(q, self.move_s, "")
            add(q, self.hold_s, face)
        q1 = 0.0
        for ax in "xyz":
            face = _FACE_DEG[f"{ax}_p"]
            add((q1, *face), self.move_s, "")
            add((q1, *face), 0.5 * self.hold_s, "")
            q1 += self.turn_deg
            add((q1, *face), self.turn_s, f"{ax}_rot")
            add((q1, *face), 0.5 * self.hold_s, "")
        self._t = np.array(times)
        self._q = np.radians(np.array(keys))
        self._labels = labels

    @property
    def default_duration_s(self) -> float:
        return float(self._t[-1])

    def root(self, t_s):
        return None

    def evaluate(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, float))
        i = np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self._t) - 2)
        T = self._t[i + 1] - self._t[i]
        s = np.clip((t - self._t[i]) / T, 0.0, 1.0)[:, None]
        dq = self._q[i + 1] - self._q[i]
        # minimum jerk: 10 s^3 - 15 s^4 + 6 s^5 and its derivatives
        p = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        dp = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / T[:, None]
        ddp = (60 * s - 180 * s ** 2 + 120 * s ** 3) / T[:, None] ** 2
        return self._q[i] + dq * p, dq * dp, dq * ddp

    def labels(self, t_s) -> np.ndarray:
        """imucal's section label of each time (``""`` while moving between sections)."""
        t = np.atleast_1d(np.asarray(t_s, float))
        i = np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self._labels) - 1)
        return np.asarray(self._labels, dtype=object)[i].astype(str)


def ferraris_model():
    """The body model of :data:`FERRARIS_BOX_TOML`."""
    from ..model.load import model_from_toml
    return model_from_toml(FERRARIS_BOX_TOML, "ferraris-box")
