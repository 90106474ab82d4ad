"""Simulation with soft-tissue wobble: a unit strapped on skin rocks a little on its segment.

Wobble is modelled as a small oscillating rotation of each unit about its own centre,
``R_wobble(t) = exp([a sin(2 pi f t + phi) e]x)`` (amplitude ``a``, frequency ``f``, phase
``phi`` and axis ``e`` drawn per unit).  Turning about its own centre does not accelerate the
unit, so its specific force is the same vector seen in a rocked frame: the reading becomes
``reading = clip(quantise(K R_wobble(t)^T f_true + b + noise))`` -- the simulator's reading model
(:mod:`accmocap.simulate.errors`) with the wobble inserted before the sensor's own errors.  (The
small angular velocity of the rocking itself is ignored by accelerometers, which do not sense it.)

With ``gyro`` (a :class:`~accmocap.simulate.gyro.GyroErrorModel`), each unit also reads its angular
velocity, rad/s in its rocked frame: ``R_wobble^T omega_true + theta'(t) e`` (the body rate of a
rotation about a fixed axis ``e`` by ``theta(t) = a sin(2 pi f t + phi)`` is exactly ``theta' e``),
then the simulator's gyroscope errors (:func:`accmocap.simulate.gyro.gyro_readings`, drawn as
:func:`~accmocap.simulate.simulate` draws them for the same seed).

The simulator's API is unchanged: :func:`simulate_with_wobble` calls
:func:`accmocap.simulate.simulate` with error-free readout (no noise, no quantisation, no range)
to get ``K f_true + b``, recovers ``f_true``, applies the wobble, then the noise, quantisation and
range of the same drawn :class:`UnitErrors`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from ..io.tables import Recording
from ..model.body import BodyModel
from ..simulate import ErrorModel, Simulation, simulate
from ..simulate.gyro import GYRO_IDEAL, GyroErrorModel, gyro_readings, gyro_rng
from ..simulate.motions import Motion

__all__ = ["Wobble", "simulate_with_wobble"]


@dataclass(frozen=True)
class Wobble:
    """Soft-tissue wobble sizes: amplitude up to ``amplitude_deg`` (drawn in [0.5, 1] of it per
    unit), frequency drawn in ``freq_hz`` (Hz)."""

    amplitude_deg: float = 0.5
    freq_hz: tuple[float, float] = (3.0, 6.0)

    def draw(self, n_units: int, rng: np.random.Generator):
        axes = rng.normal(size=(n_units, 3))
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        amp = np.radians(self.amplitude_deg) * rng.uniform(0.5, 1.0, n_units)
        f = rng.uniform(*self.freq_hz, n_units)
        phase = rng.uniform(0, 2 * np.pi, n_units)
        return axes, amp, f, phase


def simulate_with_wobble(model: BodyModel, motion: Motion, duration_s: float | None, rate_hz: float,
                         errors: ErrorModel, wobble: Wobble | None, seed: int = 0,
                         gyro: GyroErrorModel | None = None) -> Simulation:
    """Like :func:`accmocap.simulate.simulate`, plus wobble (``None``: none); ``gyro``: also
    gyroscope readings with these errors (None: accelerometers only)."""
    rng = np.random.default_rng(seed)
    unit_errors = errors.draw(len(model.units), rng)
    clean = [replace(e, noise_sd_g=np.zeros(3), lsb_g=0.0, range_g=float("inf")) for e in unit_errors]
    # with gyroscopes, error-free ones first: their reading is the true rate of the (unrocked) unit
    sim = simulate(model, motion, duration_s=duration_s, rate_hz=rate_hz, errors=clean, seed=seed,
                   gyro=None if gyro is None else GYRO_IDEAL)
    t = sim.recording.time_s
    f = np.empty_like(sim.recording.f_g)
    omega = None if gyro is None else np.empty_like(f)
    gyro_errors = None if gyro is None else gyro.draw(len(model.units), gyro_rng(int(seed) + 1))
    grng = None if gyro is None else gyro_rng(seed)
    wob = wobble.draw(len(model.units), rng) if wobble is not None else None
    for k, e in enumerate(unit_errors):
        f_true = np.linalg.solve(e.K, (sim.recording.f_g[:, k] - e.bias_g).T).T     # (N, 3) unit frame
        w_true = None if gyro is None else sim.recording.omega_radps[:, k]         # (N, 3) rad/s, unit frame
        if wob is not None:
            axis, amp, fr, ph = (w[k] for w in wob)
            R = Rotation.from_rotvec((amp * np.sin(2 * np.pi * fr * t + ph))[:, None] * axis).as_matrix()
            f_true = np.einsum("nji,nj->ni", R, f_true)                                  # R_wobble^T f
            if w_true is not None:
                rate = amp * 2 * np.pi * fr * np.cos(2 * np.pi * fr * t + ph)              # theta'(t), rad/s
                w_true = np.einsum("nji,nj->ni", R, w_true) + rate[:, None] * axis
        fk = f_true @ e.K.T + e.bias_g + rng.standard_normal(f_true.shape) * e.noise_sd_g
        if e.lsb_g > 0:
            fk = np.round(fk / e.lsb_g) * e.lsb_g
        if np.isfinite(e.range_g):
            fk = np.clip(fk, -e.range_g, e.range_g)
        f[:, k] = fk
        if omega is not None:
            omega[:, k] = gyro_readings(w_true, f_true, t, gyro_errors[k], grng)
    if omega is None:
        return Simulation(Recording(t, f, model.unit_names), sim.truth, unit_errors, sim.ideal_f_g, seed)
    rec = Recording(t, f, model.unit_names, omega, np.ones(len(model.units), bool))
    return Simulation(rec, sim.truth, unit_errors, sim.ideal_f_g, seed, gyro_errors, sim.ideal_omega_radps)
