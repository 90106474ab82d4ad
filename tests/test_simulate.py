"""Simulator: each error source alone against its definition, motions, tables fitted by splines."""

import json
from dataclasses import replace

import numpy as np
import pytest

from accmocap import IDEAL, REALISTIC, AnglesTable, ErrorModel, MotionError, load_model, make_motion, sensor_model, \
    simulate, write_angles_csv
from accmocap.simulate import SinusoidMotion, StaticMotion, psi_from_angles

ARM = load_model("arm")
POSE = np.radians([30.0, 20.0, 70.0])


def only(**sizes):
    """An error model with every source off except the ones named."""
    return replace(IDEAL, **sizes)


def static_sim(errors, n=2000, seed=0, pose=POSE):
    return simulate(ARM, StaticMotion(pose), duration_s=n / 100.0, rate_hz=100.0, errors=errors, seed=seed)


def Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_ideal_is_exact_and_cli_ideal_switches_everything_off():
    sim = static_sim(IDEAL, n=10)
    np.testing.assert_array_equal(sim.recording.f_g, sim.ideal_f_g)
    assert ErrorModel.from_options(True) == IDEAL
    assert ErrorModel.from_options(False) == REALISTIC
    # --ideal plus one option: only that source is on
    assert ErrorModel.from_options(True, noise_mg=3.0) == only(noise_mg=3.0)
    # at rest every unit reads 1 g
    np.testing.assert_allclose(np.linalg.norm(sim.recording.f_g, axis=2), 1.0, atol=1e-14)


def test_noise_sd_and_zero_mean():
    sim = static_sim(only(noise_mg=8.0), n=20000)
    d = sim.recording.f_g - sim.ideal_f_g
    np.testing.assert_allclose(d.std(axis=0), 0.008, rtol=0.03)            # 20000 samples: 0.5 % sd of the sd
    assert np.abs(d.mean(axis=0)).max() < 5 * 0.008 / np.sqrt(20000)
    # white: neighbouring samples uncorrelated
    r = np.corrcoef(d[1:, 0, 0], d[:-1, 0, 0])[0, 1]
    assert abs(r) < 0.05


def test_bias_is_a_constant_offset_within_its_size():
    sim = static_sim(only(bias_mg=30.0), n=50)
    d = sim.recording.f_g - sim.ideal_f_g
    for k, e in enumerate(sim.errors):
        np.testing.assert_allclose(d[:, k], np.broadcast_to(e.bias_g, (50, 3)), atol=1e-15)
        assert np.all(np.abs(e.bias_g) <= 0.030)
    assert np.abs(d).max() > 0.005


def test_scale_multiplies_each_axis():
    sim = static_sim(only(scale_pct=3.0), n=5)
    for k, e in enumerate(sim.errors):
        assert np.all(np.abs(e.scale - 1) <= 0.03) and np.any(e.scale != 1)
        np.testing.assert_allclose(sim.recording.f_g[:, k], sim.ideal_f_g[:, k] * e.scale, atol=1e-15)


def test_psi_follows_seed_eq_21_to_24():
    rng = np.random.default_rng(0)
    ang = rng.uniform(-0.05, 0.05, 6)
    px, gx, py, gy, pz, gz = ang
    psi = psi_from_angles(ang)
    x0, y0, z0 = np.eye(3)
    np.testing.assert_allclose(psi[:, 0], Ry(px) @ Rz(gx) @ x0, atol=1e-15)
    np.testing.assert_allclose(psi[:, 1], Rx(py) @ Rz(gy) @ y0, atol=1e-15)
    np.testing.assert_allclose(psi[:, 2], Rx(pz) @ Ry(gz) @ z0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(psi, axis=0), 1.0, atol=1e-15)       # unit sensing axes
    # small angles: x ~ (1, gx, -px), y ~ (-gy, 1, py), z ~ (gz, -pz, 1)
    small = np.array([[1, -gy, gz], [gx, 1, -pz], [-px, py, 1]])
    np.testing.assert_allclose(psi, small, atol=0.05 ** 2)
    # the angle between the real and the ideal x axis is the combined tilt
    assert np.degrees(np.arccos(psi[0, 0])) == pytest.approx(np.degrees(np.arccos(np.cos(px) * np.cos(gx))))


def test_misalignment_and_scale_reading_is_K_ideal_plus_b():
    sim = static_sim(only(misalign_deg=2.0, scale_pct=2.0, bias_mg=10.0), n=5)
    for k, e in enumerate(sim.errors):
        assert np.all(np.abs(e.misalignment_rad) <= np.radians(2.0)) and np.any(e.misalignment_rad != 0)
        K = np.diag(e.scale) @ psi_from_angles(e.misalignment_rad).T
        np.testing.assert_allclose(e.K, K)
        np.testing.assert_allclose(sim.recording.f_g[:, k], sim.ideal_f_g[:, k] @ K.T + e.bias_g, atol=1e-15)
        # each row of K is a (scaled) unit vector: the reading is the projection onto a real sensing axis
        np.testing.assert_allclose(np.linalg.norm(K, axis=1), e.scale, atol=1e-15)


def test_attach_rotation_rotates_the_reading_at_rest():
    sim = static_sim(only(attach_deg=10.0), n=3)
    for k, e in enumerate(sim.errors):
        roll, pitch, yaw = np.radians(e.attach_rpy_deg)
        assert np.all(np.abs(e.attach_rpy_deg) <= 10.0)
        R_attach = Rz(yaw) @ Ry(pitch) @ Rx(roll)                                  # seed eq. 28
        np.testing.assert_allclose(e.R_attach, R_attach, atol=1e-15)
        # the unit sits at R_segment_unit R_attach, so it reads R_attach^T times the nominal reading
        np.testing.assert_allclose(sim.recording.f_g[:, k], sim.ideal_f_g[:, k] @ R_attach, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(sim.recording.f_g, axis=2), 1.0, atol=1e-14)


def test_position_error_changes_only_dynamic_readings():
    sim = static_sim(only(position_error_mm=20.0), n=3)
    np.testing.assert_allclose(sim.recording.f_g, sim.ideal_f_g, atol=1e-15)          # at rest: no effect
    mot = make_motion("arm-swing", ARM)
    dyn = simulate(ARM, mot, duration_s=2.0, rate_hz=100, errors=only(position_error_mm=20.0), seed=1)
    assert np.abs(dyn.recording.f_g - dyn.ideal_f_g).max() > 1e-3
    # and equals the ideal reading of a unit at the shifted position
    t = dyn.recording.time_s
    q, qd, qdd = mot.evaluate(t)
    for k, (u, e) in enumerate(zip(ARM.units, dyn.errors)):
        assert np.all(np.abs(e.position_error_m) <= 0.020)
        moved = ARM.replace_units([{"name": "m", "segment": u.segment, "position": (u.position_m + e.position_error_m).tolist()}])
        np.testing.assert_allclose(dyn.recording.f_g[:, k], sensor_model(moved, q, qd, qdd).f_unit_g[:, 0], atol=1e-12)


def test_saturation_clips_at_the_range():
    sim = static_sim(only(range_g=0.6), n=4)
    f, ideal = sim.recording.f_g, sim.ideal_f_g
    assert np.abs(f).max() == pytest.approx(0.6)
    inside = np.abs(ideal) < 0.6
    assert inside.any() and (~inside).any()
    np.testing.assert_array_equal(f[inside], ideal[inside])
    np.testing.assert_array_equal(f[~inside], 0.6 * np.sign(ideal[~inside]))


def test_adc_quantisation_puts_values_on_the_lsb_grid():
    sim = static_sim(only(range_g=2.0, adc_bits=8, noise_mg=5.0), n=200)
    lsb = 4.0 / 2 ** 8
    assert sim.errors[0].lsb_g == pytest.approx(lsb)
    codes = sim.recording.f_g / lsb
    np.testing.assert_allclose(codes, np.round(codes), atol=1e-9)
    assert np.abs(sim.recording.f_g - sim.ideal_f_g).max() <= lsb / 2 + 6 * 0.005


def test_sampling_rate_and_duration():
    sim = simulate(ARM, make_motion("swing", ARM), duration_s=2.0, rate_hz=37.0, errors=IDEAL)
    assert len(sim.recording) == 74
    np.testing.assert_allclose(np.diff(sim.recording.time_s), 1 / 37.0)
    assert sim.recording.time_s[0] == 0.0 and sim.recording.rate_hz == pytest.approx(37.0)
    np.testing.assert_array_equal(sim.truth.time_s, sim.recording.time_s)


def test_time_offset_between_units():
    mot = make_motion("arm-swing", ARM)
    sim = simulate(ARM, mot, duration_s=2.0, rate_hz=100, errors=only(time_offset_ms=15.0), seed=3)
    t = sim.recording.time_s
    offsets = [e.time_offset_s for e in sim.errors]
    assert len(set(offsets)) == 4 and max(map(abs, offsets)) <= 0.015
    for k, e in enumerate(sim.errors):
        q, qd, qdd = mot.evaluate(t + e.time_offset_s)
        np.testing.assert_allclose(sim.recording.f_g[:, k], sensor_model(ARM, q, qd, qdd).f_unit_g[:, k], atol=1e-13)
    # the truth stays on the recording's clock
    np.testing.assert_allclose(sim.truth.q_rad, mot.evaluate(t)[0])


def test_seeded_reproducibility():
    a = static_sim(REALISTIC, n=100, seed=7)
    b = static_sim(REALISTIC, n=100, seed=7)
    c = static_sim(REALISTIC, n=100, seed=8)
    np.testing.assert_array_equal(a.recording.f_g, b.recording.f_g)
    assert not np.array_equal(a.recording.f_g, c.recording.f_g)
    np.testing.assert_array_equal(a.errors[2].bias_g, b.errors[2].bias_g)


def test_switching_one_source_leaves_the_others_unchanged():
    a = static_sim(only(bias_mg=20.0, noise_mg=5.0), n=50, seed=9)
    b = static_sim(replace(REALISTIC, attach_deg=3.0, position_error_mm=5.0, time_offset_ms=0.0, range_g=0,
                           adc_bits=0, scale_pct=0.0, misalign_deg=0.0), n=50, seed=9)
    for ea, eb in zip(a.errors, b.errors):
        np.testing.assert_array_equal(ea.bias_g, eb.bias_g)
    np.testing.assert_array_equal(a.errors[0].scale, np.ones(3))
    # the noise sequence too: b differs from a only by its mounting rotation
    d_a = a.recording.f_g - a.ideal_f_g - np.array([e.bias_g for e in a.errors])
    d_b = b.recording.f_g - np.einsum("nki,kij->nkj", b.ideal_f_g, np.array([e.R_attach for e in b.errors])) \
        - np.array([e.bias_g for e in b.errors])
    np.testing.assert_allclose(d_a, d_b, atol=1e-15)


def test_write_records_the_true_errors(tmp_path):
    sim = static_sim(REALISTIC, n=20, seed=5)
    paths = sim.write(tmp_path)
    assert {p.name for p in paths.values()} == {"recording.csv", "truth.csv", "errors.json"}
    e = json.loads((tmp_path / "errors.json").read_text())
    assert e["seed"] == 5 and list(e["units"]) == ARM.unit_names
    np.testing.assert_allclose(e["units"]["fa_far"]["bias_g"], sim.errors[3].bias_g)
    np.testing.assert_allclose(e["units"]["fa_far"]["K"], sim.errors[3].K)
    assert e["units"]["ua_near"]["range_g"] == 5.0


# ------------------------------------------------------------------ motions
def test_builtin_motions_follow_the_seed():
    t = np.linspace(0, 10, 2001)
    q = np.degrees(make_motion("arm-swing", ARM).evaluate(t)[0])
    assert q[:, 0].min() == pytest.approx(0, abs=0.1) and q[:, 0].max() == pytest.approx(80, abs=0.1)
    assert q[:, 2].min() < 10 and q[:, 2].max() > 170                           # forearm ~0..180 deg
    p = make_motion("pendulum", load_model("pendulum"))
    assert np.degrees(p.evaluate(t)[0]).max() == pytest.approx(45, abs=0.01)
    t1 = make_motion("table1", load_model("link2dof"))
    np.testing.assert_allclose(np.degrees(t1.evaluate([1.0, 15.0, 25.0])[0]), [[0, 0], [20, 0], [50, 0]])
    np.testing.assert_allclose(make_motion("static:10,20,30", ARM).evaluate([0.0, 5.0])[0],
                               np.radians([[10, 20, 30]] * 2))
    # analytic derivatives of the sinusoid
    m = SinusoidMotion(np.array([0.1]), np.array([0.5]), np.array([0.8]), np.array([0.3]))
    h = 1e-4
    q0, qd, qdd = m.evaluate(t)
    np.testing.assert_allclose(qd, (m.evaluate(t + h)[0] - m.evaluate(t - h)[0]) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(qdd, (m.evaluate(t + h)[1] - m.evaluate(t - h)[1]) / (2 * h), atol=1e-6)


@pytest.mark.parametrize("spec, match", [
    ("wobble", r"unknown motion 'wobble': use one of static, swing"),
    ("static:1,2", r"motion 'static:1,2' gives 2 angles; model 'arm' has 3 DOF"),
    ("static:a,b,c", r"pose must be comma-separated degrees"),
    ("pendulum", r"motion 'pendulum' is for a model with 1 DOF; model 'arm' has 3"),
])
def test_bad_motions(spec, match):
    with pytest.raises(MotionError, match=match):
        make_motion(spec, ARM)


@pytest.mark.parametrize("sizes, match", [
    (dict(adc_bits=12), r"ADC quantisation \(12 bits\) needs a measurement range"),
    (dict(noise_mg=-1.0), r"noise_mg must be a finite number >= 0"),
    (dict(range_g=float("nan")), r"range_g must be"),
])
def test_bad_error_sizes(sizes, match):
    from accmocap.simulate import SimulationError
    with pytest.raises(SimulationError, match=match):
        ErrorModel.from_options(True, **sizes)


def test_motion_with_wrong_dof_count_is_a_motion_error():
    with pytest.raises(MotionError, match=r"motion has 1 DOF, model 'arm' has 3"):
        simulate(ARM, StaticMotion(np.zeros(1)), duration_s=1.0)


@pytest.mark.parametrize("t0, table_rate", [(0.0, 200.0), (5.0, 200.0), (0.0, 30.0)])
def test_angles_csv_motion_spline_matches_analytic_sinusoid(tmp_path, t0, table_rate):
    A, w, ph = np.array([0.6, 0.3, 1.2]), 2 * np.pi * np.array([0.5, 0.8, 0.4]), np.array([0.2, 1.0, -0.5])
    mean = np.array([0.5, 0.1, 1.5])

    def truth(t):
        x = w * t[:, None] + ph
        return mean + A * np.sin(x), A * w * np.cos(x), -A * w ** 2 * np.sin(x)

    tt = np.arange(0, 6, 1 / table_rate)
    write_angles_csv(tmp_path / "m.csv", AnglesTable(tt + t0, truth(tt)[0], ARM.dof_names))
    mot = make_motion(str(tmp_path / "m.csv"), ARM)
    assert mot.default_duration_s == pytest.approx(tt[-1])
    ti = np.linspace(1.0, 5.0, 401)                        # away from the spline's ends, between knots
    q, qd, qdd = mot.evaluate(ti)
    tq, tqd, tqdd = truth(ti)
    tol = (1e-5, 1e-4, 1e-2) if table_rate > 100 else (1e-4, 1e-3, 0.02)   # file: 6 decimals of a deg
    np.testing.assert_allclose(q, tq, atol=tol[0])
    np.testing.assert_allclose(qd, tqd, atol=tol[1])
    np.testing.assert_allclose(qdd, tqdd, atol=tol[2])
    # resampled to the simulation rate
    sim = simulate(ARM, mot, duration_s=4.0, rate_hz=100.0, errors=IDEAL)
    assert len(sim.recording) == 400
    mid = (sim.truth.time_s > 0.5) & (sim.truth.time_s < 3.5)   # a smoothing spline bends at its ends
    np.testing.assert_allclose(sim.truth.q_rad[mid], truth(sim.truth.time_s[mid])[0], atol=tol[0])
    # the readings equal those of the analytic motion
    ref = sensor_model(ARM, *truth(sim.truth.time_s)).f_unit_g
    np.testing.assert_allclose(sim.recording.f_g[mid], ref[mid], atol=5e-4 if table_rate > 100 else 1e-3)


def test_table_motion_needs_rows(tmp_path):
    write_angles_csv(tmp_path / "s.csv", AnglesTable(np.arange(9.0), np.zeros((9, 3)), ARM.dof_names))
    with pytest.raises(MotionError, match=r"at least 10 rows"):
        make_motion(str(tmp_path / "s.csv"), ARM)


def test_noisy_table_gives_sane_accelerations():
    """0.1 deg of noise at 200 Hz: the smoothing spline keeps qdd near the truth (an interpolating
    spline is off by ~10^3 rad/s^2)."""
    from accmocap.simulate import TableMotion
    rng = np.random.default_rng(0)
    t = np.arange(0, 6, 1 / 200)
    q = 0.6 * np.sin(np.pi * t)[:, None] + np.radians(0.1) * rng.normal(size=(len(t), 1))
    ti = np.linspace(1, 5, 201)
    true_qdd = -0.6 * np.pi ** 2 * np.sin(np.pi * ti)
    smooth = TableMotion(t, q).evaluate(ti)[2][:, 0]
    interp = TableMotion(t, q, smoothing="interpolate").evaluate(ti)[2][:, 0]
    assert np.abs(smooth - true_qdd).max() < 1.0
    assert np.abs(interp - true_qdd).max() > 100.0
