"""Gyroscope calibration (calibrate/gyro.py) against simulated truth and imucal's real sessions."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from accmocap import ErrorModel, load_model, make_motion, simulate
from accmocap.calibrate import load_calibrations, write_calibration
from accmocap.calibrate.gyro import (FERRARIS_TURNS, accel_from_labelled_poses, apply_time_offset, calibrate_gyro,
                                     labels_from_sections, mounting_from_gyro, read_imu_csv,
                                     time_offset_by_rate_norm)
from accmocap.io.calibration import CalibrationResult
from accmocap.capture import CapturePipeline
from accmocap.errors import ObservabilityWarning, RecordingFormatError
from accmocap.simulate.gyro import GYRO_IDEAL, FerrarisMotion, GyroErrorModel, ferraris_model

DPS = np.pi / 180


def _ferraris_sim(seed=3, rw=0.0, turn_deg=360.0):
    model = ferraris_model()
    motion = FerrarisMotion(turn_deg=turn_deg)
    gm = GyroErrorModel(bias_dps=3.0, scale_pct=3.0, misalign_deg=1.0, acc_gyro_deg=1.0, g_sens_dps_per_g=0.2,
                        bias_rw_dps_per_sqrt_s=rw)
    sim = simulate(model, motion, rate_hz=100, errors=ErrorModel(), gyro=gm, seed=seed)
    return sim, motion.labels(sim.recording.time_s)


@pytest.mark.parametrize("labelled", [True, False])
def test_ferraris_simulated_truth(labelled):
    """Bias, g-sensitivity and K (scale, misalignment, accelerometer-gyroscope alignment) against the
    simulator's truth, with the accelerometer calibrated from the same labelled poses first."""
    sim, lab = _ferraris_sim()
    rec = sim.recording
    acc = accel_from_labelled_poses(rec, lab)
    e, ge = sim.errors[0], sim.gyro_errors[0]
    # the accelerometer: the labelled poses define the unit frame, so K and b are the simulator's
    np.testing.assert_allclose(acc.K, e.K, atol=1e-3)          # 12-bit ADC, 5 mg noise: ~1e-4
    np.testing.assert_allclose(acc.bias_g, e.bias_g, atol=1e-3)
    kw = dict(labels=lab, turn_labels=FERRARIS_TURNS) if labelled else {}
    res = calibrate_gyro(rec, accel={"imu": acc}, **kw)
    c = res.units["imu"]
    assert c.residuals["gyro_turns"] == 3
    b_se = np.radians(c.std_errors["gyro_bias_dps"])
    # 5 standard errors, plus the quantisation step (16 bits over +-2000 deg/s = 0.06 deg/s) that
    # the 0.1 deg/s noise only partly dithers: a margin of lsb/10
    np.testing.assert_array_less(np.abs(c.gyro_bias_radps - ge.bias_radps), 5 * b_se + ge.lsb_radps / 10)
    assert np.abs(c.gyro_bias_radps - ge.bias_radps).max() < 0.01 * DPS
    np.testing.assert_allclose(c.gyro_g_sensitivity_radps_per_g, ge.g_sensitivity_radps_per_g, atol=0.02 * DPS)
    # K: scale to 0.05 %, axes to 0.05 deg (the accelerometer's calibration error sets the frame)
    s, s_true = np.linalg.norm(c.gyro_K, axis=1), np.linalg.norm(ge.K, axis=1)
    np.testing.assert_allclose(s, s_true, rtol=5e-4)
    cosang = np.einsum("ij,ij->i", c.gyro_K / s[:, None], ge.K / s_true[:, None])
    assert np.degrees(np.arccos(np.clip(cosang, -1, 1))).max() < 0.05
    # the accelerometer-gyroscope misalignment, the nearest rotation to the gyroscope's axes (the
    # triad's rotation R_unit_gyro and the rotation part of its own misalignment Psi_g), is found
    from accmocap.model.unit_calibration import procrustes_rotation
    R_true = procrustes_rotation(np.eye(3), (ge.K / s_true[:, None]).T)
    assert np.degrees(np.arccos(np.clip((np.trace(R_true.T @ ge.R_unit_gyro) - 1) / 2, -1, 1))) < 2.0
    R_est = np.asarray(c.residuals["R_unit_gyro"])
    assert np.degrees(np.arccos(np.clip((np.trace(R_true.T @ R_est) - 1) / 2, -1, 1))) < 0.1


def test_turn_sense_is_found_and_bias_only_without_turns():
    sim, lab = _ferraris_sim(turn_deg=-360.0)
    with pytest.warns(ObservabilityWarning, match="uncalibrated accelerometer"):   # no accelerometer calibration given
        res = calibrate_gyro(sim.recording, labels=lab, turn_labels=FERRARIS_TURNS)
    assert res.units["imu"].residuals["gyro_turn_angles_deg"] == [-360.0] * 3
    np.testing.assert_allclose(np.linalg.norm(res.units["imu"].gyro_K, axis=1),
                               np.linalg.norm(sim.gyro_errors[0].K, axis=1), rtol=2e-3)  # raw accel frame
    # a static recording: the bias alone, and a warning that K was not calibrated
    model = load_model("pendulum")
    st = simulate(model, make_motion("static:20", model), duration_s=10, gyro=GyroErrorModel(), seed=1)
    with pytest.warns(ObservabilityWarning) as said:       # also: the g-sensitivity is not fitted
        r = calibrate_gyro(st.recording)
    assert any("not calibrated" in str(w.message) for w in said), [str(w.message) for w in said]
    assert r.units["A"].gyro_K is None
    # one orientation: the bias and the g-sensitivity's share at that pose cannot be told apart
    g = st.gyro_errors[0]
    expected = g.bias_radps + g.g_sensitivity_radps_per_g @ st.ideal_f_g[0, 0]
    assert np.abs(r.units["A"].gyro_bias_radps - expected).max() < 0.02 * DPS


def test_bias_drift_inflates_the_standard_error():
    """With a bias random walk the static means scatter more than their white noise: the fit's
    reduced chi-square inflates the standard errors, so the truth (the bias at t = 0 plus the
    walk's mean) stays within them."""
    sim, lab = _ferraris_sim(rw=0.05)
    sim0, lab0 = _ferraris_sim(rw=0.0)
    with pytest.warns(ObservabilityWarning, match="uncalibrated accelerometer"):   # no accelerometer calibration given
        a = calibrate_gyro(sim.recording, labels=lab, turn_labels=FERRARIS_TURNS).units["imu"]
        b = calibrate_gyro(sim0.recording, labels=lab0, turn_labels=FERRARIS_TURNS).units["imu"]
    assert np.all(np.asarray(a.std_errors["gyro_bias_dps"]) > 2 * np.asarray(b.std_errors["gyro_bias_dps"]))


def test_calibration_file_round_trip_and_capture_applies_it(tmp_path):
    sim, lab = _ferraris_sim()
    acc = accel_from_labelled_poses(sim.recording, lab)
    gyro = calibrate_gyro(sim.recording, labels=lab, turn_labels=FERRARIS_TURNS, accel={"imu": acc})
    merged = {"imu": acc.merged(gyro.units["imu"])}
    path = write_calibration(tmp_path / "cal.json", CalibrationResult("ferraris", merged), model="ferraris-box")
    d = json.loads(path.read_text())["units"]["imu"]
    assert {"K", "bias_g", "gyro_K", "gyro_bias_radps", "gyro_g_sensitivity_radps_per_g",
            "gyro_noise_cov_radps2"} <= set(d)
    cal = load_calibrations([path], ferraris_model())
    c = cal.units["imu"]
    np.testing.assert_allclose(c.gyro_K, gyro.units["imu"].gyro_K)
    # applied: the calibrated rates are the true ones to the noise level
    f = cal.apply_intrinsics(sim.recording.f_g, ["imu"])
    w = cal.apply_gyro(sim.recording.omega_radps, f, ["imu"])
    moving = np.linalg.norm(sim.ideal_omega_radps[:, 0], axis=1) > 0.5
    err = w[:, 0] - sim.ideal_omega_radps[:, 0]
    assert np.abs(err[~moving].mean(axis=0)).max() < 0.01 * DPS
    rel = np.linalg.norm(err[moving], axis=1) / np.linalg.norm(sim.ideal_omega_radps[moving, 0], axis=1)
    assert np.median(rel) < 2e-3       # uncalibrated: ~3 % scale and 1 deg axes (checked below)
    raw_rel = np.linalg.norm(sim.recording.omega_radps[moving, 0] - sim.ideal_omega_radps[moving, 0], axis=1) \
        / np.linalg.norm(sim.ideal_omega_radps[moving, 0], axis=1)
    assert np.median(raw_rel) > 5 * np.median(rel)

    class Spy:
        """A method that takes gyroscopes and keeps what the pipeline gives it."""
        uses_gyro = True
        got = []

        def init_state(self):
            return {}

        def step(self, state, t, f, valid, omega_radps=None):
            from accmocap.methods import MethodOutput
            Spy.got.append(omega_radps)
            n = len(t)
            return MethodOutput(np.zeros((n, 3)), None, np.zeros((n, 1), np.int64)), state

    pipe = CapturePipeline(ferraris_model(), method=Spy(), calibration=cal)
    pipe.run(sim.recording)
    np.testing.assert_allclose(np.concatenate(Spy.got), w)


def test_calibration_file_rejects_bad_gyro_fields(tmp_path):
    from accmocap.errors import CalibrationError
    base = {"format": "accmocap-calibration", "version": 1, "method": "gyro", "units": {"imu": {}}}
    for field, value, match in (("gyro_K", [[1, 0], [0, 1]], "gyro_K"), ("gyro_bias_radps", [0, 0], "gyro_bias_radps"),
                                ("time_offset_s", "soon", "time_offset_s"),
                                ("gyro_noise_cov_radps2", [[1, 2, 0], [0, 1, 0], [0, 0, 1]], "gyro_noise_cov")):
        base["units"]["imu"] = {field: value}
        p = tmp_path / "c.json"
        p.write_text(json.dumps(base))
        with pytest.raises(CalibrationError, match=match):
            load_calibrations([p])


def test_no_gyro_columns_is_an_error():
    model = load_model("pendulum")
    sim = simulate(model, make_motion("static:0", model), duration_s=3)
    with pytest.raises(RecordingFormatError, match="no gyroscope columns"):
        calibrate_gyro(sim.recording)


# ---------------------------------------------------------------------------- time offsets
def test_time_offset_between_units_from_rate_norms():
    model = load_model("arm")
    motion = make_motion("arm-swing", model)
    d_true = 0.0237
    sim = simulate(model, motion, duration_s=20, rate_hz=100, gyro=GyroErrorModel(), seed=5)
    ref = simulate(model, motion, duration_s=20, rate_hz=100, gyro=GYRO_IDEAL, seed=5)
    # unit fa_near's reading stamped t shows the state at t + d_true (its time_offset_s)
    t = sim.recording.time_s
    w = apply_time_offset(t, sim.recording.omega_radps[:, 2], -d_true)
    d, se, c = time_offset_by_rate_norm(t, ref.recording.omega_radps[:, 2], t, w, max_offset_s=0.2)
    assert c > 0.9
    # the estimate is within 4 of its standard errors, and a tenth of a sample
    assert abs(d - d_true) < max(4 * se, 0.001)
    # and the offset applied the other way round undoes it
    back = apply_time_offset(t, w, d)
    inner = slice(10, -10)
    assert np.abs(back[inner] - sim.recording.omega_radps[inner, 2]).max() < 0.02


def test_capture_applies_time_offsets(tmp_path):
    """Units sampled 40 ms late: the calibrated offsets bring the gravity method's error back to
    that of units without offsets."""
    from accmocap.model.unit_calibration import UnitCalibration
    from accmocap.io.calibration import CalibrationSet
    from accmocap.report.metrics import angle_errors

    def rmse_deg(est, truth):
        return {k: v["rmse"] for k, v in angle_errors(est, truth).items()}
    model = load_model("arm")
    motion = make_motion("arm-swing", model)
    base = dict(noise_mg=0, bias_mg=0, scale_pct=0, misalign_deg=0, range_g=0, adc_bits=0)
    from accmocap.simulate.errors import UnitErrors
    off = [UnitErrors(time_offset_s=0.04)] * 4
    sim = simulate(model, motion, duration_s=10, errors=off)
    ideal = simulate(model, motion, duration_s=10, errors=ErrorModel(**base))
    cal = CalibrationSet({u: UnitCalibration(u, time_offset_s=0.04) for u in model.unit_names})
    r_off = CapturePipeline(model, method="gravity").run(sim.recording).angles
    r_fix = CapturePipeline(model, method="gravity", calibration=cal).run(sim.recording).angles
    r_ideal = CapturePipeline(model, method="gravity").run(ideal.recording).angles
    e_off = rmse_deg(r_off, sim.truth)
    e_fix = rmse_deg(r_fix, sim.truth)
    e_ideal = rmse_deg(r_ideal, ideal.truth)
    # the gravity method's own error in motion (4-22 deg here) stays; what the offset adds
    # (1.2 deg at the shoulder) goes: linear interpolation at 100 Hz leaves < 0.05 deg
    assert e_off["shoulder_1"] > e_ideal["shoulder_1"] + 0.5
    for dof in model.dof_names:
        assert abs(e_fix[dof] - e_ideal[dof]) < 0.05, dof


# ---------------------------------------------------------------------------- mounting from the gyroscope
def test_mounting_from_gyroscope_during_motion():
    model = load_model("arm")
    motion = make_motion("arm-swing", model)
    errs = ErrorModel(attach_deg=15.0)
    sim = simulate(model, motion, duration_s=10, errors=errs, gyro=GyroErrorModel(), seed=2)
    # the gyroscope's own errors are calibrated first (bias and K from the simulator's truth here)
    from accmocap.model.unit_calibration import UnitCalibration
    cal = {u: UnitCalibration(u, gyro_K=g.K, gyro_bias_radps=g.bias_radps,
                              gyro_g_sensitivity_radps_per_g=g.g_sensitivity_radps_per_g)
           for u, g in zip(model.unit_names, sim.gyro_errors)}
    q, qd, _ = motion.evaluate(sim.recording.time_s)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ObservabilityWarning)
        res = mounting_from_gyro(model, sim.recording, q, qd, calibration=cal)
    for k, u in enumerate(model.unit_names):
        R = res.units[u].R_attach
        R_true = sim.errors[k].R_attach
        ang = np.degrees(np.arccos(np.clip((np.trace(R_true.T @ R) - 1) / 2, -1, 1)))
        sd = np.asarray(res.units[u].std_errors["rotation_sd_deg_about_unit_axes"])
        # the arm swing turns each unit about two axes at least: every axis determined to < 1 deg,
        # and the error within 5 sd (with a 0.2 deg floor for the bias random walk left in)
        assert sd.max() < 1.0
        assert ang < max(5 * np.linalg.norm(sd), 0.2), (u, ang, sd)


# ---------------------------------------------------------------------------- real sessions (imucal)
def _annotated(shared_data):
    d = shared_data / "imucal_ferraris"
    rec, lab = read_imu_csv(d / "annotated_session.csv", acc_columns=["acc_x", "acc_y", "acc_z"],
                            gyr_columns=["gyr_x", "gyr_y", "gyr_z"], rate_hz=204.8, sort_column="samples",
                            label_column="part", acc_units="counts", counts_per_g=2048, gyr_units="counts",
                            counts_per_dps=16.4)
    return d, rec, lab


def test_imucal_annotated_session_matches_reference(shared_data):
    """The done-when target: bias within 0.1 deg/s of imucal's reference, scale within 0.2 %."""
    d, rec, lab = _annotated(shared_data)
    acc = accel_from_labelled_poses(rec, lab)
    c = calibrate_gyro(rec, labels=lab, turn_labels=FERRARIS_TURNS, accel={"imu": acc}).units["imu"]
    ref = json.loads((d / "annotated_session_reference_cal.json").read_text())
    # imucal: gyr_raw = K_g R_g w + K_ga acc + b_g (counts); R_g's rows are unit vectors
    s_ref = np.diag(ref["K_g"]) * np.linalg.norm(ref["R_g"], axis=1)          # counts per deg/s
    b_ref_dps = np.asarray(ref["b_g"]) / s_ref
    s = np.linalg.norm(c.gyro_K, axis=1) * 16.4                               # counts per deg/s
    b_dps = np.degrees(c.gyro_bias_radps) * 16.4 / s
    assert np.abs(b_dps - b_ref_dps).max() < 0.1
    assert np.abs(s / s_ref - 1).max() < 0.002
    # imucal's accelerometer result is ours too (six labelled poses, linear least squares)
    K_ref = np.asarray(ref["K_a"]) @ np.asarray(ref["R_a"]) * 9.81 / 2048
    np.testing.assert_allclose(acc.K, K_ref, atol=2e-3)


def test_imucal_example_session_labels_or_none(shared_data):
    """The label-free search (static stretches, turns between them) finds what the section list
    says: the same calibration to 0.05 % in scale and 0.01 deg/s in bias."""
    d = shared_data / "imucal_ferraris"
    rec, _ = read_imu_csv(d / "example_ferraris_session.csv", acc_columns=["acc_x", "acc_y", "acc_z"],
                          gyr_columns=["gyr_x", "gyr_y", "gyr_z"], rate_hz=102.4, sort_column="n_samples",
                          acc_units="m/s2", gyr_units="deg/s")
    lab = labels_from_sections(len(rec), json.loads((d / "example_ferraris_session_list.json").read_text()))
    acc = {"imu": accel_from_labelled_poses(rec, lab)}
    a = calibrate_gyro(rec, labels=lab, turn_labels=FERRARIS_TURNS, accel=acc).units["imu"]
    b = calibrate_gyro(rec, accel=acc).units["imu"]
    assert b.residuals["gyro_turns"] == 3
    np.testing.assert_allclose(np.linalg.norm(a.gyro_K, axis=1), np.linalg.norm(b.gyro_K, axis=1), rtol=5e-4)
    assert np.degrees(np.abs(a.gyro_bias_radps - b.gyro_bias_radps)).max() < 0.01
    assert a.residuals["gyro_turn_angles_deg"] == [-360.0] * 3      # turned clockwise seen from above


def test_cli_calibrate_gyro_ferraris_and_capture(tmp_path):
    """The command writes one file with the accelerometer (six poses) and the gyroscope; capture reads it."""
    from click.testing import CliRunner
    from accmocap.cli import cli
    from accmocap.io.tables import write_recording_csv
    sim, lab = _ferraris_sim()
    rec = sim.recording
    # an IMU CSV as a vendor would write it: deg/s and m/s^2, a label column
    import csv
    p = tmp_path / "session.csv"
    with open(p, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["n", "part", "ax", "ay", "az", "gx", "gy", "gz"])
        for i in range(len(rec)):
            w.writerow([i, lab[i] or "moving", *(rec.f_g[i, 0] * 9.80665), *np.degrees(rec.omega_radps[i, 0])])
    out = tmp_path / "cal.json"
    r = CliRunner().invoke(cli, ["calibrate-gyro", str(p), "--acc-columns", "ax,ay,az", "--gyr-columns", "gx,gy,gz",
                                 "--rate", "100", "--sort-column", "n", "--acc-units", "m/s2", "--label-column", "part",
                                 "--ferraris", "--out", str(out)])
    assert r.exit_code == 0, r.output
    d = json.loads(out.read_text())["units"]["imu"]
    np.testing.assert_allclose(np.linalg.norm(d["gyro_K"], axis=1), np.linalg.norm(sim.gyro_errors[0].K, axis=1),
                               rtol=5e-4)
    np.testing.assert_allclose(d["K"], sim.errors[0].K, atol=1e-3)
    rp = tmp_path / "rec.csv"
    write_recording_csv(rp, rec)
    r = CliRunner().invoke(cli, ["capture", str(_box_toml(tmp_path)), str(rp),
                                 "--out", str(tmp_path / "cap"), "--calibration", str(out), "--method", "gravity"])
    assert r.exit_code == 0, r.output
    # bad input: no gyroscope columns named
    r = CliRunner().invoke(cli, ["calibrate-gyro", str(p), "--out", str(out)])
    assert r.exit_code == 2 and "--acc-columns" in r.output


def _box_toml(tmp_path):
    from accmocap.simulate.gyro import FERRARIS_BOX_TOML
    p = tmp_path / "box.toml"
    p.write_text(FERRARIS_BOX_TOML)
    return p


def test_cli_mounting_and_time_offset(tmp_path):
    """calibrate-gyro --mounting and --time-offset write R_attach and time_offset_s that capture reads."""
    from click.testing import CliRunner
    from accmocap.cli import cli
    from accmocap.io.tables import write_angles_csv, write_recording_csv
    from accmocap.simulate.errors import UnitErrors
    from accmocap.simulate.gyro import GyroErrors
    model = load_model("arm")
    motion = make_motion("arm-swing", model)
    errs = [UnitErrors(attach_rpy_deg=np.array([5.0, -8.0, 3.0]), time_offset_s=0.03)] + [UnitErrors()] * 3
    sim = simulate(model, motion, duration_s=12, errors=errs, gyro=[GyroErrors()] * 4, seed=1)
    rp, tp = tmp_path / "rec.csv", tmp_path / "truth.csv"
    write_recording_csv(rp, sim.recording)
    write_angles_csv(tp, sim.truth)
    run = CliRunner().invoke
    r = run(cli, ["calibrate-gyro", "arm", str(rp), "--mounting", "--reference", str(tp), "--out", str(tmp_path / "m.json")])
    assert r.exit_code == 0, r.output
    R = np.asarray(json.loads((tmp_path / "m.json").read_text())["units"]["ua_near"]["R_attach"])
    ang = np.degrees(np.arccos(np.clip((np.trace(errs[0].R_attach.T @ R) - 1) / 2, -1, 1)))
    # the 30 ms offset of this unit is not corrected here: it costs the fit a little; 1 deg is far
    # below the 10 deg mounting error it finds
    assert ang < 1.0
    r = run(cli, ["calibrate-gyro", "arm", str(rp), "--time-offset", "--reference-unit", "ua_far",
                  "--max-offset-s", "0.2", "--out", str(tmp_path / "t.json")])
    assert r.exit_code == 0, r.output
    d = json.loads((tmp_path / "t.json").read_text())["units"]
    # ua_near and ua_far ride the same segment: the same rate norm, 30 ms apart (a sample is 10 ms)
    assert abs(d["ua_near"]["time_offset_s"] - 0.03) < 0.002
    assert abs(d["ua_far"]["time_offset_s"]) < 1e-9
    r = run(cli, ["capture", "arm", str(rp), "--out", str(tmp_path / "cap"), "--calibration", str(tmp_path / "t.json"),
                  "--calibration", str(tmp_path / "m.json"), "--method", "gravity"])
    assert r.exit_code == 0, r.output
    r = run(cli, ["calibrate-gyro", "arm", str(rp), "--time-offset", "--out", str(tmp_path / "x.json")])
    assert r.exit_code == 2 and "--reference" in r.output


def test_streaming_warns_that_time_offsets_are_not_applied():
    from accmocap.errors import AccmocapWarning
    from accmocap.io.calibration import CalibrationSet
    from accmocap.model.unit_calibration import UnitCalibration
    model = load_model("pendulum")
    sim = simulate(model, make_motion("swing", model), duration_s=1)
    pipe = CapturePipeline(model, method="gravity", calibration=CalibrationSet({"A": UnitCalibration("A", time_offset_s=0.01)}))
    with pytest.warns(AccmocapWarning, match="does not apply them"):
        pipe.step(pipe.init_state(), sim.recording.slice(0, 10))
