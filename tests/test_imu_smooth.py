"""The imu method's offline smoother (ImuMethod.smooth, InclinationFilter.smooth; CapturePipeline smooth=True,
``capture --method imu --smooth``) against the simulator's truth, its sd, its errors, and BROAD."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from accmocap import ErrorModel, load_model, make_motion, simulate
from accmocap.capture.pipeline import CapturePipeline
from accmocap.experiments.broad import inclination_error_deg
from accmocap.fuse.inclination import InclinationFilter, InclinationParams
from accmocap.io.tables import Recording
from accmocap.methods.imu import ImuMethodError
from accmocap.simulate.gyro import GyroErrorModel

ACC = ErrorModel(bias_mg=0, scale_pct=0, misalign_deg=0)   # calibrated accelerometer: noise and ADC only
PERFECT_GYRO = dict(noise_dps=0.0, bias_dps=0.0, bias_rw_dps_per_sqrt_s=0.0, scale_pct=0.0, misalign_deg=0.0,
                    acc_gyro_deg=0.0, g_sens_dps_per_g=0.0)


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


def _err_deg(q, q_true):
    return np.degrees((q - q_true + np.pi) % (2 * np.pi) - np.pi)


def _arm(seed=0, gyro=None, duration_s=30.0):
    model = load_model("arm")
    sim = simulate(model, _RestThenMove(make_motion("arm-swing", model)), duration_s=duration_s, rate_hz=100,
                   errors=ACC, gyro=gyro or GyroErrorModel(bias_dps=2.0), seed=seed)
    return model, sim


def _both(model, rec, **opts):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        causal = CapturePipeline(model, method="imu", rate_sample="instant", **opts).run(rec)
        smooth = CapturePipeline(model, method="imu", rate_sample="instant", smooth=True, **opts).run(rec)
    return causal, smooth


def test_smoother_beats_the_causal_filter_against_the_simulators_truth():
    """Arm swing after 5 s of rest, uncalibrated gyroscopes (up to 2 deg/s bias, 1 % scale, 0.5 deg
    misalignment, as GyroErrorModel): the joint angles' RMSE over all DOFs and the whole run (start-up
    included) is at most 0.8x the causal filter's (measured: 0.155 vs 0.275 deg at seed 0; 0.30 vs 0.36
    at seed 5).  With an ideal gyroscope, where what is left is the low-pass's leak of the swing's
    acceleration (the causal second-order filter passes ~(f_c/f)^2 of it, the forward-backward one
    ~(f_c/f)^4), every DOF is at least 2x better (measured 0.05 vs 0.18 deg)."""
    for gyro, per_dof in ((None, False), (GyroErrorModel(**PERFECT_GYRO), True)):
        model, sim = _arm(seed=0, gyro=gyro)
        causal, smooth = _both(model, sim.recording)
        e_c = _err_deg(causal.angles.q_rad, sim.truth.q_rad)
        e_s = _err_deg(smooth.angles.q_rad, sim.truth.q_rad)
        assert np.isfinite(e_s).all()
        rc, rs = np.sqrt(np.mean(e_c ** 2)), np.sqrt(np.mean(e_s ** 2))
        assert rs < 0.8 * rc, (rs, rc)
        if per_dof:
            rc_d, rs_d = np.sqrt(np.mean(e_c ** 2, axis=0)), np.sqrt(np.mean(e_s ** 2, axis=0))
            assert np.all(rs_d < 0.5 * rc_d), (rs_d, rc_d)


def test_smoother_sd_covers_its_errors():
    """The smoother's sd covers >= 90 % of its errors at 1.96 sd for every DOF over the whole run, on three
    seeds (measured: 100 % for every DOF and seed; the sd, median 1.8-2.5 deg, keeps the causal error
    model's 1.5 deg floor, so it is conservative, not tight: errors are 0.04-0.8 deg RMS); and its
    median per DOF is not above the causal filter's (the smoother has at least the same data; the
    solver's sd also depends on the angles, so sample by sample it may differ either way)."""
    for seed in (0, 3, 5):
        model, sim = _arm(seed=seed)
        causal, smooth = _both(model, sim.recording)
        z = np.abs(_err_deg(smooth.angles.q_rad, sim.truth.q_rad)) / np.degrees(smooth.angles.sd_rad)
        cover = (z < 1.96).mean(axis=0)
        assert np.all(cover >= 0.90), (seed, cover)
        assert np.all(np.median(smooth.angles.sd_rad, axis=0) <= np.median(causal.angles.sd_rad, axis=0)), seed


def test_zero_phase_kernel_has_no_lag_from_a_drifting_frame():
    """A unit at rest, tilted 20 deg, gyroscope reading zero but told a wrong bias of 0.5 deg/s about a
    horizontal axis: the integrated frame drifts at 0.5 deg/s.  A causal second-order low-pass of
    time constant tau lags a ramp by sqrt(2) tau (its group delay at DC), here 2.1 deg; the
    forward-backward pass has no lag, so in the middle of the run (far from its ends) the error stays
    below 0.1 deg (second order in the drift only).  The kernel with the right bias (zero) is exact."""
    n, rate = 6001, 100.0
    t = np.arange(n) / rate
    tilt = np.radians(20.0)
    up = np.array([0.0, np.sin(tilt), np.cos(tilt)])
    f = np.tile(up, (n, 1))
    w = np.zeros((n, 3))
    filt = InclinationFilter(InclinationParams(tau_acc_s=3.0))
    np.testing.assert_allclose(filt.smooth(t, f, w, np.zeros((n, 3))), f, atol=1e-12)
    bias = np.tile([np.radians(0.5), 0.0, 0.0], (n, 1))       # the frame drifts at -0.5 deg/s about x
    err = inclination_error_deg(filt.smooth(t, f, w, bias), f)
    mid = (t > 15) & (t < 45)
    lag_causal = np.sqrt(2) * 3.0 * 0.5
    assert err[mid].max() < 0.1, err[mid].max()
    assert err[mid].max() < lag_causal / 20


def test_a_turn_between_two_rests_with_interval_rates():
    """Interval rates (a sample is the mean rate over the step ending at it, exact here), ideal
    accelerometer, a gyroscope bias of (0.3, -0.2, 0.1) deg/s: a unit at its joint's centre turns
    0 -> 80 -> 0 deg about a horizontal axis between 4 s rests.  The bias is measured at the rests
    (the mean rate over each quiet stretch) and the zero-phase low-pass has no lag, so in the middle
    of the run (the turn, 4-16 s) the smoother is within 0.05 deg (measured 0.024) where the causal filter is off by
    ~0.8 deg (lag).  At the run's two ends it is within 0.3 deg (measured 0.06 and 0.24): the turn's
    gentle start and end (rates below the rest test's thresholds for ~0.3 s) pass for rest, bias the
    rest's mean by ~0.02-0.05 deg/s, and at an end of the run the low-pass is one-sided again and lags
    that drift (sqrt(2) tau times it)."""
    from accmocap.model.body import BodyModel
    model = BodyModel.build("turn", [{"name": "j", "parent": "world", "segment": "s", "origin": [0, 0, 0],
                                      "axes": "x", "limits": [[-180, 180]]}],
                            [{"name": "U", "segment": "s", "position": [0, 0, 0]}])
    rate = 100.0
    t = np.arange(int(20 * rate) + 1) / rate
    # rest 4 s, turn 0 -> 80 deg -> 0 (smooth), rest 4 s
    s = np.clip((t - 4.0) / 12.0, 0, 1)
    ang = np.radians(80.0) * np.sin(np.pi * s) ** 2
    R = np.stack([np.stack([np.ones_like(ang), 0 * ang, 0 * ang], -1),
                  np.stack([0 * ang, np.cos(ang), -np.sin(ang)], -1),
                  np.stack([0 * ang, np.sin(ang), np.cos(ang)], -1)], 1)      # R_world_unit about x
    up_unit = np.einsum("nji,j->ni", R, model.up_world)
    # the interval sample: the mean rate over the step ending at it (exact for a rotation about a fixed axis)
    w = np.zeros((len(t), 3))
    w[1:, 0] = np.diff(ang) * rate
    w += np.radians([0.3, -0.2, 0.1])                        # a constant bias, learnt at the rests
    rec = Recording(t, up_unit[:, None, :], ["U"], w[:, None, :])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = CapturePipeline(model, method="imu", smooth=True).run(rec)
        causal = CapturePipeline(model, method="imu").run(rec)
    err = np.abs(_err_deg(res.angles.q_rad[:, 0], ang))
    err_c = np.abs(_err_deg(causal.angles.q_rad[:, 0], ang))
    mid = (t >= 4.0) & (t <= 16.0)                           # the turn
    assert err[mid].max() < 0.05 and err_c[mid].max() > 10 * err[mid].max(), (err[mid].max(), err_c[mid].max())
    assert err.max() < 0.3, err.max()


def test_smooth_refusals():
    """smooth=True on a method without a smoother raises the existing error; the imu smoother without
    gyroscopes says so; a smoothing pipeline refuses to stream."""
    from accmocap.capture.methods import MethodError
    model = load_model("arm")
    with pytest.raises(MethodError, match="no offline smoother"):
        CapturePipeline(model, method="gravity", smooth=True)
    k = len(model.units)
    pipe = CapturePipeline(model, method="imu", smooth=True)
    rec = Recording(np.arange(5) / 100.0, np.tile([0.0, 1.0, 0.0], (5, k, 1)), model.unit_names)
    with pytest.raises(ImuMethodError, match="gyroscope"):
        pipe.run(rec)
    with pytest.raises(Exception, match="whole recording"):
        pipe.step(pipe.init_state(), rec)


def test_cli_capture_imu_smooth_equals_the_pipeline(tmp_path):
    """``accmocap capture MODEL REC --method imu --smooth`` writes the smoother's angles (to the CSV's
    decimals) and records the option; ``--method gravity --smooth`` is still refused (exit 2)."""
    from accmocap.cli import main
    from accmocap.io.tables import read_angles_csv, read_recording_csv
    model, sim = _arm(seed=2, duration_s=12.0)
    sim.write(tmp_path / "s")
    rec_path = str(tmp_path / "s" / "recording.csv")
    out = tmp_path / "c"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["capture", "arm", rec_path, "--out", str(out), "--method", "imu", "--smooth",
                     "--noise-mg", "5"]) == 0
        rec = read_recording_csv(rec_path, model)
        assert rec.omega_radps is not None
        ref = CapturePipeline(model, method="imu", smooth=True,
                              noise_cov_g2={u: np.eye(3) * 25e-6 for u in model.unit_names}).run(rec)
        causal = CapturePipeline(model, method="imu").run(rec)
    got = read_angles_csv(out / "angles.csv", model)
    np.testing.assert_allclose(got.q_rad, ref.angles.q_rad, atol=np.radians(1e-6) * 0.51, equal_nan=True)
    assert np.abs(got.q_rad - causal.angles.q_rad).max() > np.radians(0.01)     # not the causal path
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "imu" and summary["method_options"]["smooth"] is True
    assert main(["capture", "arm", rec_path, "--out", str(tmp_path / "g"), "--method", "gravity", "--smooth"]) == 2
    # the default method on this all-gyroscope recording is imu, and --smooth is accepted with it
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["capture", "arm", rec_path, "--out", str(tmp_path / "a"), "--smooth", "--noise-mg", "5"]) == 0
    auto = read_angles_csv(tmp_path / "a" / "angles.csv", model)
    np.testing.assert_array_equal(auto.q_rad, got.q_rad)


def test_broad_smoother_against_optical_truth_and_vqf_offline(shared_data):
    """BROAD trial 02 (slow rotation, optical truth): the smoother's inclination RMSE in motion is below
    0.8x the causal method's (measured 0.312 vs 0.449 deg); where the optional ``vqf`` package is
    installed, within 1.2x of VQF's offline result in motion (measured 1.00x) and at rest within
    0.005 deg of it (measured +0.000: both are dominated by a 0.2 deg offset between the
    accelerometer and the optical frame that no filter can remove)."""
    from accmocap.experiments.broad import load_broad_trial, one_unit_model, true_up_sensor
    from accmocap.kinematics.forward import joint_rotation
    path = shared_data / "broad" / "02_undisturbed_slow_rotation_B.npz"
    if not path.exists():
        pytest.skip(f"{path} is absent")
    model = one_unit_model()
    tr = load_broad_trial(path)
    z = np.load(path)
    gyr = np.asarray(z["imu_gyr"], float)
    t = np.arange(len(gyr)) / tr["rate_hz"]
    rec = Recording(t, tr["acc_g"][:, None, :], model.unit_names, gyr[:, None, :])
    ups = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, sm in (("imu", False), ("smooth", True)):
            q = np.nan_to_num(CapturePipeline(model, method="imu", smooth=sm).run(rec).angles.q_rad)
            ups[name] = np.einsum("nji,j->ni", joint_rotation(model.joints[0], q), model.up_world)
    try:
        import vqf
    except ImportError:
        vqf = None
    if vqf is not None:
        acc = np.ascontiguousarray(z["imu_acc"], float)
        ups["vqf"] = true_up_sensor(vqf.offlineVQF(np.ascontiguousarray(gyr), acc, None, 1.0 / tr["rate_hz"])["quat6D"])
    mov = tr["movement"]
    rm = {}
    for k, up in ups.items():
        e = inclination_error_deg(up, tr["up_true"])
        rm[k] = tuple(float(np.sqrt(np.nanmean(e[m] ** 2))) for m in (~mov, mov))
    assert rm["smooth"][1] < 0.8 * rm["imu"][1], rm
    if vqf is not None:
        assert rm["smooth"][1] <= 1.2 * rm["vqf"][1], rm
        assert rm["smooth"][0] <= rm["vqf"][0] + 0.005, rm
