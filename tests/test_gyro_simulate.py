"""The simulator's gyroscope: the forward model against finite differences of orientation, and each
error source against its definition (simulate/gyro.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from accmocap import ErrorModel, load_model, make_motion, simulate
from accmocap.kinematics.forward import unit_world_poses
from accmocap.simulate import IDEAL, SimulationError
from accmocap.simulate.gyro import GYRO_IDEAL, GyroErrorModel, GyroErrors
from accmocap.simulate.simulator import true_model


def _vee_fd(model, motion, t, h=1e-3):
    """Unit-frame angular velocity from central finite differences of each unit's orientation:
    [w]x = R^T dR/dt (Richardson-extrapolated, O(h^4)); independent of the Newton-Euler recursion."""
    R0 = unit_world_poses(model, motion.evaluate(t)[0])[0]

    def d(step):
        return (unit_world_poses(model, motion.evaluate(t + step)[0])[0]
                - unit_world_poses(model, motion.evaluate(t - step)[0])[0]) / (2 * step)
    dR = (4 * d(h / 2) - d(h)) / 3
    W = np.einsum("nkji,nkjl->nkil", R0, dR)
    return np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)


def test_ideal_gyro_equals_finite_differences_of_orientation():
    """With every gyroscope error off, the reading is the angular velocity of the unit as it really
    sits (mounting rotation and position errors included)."""
    model = load_model("arm")
    motion = make_motion("arm-swing", model)
    errs = ErrorModel(noise_mg=0, bias_mg=0, scale_pct=0, misalign_deg=0, attach_deg=10, position_error_mm=20,
                      range_g=0, adc_bits=0)
    sim = simulate(model, motion, duration_s=3.0, rate_hz=50, errors=errs, seed=4, gyro=GYRO_IDEAL)
    w_fd = _vee_fd(true_model(model, sim.errors), motion, sim.recording.time_s)
    # Richardson O(h^4) with h = 1 ms on motions of a few rad/s: truncation far below 1e-6 rad/s
    assert np.abs(sim.recording.omega_radps - w_fd).max() < 1e-6
    assert np.abs(w_fd).max() > 1.0          # the motion really turns the units (rad/s)
    # the nominal frames' angular velocity differs from the mounted units' (10 deg mounting error)
    assert np.abs(sim.ideal_omega_radps - sim.recording.omega_radps).max() > 0.05


def test_gyro_does_not_change_accelerometer_readings():
    model = load_model("arm")
    motion = make_motion("arm-swing", model)
    a = simulate(model, motion, duration_s=1.0, errors=ErrorModel(), seed=7)
    b = simulate(model, motion, duration_s=1.0, errors=ErrorModel(), seed=7, gyro=GyroErrorModel())
    np.testing.assert_array_equal(a.recording.f_g, b.recording.f_g)
    assert a.recording.omega_radps is None and b.recording.has_gyro.all()


def _static_pendulum(duration_s=20.0, rate_hz=100.0, **gyro):
    model = load_model("pendulum")
    motion = make_motion("static:30", model)
    ge = GyroErrors(**gyro)
    sim = simulate(model, motion, duration_s=duration_s, rate_hz=rate_hz, errors=IDEAL, seed=1, gyro=[ge, None])
    return sim, ge


def test_bias_and_g_sensitivity_at_rest():
    G = np.radians(np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.2], [0.3, 0.0, 0.0]]))
    sim, ge = _static_pendulum(bias_radps=np.radians([1.0, -2.0, 0.5]), g_sensitivity_radps_per_g=G)
    f = sim.recording.f_g[0, 0]       # ideal at rest: +1 g along up, [sin 30, cos 30, 0]
    expected = ge.bias_radps + G @ f
    np.testing.assert_allclose(sim.recording.omega_radps[:, 0], np.broadcast_to(expected, (len(sim.recording), 3)),
                               atol=1e-12)
    assert sim.recording.gyro_units == ["A"] and np.isnan(sim.recording.omega_radps[:, 1]).all()


def test_bias_random_walk_variance_grows_linearly():
    """The random walk's variance after T seconds is density^2 T (averaged over 3 axes and 200 runs)."""
    dens = np.radians(0.05)
    ends = []
    for seed in range(200):
        model = load_model("pendulum")
        sim = simulate(model, make_motion("static:0", model), duration_s=4.0, rate_hz=50, errors=IDEAL, seed=seed,
                       gyro=[GyroErrors(bias_rw_radps_per_sqrt_s=np.full(3, dens)), None])
        ends.append(sim.recording.omega_radps[-1, 0])
    var = np.var(np.array(ends)) / (dens ** 2 * sim.recording.time_s[-1])
    # 600 samples of a chi-square: relative sd of the variance sqrt(2/600) = 6 %; 4 sd = 0.25
    assert abs(var - 1.0) < 0.25


def test_scale_misalignment_and_acc_gyro_rotation_act_as_K():
    """A constant turn about a fixed axis: the reading is K omega_true with K = diag(s) Psi^T R_ug^T."""
    model = load_model("pendulum")
    motion = make_motion("swing", model)
    ge = GyroErrors(scale=np.array([1.02, 0.99, 1.01]), misalignment_rad=np.radians([0.5, -0.3, 0.2, 0.4, -0.6, 0.1]),
                    acc_gyro_rpy_deg=np.array([1.0, -2.0, 0.5]))
    sim = simulate(model, motion, duration_s=2.0, errors=IDEAL, seed=0, gyro=[ge, ge])
    w_true = sim.ideal_omega_radps[:, 0]
    got = sim.recording.omega_radps[:, 0]
    np.testing.assert_allclose(got, w_true @ ge.K.T, atol=1e-12)
    # K's rows are unit sensing axes times scale: independent check of the composition
    row_norms = np.linalg.norm(ge.K, axis=1)
    np.testing.assert_allclose(row_norms, ge.scale, rtol=1e-12)


def test_saturation_and_quantisation():
    model = load_model("pendulum")
    motion = make_motion("swing", model)
    rng_radps = 0.5
    ge = GyroErrors(range_radps=rng_radps, lsb_radps=2 * rng_radps / 2 ** 8)
    sim = simulate(model, motion, duration_s=3.0, errors=IDEAL, gyro=[ge, None])
    w = sim.recording.omega_radps[:, 0]
    assert np.abs(sim.ideal_omega_radps[:, 0]).max() > rng_radps     # the swing exceeds the range
    assert np.abs(w).max() <= rng_radps
    np.testing.assert_allclose(w / ge.lsb_radps, np.round(w / ge.lsb_radps), atol=1e-9)


def test_noise_sd():
    sd = np.radians(0.2)
    sim, _ = _static_pendulum(duration_s=50.0, noise_sd_radps=np.full(3, sd))
    got = sim.recording.omega_radps[:, 0].std(axis=0)
    # 5000 samples per axis: relative sd of the sd ~ 1 %; 5 % leaves 5 sd
    np.testing.assert_allclose(got, sd, rtol=0.05)


def test_error_model_draw_and_errors_json(tmp_path):
    model = load_model("arm")
    sim = simulate(model, make_motion("arm-swing", model), duration_s=1.0, seed=2, gyro=GyroErrorModel(),
                   gyro_units=["ua_far"])
    paths = sim.write(tmp_path)
    units = json.loads(paths["errors"].read_text())["units"]
    assert "gyro" in units["ua_far"] and "gyro" not in units["ua_near"]
    g = units["ua_far"]["gyro"]
    assert np.abs(np.degrees(g["bias_radps"])).max() <= 1.0           # the default +-1 deg/s
    assert g["range_radps"] == pytest.approx(np.radians(2000.0))
    assert sim.recording.gyro_units == ["ua_far"]
    with pytest.raises(SimulationError, match="not units of model"):
        simulate(model, make_motion("arm-swing", model), duration_s=1.0, gyro=GyroErrorModel(), gyro_units=["x"])
    with pytest.raises(SimulationError, match="gyro_range_dps|range"):
        GyroErrorModel(range_dps=0, adc_bits=16)
    with pytest.raises(SimulationError, match="noise_dps"):
        GyroErrorModel(noise_dps=-1)


def test_cli_simulate_gyro(tmp_path):
    from click.testing import CliRunner
    from accmocap.cli import cli
    from accmocap.io.tables import read_recording_csv
    r = CliRunner().invoke(cli, ["simulate", "arm", "--out", str(tmp_path), "--duration", "1", "--gyro",
                                 "--gyro-units", "fa_near", "--gyro-range-dps", "100"])
    assert r.exit_code == 0, r.output
    rec = read_recording_csv(tmp_path / "recording.csv", load_model("arm"))
    assert rec.gyro_units == ["fa_near"]
    assert np.abs(rec.omega_radps[:, 2]).max() <= np.radians(100) + 1e-9
    r = CliRunner().invoke(cli, ["simulate", "arm", "--out", str(tmp_path), "--gyro-units", "fa_near"])
    assert r.exit_code == 2 and "--gyro" in r.output
