"""Sensor error models: what real units add to the ideal specific force.

Per unit (all switchable, all drawn from a seeded generator):

* white noise per axis (``noise_sd_g``), bias (``bias_g``), scale factor (``scale``);
* axis misalignment ``Psi_s`` from six small angles (seed eq. 21-24):
  x axis ``Ry(phi_x) Rz(gamma_x) x0``, y axis ``Rx(phi_y) Rz(gamma_y) y0``, z axis ``Rx(phi_z) Ry(gamma_z) z0``;
* mounting rotation ``R_attach`` (seed eq. 27-28): the unit really sits at ``R_segment_unit @ R_attach``;
* error in the assumed unit position (the unit really sits at ``position + position_error_m``);
* range saturation (``range_g``), ADC quantisation (``lsb_g``), a time offset between units.

The reading model is ``reading = clip(quantise(K f_ideal + b + noise))`` with ``K = diag(scale) Psi_s^T``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..errors import AccmocapError
from ..errors import SimulationError  # noqa: F401 (defined in errors.py, importable here too)
from ..kinematics.rotations import axis_rotation, rotation_from_rpy_deg

__all__ = ["UnitErrors", "ErrorModel", "SimulationError", "psi_from_angles", "IDEAL", "REALISTIC"]


def psi_from_angles(angles_rad) -> np.ndarray:
    """``Psi_s`` (3, 3): columns are the real sensing axes (seed eq. 24).

    angles_rad : ``[phi_x, gamma_x, phi_y, gamma_y, phi_z, gamma_z]`` in radians.
    """
    px, gx, py, gy, pz, gz = np.asarray(angles_rad, float)
    e = np.eye(3)
    x = axis_rotation("y", px) @ axis_rotation("z", gx) @ e[0]
    y = axis_rotation("x", py) @ axis_rotation("z", gy) @ e[1]
    z = axis_rotation("x", pz) @ axis_rotation("y", gz) @ e[2]
    return np.column_stack([x, y, z])


@dataclass
class UnitErrors:
    """The true errors of one simulated unit (written to ``errors.json``)."""

    noise_sd_g: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bias_g: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    misalignment_rad: np.ndarray = field(default_factory=lambda: np.zeros(6))
    attach_rpy_deg: np.ndarray = field(default_factory=lambda: np.zeros(3))
    position_error_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    range_g: float = float("inf")
    lsb_g: float = 0.0
    time_offset_s: float = 0.0

    @property
    def K(self) -> np.ndarray:
        """``diag(scale) Psi_s^T``: reading = K ideal + b."""
        return np.diag(self.scale) @ psi_from_angles(self.misalignment_rad).T

    @property
    def R_attach(self) -> np.ndarray:
        return rotation_from_rpy_deg(self.attach_rpy_deg)

    def to_dict(self) -> dict:
        d = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(self).items()}
        d["K"] = self.K.tolist()
        d["R_attach"] = self.R_attach.tolist()
        d["range_g"] = None if not np.isfinite(self.range_g) else self.range_g
        return d


@dataclass(frozen=True)
class ErrorModel:
    """Sizes of each error source; :meth:`draw` turns them into per-unit :class:`UnitErrors`.

    Bias, scale, misalignment, mounting, position and time offset are drawn uniformly in
    ``[-size, +size]`` per component.  Zero switches a source off.
    """

    noise_mg: float = 5.0
    bias_mg: float = 20.0
    scale_pct: float = 2.0
    misalign_deg: float = 1.0
    attach_deg: float = 0.0
    position_error_mm: float = 0.0
    range_g: float = 5.0
    adc_bits: int = 12
    time_offset_ms: float = 0.0

    def __post_init__(self):
        for name in ("noise_mg", "bias_mg", "scale_pct", "misalign_deg", "attach_deg", "position_error_mm",
                     "range_g", "adc_bits", "time_offset_ms"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise SimulationError(f"error size {name} must be a finite number >= 0 (0 switches it off), got {v!r}")
        if self.adc_bits and not self.range_g:
            raise SimulationError(
                f"ADC quantisation ({self.adc_bits} bits) needs a measurement range: give range_g (--range-g) "
                "or switch quantisation off with adc_bits = 0 (--adc-bits 0)")

    @classmethod
    def from_options(cls, ideal: bool = False, **sizes) -> "ErrorModel":
        """CLI-style: ``ideal`` switches every source off; sizes that are not None override."""
        base = IDEAL if ideal else REALISTIC
        return replace(base, **{k: v for k, v in sizes.items() if v is not None})

    def draw(self, n_units: int, rng: np.random.Generator) -> list[UnitErrors]:
        # Every source is drawn whether it is on or not (size 0 gives zeros), so switching one source
        # on or off leaves the values of the others, for the same seed, unchanged.
        out = []
        for _ in range(n_units):
            u = lambda size, n: float(size) * rng.uniform(-1.0, 1.0, n) + 0.0  # noqa: E731
            rng_g = float(self.range_g) if self.range_g and self.range_g > 0 else float("inf")
            lsb = (2 * rng_g / 2 ** self.adc_bits) if (self.adc_bits and np.isfinite(rng_g)) else 0.0
            out.append(UnitErrors(
                noise_sd_g=np.full(3, self.noise_mg / 1000.0),
                bias_g=u(self.bias_mg / 1000.0, 3),
                scale=1.0 + u(self.scale_pct / 100.0, 3),
                misalignment_rad=np.radians(u(self.misalign_deg, 6)),
                attach_rpy_deg=u(self.attach_deg, 3),
                position_error_m=u(self.position_error_mm / 1000.0, 3),
                range_g=rng_g,
                lsb_g=lsb,
                time_offset_s=float(u(self.time_offset_ms / 1000.0, 1)[0]),
            ))
        return out


IDEAL = ErrorModel(noise_mg=0, bias_mg=0, scale_pct=0, misalign_deg=0, attach_deg=0, position_error_mm=0,
                   range_g=0, adc_bits=0, time_offset_ms=0)
"""Every error source off."""

REALISTIC = ErrorModel()
"""A low-cost MEMS unit (ADXL-class, +-5 g, 12-bit): 5 mg noise, +-20 mg bias, +-2 % scale, +-1 deg misalignment."""

