"""The ``imu`` capture method (methods/imu.py): gyroscope-aided inclination + the chain solver."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from accmocap import ErrorModel, load_model, make_motion, simulate
from accmocap.angles.solve import FLAG_DRIFT
from accmocap.capture.methods import default_method, make_method
from accmocap.capture.pipeline import CapturePipeline, capture
from accmocap.methods.imu import ImuMethodError
from accmocap.model.body import BodyModel
from accmocap.simulate.gyro import GyroErrorModel

ACC = ErrorModel(bias_mg=0, scale_pct=0, misalign_deg=0)   # calibrated accelerometer: noise and ADC only


class _RestThenMove:
    """Still for ``rest_s`` (the filter learns the gyroscope bias), then ``inner`` fades in (minimum jerk)."""

    def __init__(self, inner, rest_s=5.0, ramp_s=2.0):
        self.inner, self.rest_s, self.ramp_s = inner, rest_s, ramp_s
        self.ndof, self.default_duration_s = inner.ndof, 30.0

    def root(self, t):
        return None

    def evaluate(self, t):
        t = np.atleast_1d(np.asarray(t, float))
        q, qd, qdd = self.inner.evaluate(t)
        s = np.clip((t - self.rest_s) / self.ramp_s, 0, 1)[:, None]
        h = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        dh = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / self.ramp_s
        ddh = (60 * s - 180 * s ** 2 + 120 * s ** 3) / self.ramp_s ** 2
        return h * q, dh * q + h * qd, ddh * q + 2 * dh * qd + h * qdd


class _Sines:
    """q_i = A_i sin(2 pi f_i t) + c_i, analytic derivatives."""

    def __init__(self, amp, freq, offset):
        self.a, self.f, self.c = (np.asarray(x, float) for x in (amp, freq, offset))
        self.ndof, self.default_duration_s = len(self.a), 30.0

    def root(self, t):
        return None

    def evaluate(self, t):
        t = np.atleast_1d(np.asarray(t, float))[:, None]
        w = 2 * np.pi * self.f
        return (self.a * np.sin(w * t) + self.c, self.a * w * np.cos(w * t), -self.a * w * w * np.sin(w * t))


def _err_deg(q, q_true):
    return np.degrees((q - q_true + np.pi) % (2 * np.pi) - np.pi)


def _arm_sim(duration_s=30.0, seed=0, gyro_units=None):
    model = load_model("arm")
    motion = _RestThenMove(make_motion("arm-swing", model))
    sim = simulate(model, motion, duration_s=duration_s, rate_hz=100, errors=ACC, gyro=GyroErrorModel(bias_dps=2.0),
                   seed=seed, gyro_units=gyro_units)
    return model, sim


def _yaw_model():
    """A turntable about the vertical (y up) carrying an arm on a horizontal hinge: the yaw hinge is
    invisible to gravity."""
    return BodyModel.build("yaw_arm", [
        {"name": "yaw", "parent": "world", "segment": "base", "origin": [0, 0, 0], "axes": "y", "limits": [[-180, 180]]},
        {"name": "elbow", "parent": "base", "segment": "arm", "origin": [0.1, 0, 0], "axes": "z", "limits": [[-170, 170]]}],
        [{"name": "B", "segment": "base", "position": [0.05, 0, 0]},
         {"name": "A", "segment": "arm", "position": [0.2, 0, 0]}])


def test_imu_follows_the_arm_where_gravity_alone_cannot():
    """Against the simulator's analytic truth (arm swing, uncalibrated gyroscopes with up to 2 deg/s
    bias): after the filter has settled (t > 12 s: 5 s rest, then 7 s, > 2 tau), every DOF within 1.5 deg
    RMS (the filter's floor, 1.5 deg per the error model), where the gravity method is several times worse."""
    model, sim = _arm_sim()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        imu = capture(model, sim.recording, method="imu", rate_sample="instant")
        grav = capture(model, sim.recording, method="gravity")
    late = sim.recording.time_s > 12.0
    e_imu = np.sqrt(np.mean(_err_deg(imu.angles.q_rad, sim.truth.q_rad)[late] ** 2, axis=0))
    e_grav = np.sqrt(np.mean(_err_deg(grav.angles.q_rad, sim.truth.q_rad)[late] ** 2, axis=0))
    assert np.all(e_imu < 1.5), e_imu
    assert e_grav.max() > 3 * e_imu.max(), (e_grav, e_imu)


def test_sd_covers_the_error():
    """The stated sd (filter error model + start-up + bias) covers >= 90 % of samples at 1.96 sd for
    every DOF, over the whole run including the start-up (not falsely confident)."""
    model, sim = _arm_sim(seed=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = capture(model, sim.recording, method="imu", rate_sample="instant")
    z = np.abs(_err_deg(res.angles.q_rad, sim.truth.q_rad)) / np.degrees(res.angles.sd_rad)
    cover = (z < 1.96).mean(axis=0)
    assert np.all(cover >= 0.90), cover


def test_chunked_equals_one_step():
    """Causal: a run split anywhere (state carried) gives the one-step numbers exactly."""
    model, sim = _arm_sim(duration_s=6.0)
    pipe = CapturePipeline(model, method="imu", rate_sample="instant")
    rec = sim.recording
    whole, _ = pipe.step(pipe.init_state(), rec)
    state, parts = pipe.init_state(), []
    cuts = np.sort(np.random.default_rng(2).choice(np.arange(1, len(rec)), 7, replace=False))
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(rec)]):
        tab, state = pipe.step(state, rec.slice(a, b))
        parts.append(tab)
    np.testing.assert_array_equal(np.concatenate([p.q_rad for p in parts]), whole.q_rad)
    np.testing.assert_array_equal(np.concatenate([p.sd_rad for p in parts]), whole.sd_rad)


def test_vertical_hinge_integrated_with_growing_sd_and_flag():
    """A hinge about the vertical: NaN without a start (not observable); with the true start it follows
    the truth, its sd grows with time (bias drift, never shrinks), covers the error, and is flagged
    once above drift_flag_deg."""
    model = _yaw_model()
    motion = _Sines([1.2, 0.8], [0.13, 0.31], [0.3, 0.5])
    sim = simulate(model, motion, duration_s=60, rate_hz=100, errors=ACC, seed=5,
                   gyro=GyroErrorModel(bias_dps=0.5))
    yaw = model.dof_names.index("yaw_1")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        blind = capture(model, sim.recording, method="imu", rate_sample="instant")
        res = capture(model, sim.recording, method="imu", rate_sample="instant",
                      vertical_start_deg={"yaw_1": float(np.degrees(sim.truth.q_rad[0, yaw]))})
    assert np.isnan(blind.angles.q_rad[:, yaw]).all()
    e = np.abs(_err_deg(res.angles.q_rad[:, yaw], sim.truth.q_rad[:, yaw]))
    sd = np.degrees(res.angles.sd_rad[:, yaw])
    assert np.all(np.diff(sd) >= -1e-12)                      # drift only grows without an absolute reference
    assert (e < 1.96 * sd).mean() >= 0.95, (e.max(), sd[-1])
    assert e[:1000].max() < 2.0                               # short-term observable: 0.5 deg/s bias x 10 s < 5 deg
    flags = res.angles.extra["yaw_flags"]
    big = sd > 5.0                                             # drift_flag_deg default
    assert big.any() and np.array_equal((flags & FLAG_DRIFT) > 0, big)


def test_auto_picks_imu_only_where_every_unit_has_a_gyroscope():
    model = load_model("arm")
    acc_only = default_method(model)
    assert acc_only != "imu"
    assert default_method(model, np.ones(len(model.units), bool)) == "imu"
    assert default_method(model, np.r_[False, np.ones(len(model.units) - 1, bool)]) == acc_only
    _, sim_some = _arm_sim(duration_s=3.0, gyro_units=model.unit_names[:1])
    _, sim_all = _arm_sim(duration_s=3.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        some = capture(model, sim_some.recording)                 # auto, not every unit has a gyroscope
        ref = capture(model, sim_some.recording, method=acc_only)
        allg = capture(model, sim_all.recording)
        imu = capture(model, sim_all.recording, method="imu")
    np.testing.assert_array_equal(some.angles.q_rad, ref.angles.q_rad)
    np.testing.assert_array_equal(allg.angles.q_rad, imu.angles.q_rad)


def test_imu_refuses_a_recording_without_gyroscopes_and_bad_options():
    model = load_model("arm")
    m = make_method("imu", model)
    with pytest.raises(ImuMethodError, match="gyroscope"):
        m.step(m.init_state(), np.zeros(2), np.zeros((2, len(model.units), 3)), np.ones((2, len(model.units)), bool))
    with pytest.raises(ImuMethodError, match="tilt_sd_deg"):
        make_method("imu", model, tilt_sd_deg=-1)
    with pytest.raises(ImuMethodError, match="gravity observes it"):
        make_method("imu", model, vertical_start_deg={"elbow_1": 0.0})


def test_broad_imu_capture_against_optical_truth(shared_data):
    """BROAD (one IMU, optical truth) through capture(method="imu"): inclination RMSE in motion within
    1.2x of the project's InclinationFilter alone (the same filter: the chain solver must not add
    error) and below the accelerometer-only gravity method's, on one slow and one fast trial."""
    from accmocap.experiments.broad import inclination_error_deg, load_broad_trial, one_unit_model
    from accmocap.fuse.inclination import InclinationFilter
    from accmocap.io.tables import Recording
    from accmocap.kinematics.forward import joint_rotation
    model = one_unit_model()
    for name in ("02_undisturbed_slow_rotation_B", "06_undisturbed_fast_rotation_A"):
        path = shared_data / "broad" / f"{name}.npz"
        if not path.exists():
            pytest.skip(f"{path} is absent")
        tr = load_broad_trial(path)
        gyr = np.asarray(np.load(path)["imu_gyr"], float)
        t = np.arange(len(gyr)) / tr["rate_hz"]
        rec = Recording(t, tr["acc_g"][:, None, :], model.unit_names, gyr[:, None, :])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ups = {}
            for m in ("imu", "gravity"):
                q = np.nan_to_num(capture(model, rec, method=m).angles.q_rad)
                ups[m] = np.einsum("nji,j->ni", joint_rotation(model.joints[0], q), model.up_world)
        ups["filter"] = InclinationFilter().run(t, tr["acc_g"], gyr)[0]
        mov = tr["movement"]
        rm = {}
        for k, up in ups.items():
            e = inclination_error_deg(up, tr["up_true"])[mov]
            rm[k] = float(np.sqrt(np.nanmean(e ** 2)))
        assert rm["imu"] <= 1.2 * rm["filter"] + 0.05, (name, rm)
        assert rm["imu"] < rm["gravity"], (name, rm)


def test_a_gap_restarts_the_unit_with_the_start_up_sd():
    """A unit that stops sending for 0.3 s: it is left out, its filter restarts after the gap, and the
    sd of the joints it enters jumps back up to the start-up level (then decays), covering the error."""
    from accmocap.io.tables import Recording
    model, sim = _arm_sim(duration_s=20.0, seed=1)
    rec = sim.recording
    f = rec.f_g.copy()
    gap = slice(1500, 1530)                         # t = 15.0-15.3 s, long after the start-up
    ua = [i for i, u in enumerate(model.units) if u.segment == model.joints[0].segment]
    f[gap, ua] = np.nan                             # every unit of the upper arm
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = capture(model, Recording(rec.time_s, f, rec.unit_names, rec.omega_radps), method="imu",
                      rate_sample="instant")
    sd = np.degrees(res.angles.sd_rad)
    # the start-up sd (start_tilt_sd_deg, 30 deg, 0.01 s after the restart) on every DOF the upper arm enters,
    # above the settled sd just before the gap
    assert np.all(sd[1531] > 25.0) and np.all(sd[1531] > sd[1499]), (sd[1531], sd[1499])
    after = slice(1531, 2000)
    z = np.abs(_err_deg(res.angles.q_rad[after], sim.truth.q_rad[after])) / sd[after]
    assert ((z < 1.96).mean(axis=0) >= 0.9).all()
