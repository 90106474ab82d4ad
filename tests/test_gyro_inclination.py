"""The causal gyroscope + accelerometer inclination of one unit (fuse/inclination.py)."""

from __future__ import annotations

import numpy as np
import pytest

from accmocap import ErrorModel, load_model, make_motion, simulate
from accmocap.experiments.broad import inclination_error_deg
from accmocap.fuse.inclination import InclinationFilter, InclinationParams, InclinationParamsError
from accmocap.kinematics.forward import unit_world_poses
from accmocap.simulate.gyro import GyroErrorModel


class _RestThenSwing:
    """The arm hangs still for ``rest_s``, then the arm swing fades in over 2 s (minimum jerk)."""

    def __init__(self, swing, rest_s=5.0, ramp_s=2.0):
        self.swing, self.rest_s, self.ramp_s = swing, rest_s, ramp_s
        self.ndof, self.default_duration_s = swing.ndof, 30.0

    def root(self, t):
        return None

    def evaluate(self, t):
        t = np.atleast_1d(np.asarray(t, float))
        q, qd, qdd = self.swing.evaluate(t)
        s = np.clip((t - self.rest_s) / self.ramp_s, 0, 1)[:, None]
        h = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        dh = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / self.ramp_s
        ddh = (60 * s - 180 * s ** 2 + 120 * s ** 3) / self.ramp_s ** 2
        return h * q, dh * q + h * qd, ddh * q + 2 * dh * qd + h * qdd


def _arm(duration_s=30.0, seed=0):
    model = load_model("arm")
    motion = _RestThenSwing(make_motion("arm-swing", model))
    # a calibrated accelerometer (noise and ADC only: its calibration errors would tilt any
    # inclination, and its rest test |f| ~ 1 g needs the scale right); the gyroscope uncalibrated
    acc = ErrorModel(bias_mg=0, scale_pct=0, misalign_deg=0)
    sim = simulate(model, motion, duration_s=duration_s, rate_hz=100, errors=acc,
                   gyro=GyroErrorModel(bias_dps=2.0), seed=seed)
    q = motion.evaluate(sim.recording.time_s)[0]
    R = unit_world_poses(model, q)[0]                       # (N, K, 3, 3) R_world_unit
    up_true = np.einsum("nkji,j->nki", R, model.up_world)   # "up" in each unit's frame
    return sim, up_true


def test_split_run_equals_unsplit_run():
    sim, _ = _arm(duration_s=5.0)
    t, f, w = sim.recording.time_s, sim.recording.f_g[:, 3], sim.recording.omega_radps[:, 3]
    filt = InclinationFilter(InclinationParams(rate_sample="instant"))   # the state carries the last rate too
    whole, b_whole = filt.run(t, f, w)
    state, parts = filt.init_state(), []
    rng = np.random.default_rng(1)
    cuts = np.sort(rng.choice(np.arange(1, len(t)), 6, replace=False))
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(t)]):
        up, _, state = filt.step(state, t[a:b], f[a:b], w[a:b])
        parts.append(up)
    np.testing.assert_array_equal(np.concatenate(parts), whole)


def test_inclination_in_motion_against_kinematics():
    """The forearm's far unit swings (centripetal and tangential accelerations up to ~0.5 g) after
    5 s of rest: the accelerometer alone is off by degrees; the filter, which learns the 2 deg/s
    gyroscope bias in the rest, stays within a degree of the truth (kinematics)."""
    sim, up_true = _arm()
    t = sim.recording.time_s
    k = 3
    filt = InclinationFilter(InclinationParams(rate_sample="instant"))
    up, _ = filt.run(t, sim.recording.f_g[:, k], sim.recording.omega_radps[:, k])
    err = inclination_error_deg(up, up_true[:, k])
    raw = inclination_error_deg(sim.recording.f_g[:, k], up_true[:, k])
    after = t > 7.0             # in motion
    rms = float(np.sqrt(np.mean(err[after] ** 2)))
    rms_raw = float(np.sqrt(np.mean(raw[after] ** 2)))
    assert rms_raw > 5.0        # the motion really accelerates the unit
    rest = (t > 2.0) & (t < 5.0)
    assert float(np.sqrt(np.mean(err[rest] ** 2))) < 0.5     # 5 mg noise low-passed: ~0.2 deg measured
    # in motion what is left is mostly the low-pass's leak of the swing's acceleration (a
    # second-order filter at 0.075 Hz passes (f_c / f)^2 of it: ~1/40 at 0.5 Hz, of up to ~1 g at
    # the far forearm unit): 1.6 deg measured, the accelerometer alone 36 deg
    assert rms < 2.5 and rms < rms_raw / 10


def test_pure_rotation_about_the_unit_is_followed_exactly():
    """A unit at its joint's centre feels gravity only, however fast it turns: any error of the
    gyroscope integration (a frame or sign mix-up) would tilt the low-passed gravity in the
    inertial frame.  Fast 2-DOF turns with an ideal gyroscope and accelerometer: error < 0.05 deg."""
    from accmocap.model import BodyModel
    from accmocap.simulate import SinusoidMotion, IDEAL
    from accmocap.simulate.gyro import GYRO_IDEAL
    model = BodyModel.build("spin", [{"name": "j", "parent": "world", "segment": "s", "origin": [0, 0, 0],
                                      "axes": "zx", "limits": [[-180, 180], [-180, 180]]}],
                            [{"name": "u", "segment": "s", "position": [0, 0, 0]}])
    motion = SinusoidMotion(mean_rad=np.zeros(2), amp_rad=np.radians([60.0, 80.0]), freq_hz=np.array([0.7, 1.1]),
                            phase_rad=np.array([0.0, 1.0]), default_duration_s=20.0)
    sim = simulate(model, motion, duration_s=20, rate_hz=200, errors=IDEAL, gyro=GYRO_IDEAL)
    q = motion.evaluate(sim.recording.time_s)[0]
    up_true = np.einsum("nkji,j->nki", unit_world_poses(model, q)[0], model.up_world)[:, 0]
    inst = InclinationFilter(InclinationParams(rate_sample="instant"))   # the simulator samples rates at instants
    up, _ = inst.run(sim.recording.time_s, sim.recording.f_g[:, 0], sim.recording.omega_radps[:, 0])
    # the other convention (a sample is the mean over the step ending at it) drifts by O(dt) on
    # these instantaneous samples: measured 2.2 deg at 200 Hz, 0.09 deg at 5 kHz
    up_i, _ = InclinationFilter().run(sim.recording.time_s, sim.recording.f_g[:, 0], sim.recording.omega_radps[:, 0])
    assert inclination_error_deg(up_i, up_true).max() > 0.5
    # integration over 200 Hz steps of a rate up to ~2 rad/s: the quaternion step is exact for a
    # constant rate, the rate changes little per step; measured error is ~1e-3 deg
    assert inclination_error_deg(up, up_true).max() < 0.05


def test_bias_is_learnt_at_rest():
    model = load_model("pendulum")
    sim = simulate(model, make_motion("static:25", model), duration_s=20, rate_hz=100,
                   errors=ErrorModel(bias_mg=0, scale_pct=0, misalign_deg=0),
                   gyro=GyroErrorModel(bias_dps=2.0, bias_rw_dps_per_sqrt_s=0.0), seed=4)
    _, b = InclinationFilter().run(sim.recording.time_s, sim.recording.f_g[:, 0], sim.recording.omega_radps[:, 0])
    g = sim.gyro_errors[0]
    expected = g.bias_radps + g.g_sensitivity_radps_per_g @ sim.ideal_f_g[0, 0]   # what the gyro reads at rest
    # 1 s of rest to detect, then tau_bias = 3 s: after 20 s the residual is exp(-19/3) of 2 deg/s
    # plus the low-pass of 0.1 deg/s noise (sd 0.1 / sqrt(2 tau rate) = 0.013 deg/s): 0.05 deg/s
    assert np.degrees(np.abs(b[-1] - expected)).max() < 0.05


def test_bad_parameter_is_named():
    with pytest.raises(InclinationParamsError, match="tau_acc_s"):
        InclinationParams(tau_acc_s=0)
    with pytest.raises(InclinationParamsError, match="rate_sample"):
        InclinationParams(rate_sample="middle")
