"""Reference-free (multi-position) calibration: simulation with truth, and the real imucal sessions."""

import numpy as np
import pytest

from accmocap.calibrate import (axis_angle_errors_deg, calibrate_multi_position, canonical_lower,
                                find_static_stretches, from_imucal, g_norm_spread, procrustes_rotation,
                                read_sensor_csv)
from accmocap.errors import CalibrationError, ObservabilityWarning, RecordingFormatError

from _calib_helpers import bench_session


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_twelve_orientations_recover_axes_within_0p1_deg_and_bias_within_2mg(seed):
    model, sim = bench_session(seed)
    res = calibrate_multi_position(sim.recording, params="full")
    for k, name in enumerate(model.unit_names):
        c, true = res.units[name], sim.errors[k]
        assert c.method == "multi-position (full)"
        assert c.residuals["orientations"] == 12
        # a rotation of the whole unit is unobservable from |g|: compare in the calibration's frame
        # (x along sensing axis x, y in the x-y sensing plane), and after the best rotation
        assert axis_angle_errors_deg(c.K, canonical_lower(true.K)).max() < 0.1
        Q = procrustes_rotation(c.K, true.K)
        assert axis_angle_errors_deg(c.K @ Q, true.K).max() < 0.1
        assert np.abs(c.bias_g - true.bias_g).max() < 2e-3
        after = c.residuals["g_norm_after"]
        assert abs(after["mean"] - 1.0) < 1e-4 and after["sd_over_poses"] < c.residuals["g_norm_before"]["sd_over_poses"]


def test_six_axis_poses_fall_back_to_bias_and_scale_with_a_warning():
    poses = [[0, 0], [0, 90], [0, 180], [0, -90], [90, 0], [-90, 0]]
    model, sim = bench_session(7, poses_deg=poses, hold_s=4.0)
    with pytest.warns(ObservabilityWarning, match="too few for the full model"):
        res = calibrate_multi_position(sim.recording)
    c, true = res.units["A"], sim.errors[0]
    assert c.method == "multi-position (bias-scale)"
    # bias is still found: axis-up/axis-down pairs determine it to first order (misalignment adds
    # second-order terms, 1 - cos(3 deg) ~ 1.4 mg at most)
    assert np.abs(c.bias_g - true.bias_g).max() < 3e-3


def test_orientations_that_hide_a_term_are_detected():
    # three circles of poses with y*z = 0 everywhere: the y-z non-orthogonality cannot be seen
    poses = [[a, b] for a in (-60, 0, 60) for b in (0, 90, 180, -90)]
    model, sim = bench_session(8, poses_deg=poses, hold_s=4.0)
    with pytest.warns(ObservabilityWarning, match="too alike to determine .*K_zy"):
        res = calibrate_multi_position(sim.recording)
    assert res.units["A"].method == "multi-position (bias-scale)"


def test_too_few_orientations_is_an_error():
    model, sim = bench_session(9, poses_deg=[[0, 0], [0, 90], [0, 180]], hold_s=3.0)
    with pytest.raises(CalibrationError, match="needs at least 6"):
        calibrate_multi_position(sim.recording)


# ---------------------------------------------------------------------------- real data (imucal)
def _annotated(shared_data):
    d = shared_data / "imucal_ferraris"
    rec = read_sensor_csv(d / "annotated_session.csv", columns=["acc_x", "acc_y", "acc_z"], rate_hz=204.8,
                          units="counts", counts_per_g=2048.0)
    return d, rec


def test_real_annotated_session_matches_imucal_reference(shared_data):
    """annotated_session.csv (raw counts, 204.8 Hz, six static poses): our reference-free result vs
    imucal's Ferraris calibration of the same file (annotated_session_reference_cal.json)."""
    d, rec = _annotated(shared_data)
    with pytest.warns(ObservabilityWarning, match="6 distinct orientations"):
        res = calibrate_multi_position(rec)
    c = res.units["acc"]
    assert c.residuals["orientations"] == 6 and c.residuals["stretches"] == 6
    ref = from_imucal(d / "annotated_session_reference_cal.json", "acc", 2048.0)
    # bias agrees with the independent implementation within 0.5 mg (the reference also fits misalignment)
    assert np.abs(c.bias_g - ref.bias_g).max() < 0.5e-3
    # scale (row norms of K) within 0.1 %; imucal's gravity is 9.81 m/s^2, ours 9.80665
    assert np.abs(np.linalg.norm(c.K, axis=1) - np.linalg.norm(ref.K, axis=1) * 9.80665 / 9.81).max() < 1e-3
    # the done-when: the spread of |g| over the static poses after our calibration is no larger
    st = find_static_stretches(rec.f_g, rec.rate_hz)
    ours, theirs = g_norm_spread(rec.f_g, st, c), g_norm_spread(rec.f_g, st, ref)
    before = g_norm_spread(rec.f_g, st, None)
    assert before["sd_over_poses"] > 0.01                 # uncalibrated: 24 mg spread
    assert ours["sd_over_poses"] <= theirs["sd_over_poses"]
    assert ours["sd_over_samples"] <= theirs["sd_over_samples"] * 1.001


def test_real_example_session_in_mps2(shared_data):
    """example_ferraris_session.csv (m/s^2, 102.4 Hz): 13 static stretches in 6 orientations, so the
    fit is over-determined and the spread after calibration is a real check."""
    d = shared_data / "imucal_ferraris"
    rec = read_sensor_csv(d / "example_ferraris_session.csv", columns=["acc_x", "acc_y", "acc_z"], rate_hz=102.4,
                          units="m/s2")
    with pytest.warns(ObservabilityWarning):
        res = calibrate_multi_position(rec)
    c = res.units["acc"]
    assert c.residuals["stretches"] >= 12
    before, after = c.residuals["g_norm_before"], c.residuals["g_norm_after"]
    assert before["sd_over_poses"] > 0.03
    assert after["sd_over_poses"] < 1e-3 and after["max_dev_over_poses"] < 1e-3


def test_sensor_csv_errors(shared_data, tmp_path):
    d = shared_data / "imucal_ferraris"
    with pytest.raises(RecordingFormatError, match="column 'acc_q'.*no such column"):
        read_sensor_csv(d / "annotated_session.csv", columns=["acc_x", "acc_y", "acc_q"], rate_hz=204.8)
    with pytest.raises(RecordingFormatError, match="counts_per_g"):
        read_sensor_csv(d / "annotated_session.csv", columns=["acc_x", "acc_y", "acc_z"], rate_hz=204.8,
                        units="counts")
    with pytest.raises(RecordingFormatError, match="time_column .* or rate_hz"):
        read_sensor_csv(d / "annotated_session.csv", columns=["acc_x", "acc_y", "acc_z"])
    p = tmp_path / "bad.csv"
    p.write_text("time,u_x,u_y,u_z\n0,0,0,1\n0.1,0,x,1\n")
    with pytest.raises(RecordingFormatError, match="u_y"):
        read_sensor_csv(p)


def test_cli_multi_position_on_real_data_and_usage_errors(shared_data, tmp_path, capsys):
    from accmocap.calibrate import read_calibration
    from accmocap.cli import main
    d = shared_data / "imucal_ferraris"
    out = tmp_path / "ann.json"
    assert main(["calibrate", str(d / "annotated_session.csv"), "--multi-position", "--columns", "acc_x,acc_y,acc_z",
                 "--rate", "204.8", "--units", "counts", "--counts-per-g", "2048", "--compare-imucal",
                 str(d / "annotated_session_reference_cal.json"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "|g| over static poses: before 1.008" in text and "reference (imucal Ferraris" in text
    cal = read_calibration(out)["acc"]
    assert cal.method == "multi-position (bias-scale)" and cal.residuals["orientations"] == 6
    assert main(["calibrate", str(d / "annotated_session.csv"), "--out", str(out)]) == 2
    assert "choose one of" in capsys.readouterr().err
    assert main(["calibrate", "arm", str(d / "annotated_session.csv"), "--mounting", "--out", str(out)]) == 2
    assert "--mounting needs --reference" in capsys.readouterr().err
