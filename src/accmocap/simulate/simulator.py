"""The simulator: what real units would record for a model doing a motion."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import MotionError
from ..io.tables import AnglesTable, Recording, write_angles_csv, write_recording_csv
from ..kinematics.forward import sensor_model
from ..model.body import BodyModel
from .errors import IDEAL, ErrorModel, SimulationError, UnitErrors
from .gyro import GyroErrorModel, GyroErrors, gyro_readings, gyro_rng
from .motions import Motion

__all__ = ["Simulation", "simulate", "true_model"]


@dataclass
class Simulation:
    """recording: what the units read; truth: the true joint angles at the recording's times;
    errors: the true per-unit errors used; ideal_f_g: (N,K,3) readings without any error;
    gyro_errors: per unit, the true gyroscope errors, or None for a unit without a gyroscope (None
    altogether when no unit has one); ideal_omega_radps: (N,K,3) the angular velocity each unit's
    nominal frame turns at (no error), or None."""

    recording: Recording
    truth: AnglesTable
    errors: list[UnitErrors]
    ideal_f_g: np.ndarray
    seed: int | None
    gyro_errors: list[GyroErrors | None] | None = None
    ideal_omega_radps: np.ndarray | None = None

    def write(self, out_dir: str | Path) -> dict[str, Path]:
        d = Path(out_dir)
        d.mkdir(parents=True, exist_ok=True)
        paths = {"recording": d / "recording.csv", "truth": d / "truth.csv", "errors": d / "errors.json"}
        write_recording_csv(paths["recording"], self.recording)
        write_angles_csv(paths["truth"], self.truth)
        paths["errors"].write_text(json.dumps({
            "format": "accmocap-sim-errors", "version": 1, "seed": self.seed,
            "units": {n: self._unit_dict(k, e) for k, (n, e) in enumerate(zip(self.recording.unit_names,
                                                                                 self.errors))},
        }, indent=2))
        return paths

    def _unit_dict(self, k: int, e: UnitErrors) -> dict:
        d = e.to_dict()
        if self.gyro_errors is not None and self.gyro_errors[k] is not None:
            d["gyro"] = self.gyro_errors[k].to_dict()
        return d


def true_model(model: BodyModel, errors: list[UnitErrors]) -> BodyModel:
    """The model as the units really sit: positions plus position error, rotations times R_attach."""
    units = []
    for u, e in zip(model.units, errors):
        units.append({"name": u.name, "segment": u.segment, "position": (u.position_m + e.position_error_m).tolist(),
                      "rotation": (u.R_segment_unit @ e.R_attach).tolist()})
    return model.replace_units(units)


def simulate(model: BodyModel, motion: Motion, duration_s: float | None = None, rate_hz: float = 100.0,
             errors: ErrorModel | list[UnitErrors] = IDEAL, seed: int | None = 0,
             gyro: GyroErrorModel | list[GyroErrors | None] | None = None,
             gyro_units: list[str] | None = None) -> Simulation:
    """Simulate the readings of every unit of ``model`` during ``motion``.

    Parameters
    ----------
    duration_s : length in seconds (default: the motion's natural length).
    rate_hz : sampling rate, Hz.
    errors : an :class:`ErrorModel` (drawn per unit from ``seed``) or explicit per-unit errors.
    gyro : None (accelerometers only, as before), a :class:`~accmocap.simulate.gyro.GyroErrorModel`
        (drawn per unit from a generator of its own, so the accelerometer readings of ``seed`` do not
        change) or explicit per-unit :class:`~accmocap.simulate.gyro.GyroErrors` (None: no gyroscope).
    gyro_units : with a gyro model, the names of the units that carry a gyroscope (default: all).
    """
    if motion.ndof != model.ndof:
        raise MotionError(f"motion has {motion.ndof} DOF, model '{model.name}' has {model.ndof}")
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise MotionError(f"rate_hz must be a positive number of samples per second, got {rate_hz!r}")
    if duration_s is not None and not (np.isfinite(duration_s) and duration_s > 0):
        raise MotionError(f"duration_s must be a positive number of seconds, got {duration_s!r}")
    rng = np.random.default_rng(seed)
    unit_errors = errors.draw(len(model.units), rng) if isinstance(errors, ErrorModel) else list(errors)
    T = motion.default_duration_s if duration_s is None else float(duration_s)
    n = max(int(round(T * rate_hz)), 1)
    t = np.arange(n) / rate_hz
    q, qd, qdd = motion.evaluate(t)
    truth = AnglesTable(t, q, model.dof_names)
    ideal_sk = sensor_model(model, q, qd, qdd, *(_root(motion, t)))
    ideal = ideal_sk.f_unit_g
    real = true_model(model, unit_errors)
    offsets = {e.time_offset_s for e in unit_errors}
    if offsets == {0.0}:
        sk = sensor_model(real, q, qd, qdd, *(_root(motion, t)))
        f_true, omega_true = sk.f_unit_g, sk.omega_unit_radps
    else:
        f_true = np.empty((n, len(model.units), 3))
        omega_true = np.empty_like(f_true)
        for k, e in enumerate(unit_errors):
            tk = t + e.time_offset_s
            sk = sensor_model(real, *motion.evaluate(tk), *(_root(motion, tk)))
            f_true[:, k], omega_true[:, k] = sk.f_unit_g[:, k], sk.omega_unit_radps[:, k]
    f = np.empty_like(f_true)
    for k, e in enumerate(unit_errors):
        fk = f_true[:, k] @ e.K.T + e.bias_g
        fk = fk + rng.standard_normal(fk.shape) * e.noise_sd_g
        if e.lsb_g > 0:
            fk = np.round(fk / e.lsb_g) * e.lsb_g
        if np.isfinite(e.range_g):
            fk = np.clip(fk, -e.range_g, e.range_g)
        f[:, k] = fk
    if gyro is None:
        return Simulation(Recording(t, f, model.unit_names), truth, unit_errors, ideal, seed)
    gyro_errors = _gyro_errors(model, gyro, gyro_units, seed)
    omega = np.full_like(f, np.nan)
    grng = gyro_rng(seed)
    for k, ge in enumerate(gyro_errors):
        if ge is not None:
            omega[:, k] = gyro_readings(omega_true[:, k], f_true[:, k], t, ge, grng)
    has = np.array([ge is not None for ge in gyro_errors])
    return Simulation(Recording(t, f, model.unit_names, omega, has), truth, unit_errors, ideal, seed,
                      gyro_errors, ideal_sk.omega_unit_radps)


def _gyro_errors(model: BodyModel, gyro, gyro_units, seed) -> list[GyroErrors | None]:
    k = len(model.units)
    if isinstance(gyro, GyroErrorModel):
        names = model.unit_names if gyro_units is None else list(gyro_units)
        unknown = [u for u in names if u not in model.unit_names]
        if unknown:
            raise SimulationError(f"gyro_units: {', '.join(unknown)} not units of model '{model.name}' "
                              f"(units: {', '.join(model.unit_names)})")
        drawn = gyro.draw(k, gyro_rng(None if seed is None else int(seed) + 1))
        return [d if u in names else None for u, d in zip(model.unit_names, drawn)]
    out = list(gyro)
    if len(out) != k:
        raise SimulationError(f"gyro: {len(out)} per-unit gyroscope errors for the {k} units of model '{model.name}'")
    return out


def _root(motion: Motion, t):
    r = motion.root(t)
    if r is None:
        return (None, None)
    p, a = r
    return (a, p)
