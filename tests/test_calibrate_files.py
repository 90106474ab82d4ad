"""The unit model, the calibration file and the object the pipeline uses."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from accmocap import load_model
from accmocap.calibrate import (CalibrationSet, UnitCalibration, canonical_lower, load_calibrations,
                                read_calibration, rotation_angle_deg, write_calibration)
from accmocap.errors import CalibrationError, InputFileError
from accmocap.kinematics import rotation_from_rpy_deg
from accmocap.simulate import psi_from_angles

angles = st.lists(st.floats(-0.08, 0.08), min_size=6, max_size=6)
triples = st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3)


@settings(max_examples=40, deadline=None)
@given(angles, triples, triples)
def test_apply_undoes_the_simulators_reading_model(psi, scale, bias):
    """reading = diag(scale) Psi^T ideal + b (the simulator's model); apply() must give ideal back."""
    K = np.diag(1 + np.asarray(scale)) @ psi_from_angles(psi).T
    c = UnitCalibration("u", K=K, bias_g=np.asarray(bias))
    ideal = np.random.default_rng(0).normal(size=(20, 3))
    reading = ideal @ K.T + np.asarray(bias)
    np.testing.assert_allclose(c.apply(reading), ideal, atol=1e-12)
    np.testing.assert_allclose(c.distort(c.apply(reading)), reading, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(angles, triples)
def test_canonical_lower_keeps_norms(psi, scale):
    """K = L Q with Q a rotation: |K^-1 r| = |L^-1 r| for every r (what |g| cannot tell apart)."""
    K = np.diag(1 + np.asarray(scale)) @ psi_from_angles(psi).T
    L = canonical_lower(K)
    assert np.allclose(np.triu(L, 1), 0) and np.all(np.diag(L) > 0)
    r = np.random.default_rng(1).normal(size=(10, 3))
    np.testing.assert_allclose(np.linalg.norm(np.linalg.solve(K, r.T), axis=0),
                               np.linalg.norm(np.linalg.solve(L, r.T), axis=0), rtol=1e-10)


def _write(tmp_path, name, units):
    p = tmp_path / name
    write_calibration(p, units)
    return p


def test_round_trip_and_merge_of_two_files(tmp_path):
    model = load_model("link2dof")
    K = np.diag([1.01, 0.99, 1.02])
    intr = _write(tmp_path, "intr.json", {"A": UnitCalibration("A", K=K, bias_g=np.array([0.01, 0, -0.02]),
                                                                noise_cov_g2=np.eye(3) * 25e-6, method="bench")})
    R = rotation_from_rpy_deg([2, -1, 3])
    mount = _write(tmp_path, "mount.json", {"A": UnitCalibration("A", R_attach=R, method="mounting"),
                                            "B": UnitCalibration("B", R_attach=R.T, method="mounting")})
    cal = load_calibrations([intr, mount], model)
    assert isinstance(cal, CalibrationSet)
    c = cal.units["A"]
    np.testing.assert_allclose(c.K, K)
    assert rotation_angle_deg(c.R_attach, R) < 1e-9
    assert c.method == "bench + mounting"
    # the pipeline's interface
    f = np.tile([[0.0, 1.0, 0.0]], (5, 2, 1))
    out = cal.apply_intrinsics(f, ["A", "B"])
    np.testing.assert_allclose(out[:, 0], np.linalg.solve(K, (f[0, 0] - [0.01, 0, -0.02]))[None].repeat(5, 0))
    np.testing.assert_allclose(out[:, 1], f[:, 1])               # B has no intrinsics: unchanged
    m2 = cal.apply_mounting(model)
    np.testing.assert_allclose(m2.unit("A").R_segment_unit, model.unit("A").R_segment_unit @ R, atol=1e-12)
    assert cal.range_g(["A", "B"]) is None
    nc = cal.noise_cov_g2(["A", "B"])
    assert list(nc) == ["A"] and nc["A"].shape == (3, 3)


@pytest.mark.parametrize("edit, match", [
    (lambda d: d.update(version=99), "field 'version' is 99"),
    (lambda d: d.update(format="other"), "field 'format' must be 'accmocap-calibration'"),
    (lambda d: d["units"]["A"].update(K=[[1, 0], [0, 1]]), r"units.A: field 'K' must be finite numbers of shape \(3, 3\)"),
    (lambda d: d["units"]["A"].update(K=[[1, 0, 0], [0, 1, 0], [0, 0, 0]]), "units.A: field 'K' is singular"),
    (lambda d: d["units"]["A"].update(R_attach=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "field 'R_attach' must be a proper rotation"),
    (lambda d: d["units"]["A"].update(bias_g="x"), "field 'bias_g'"),
    (lambda d: d["units"]["A"].update(colour="red"), "unknown field.*colour"),
    (lambda d: d["units"]["A"].update(noise_cov_g2=[[1, 2, 0], [0, 1, 0], [0, 0, 1]]), "noise_cov_g2"),
])
def test_bad_files_name_the_file_and_field(tmp_path, edit, match):
    p = _write(tmp_path, "cal.json", {"A": UnitCalibration("A", K=np.eye(3), bias_g=np.zeros(3))})
    d = json.loads(p.read_text())
    edit(d)
    p.write_text(json.dumps(d))
    with pytest.raises(CalibrationError, match=match) as exc:
        read_calibration(p)
    assert str(p) in str(exc.value)


def test_unknown_unit_and_missing_file(tmp_path):
    p = _write(tmp_path, "cal.json", {"Z": UnitCalibration("Z", K=np.eye(3))})
    with pytest.raises(CalibrationError, match="units.Z: unit 'Z' is not in model 'link2dof'"):
        load_calibrations([p], load_model("link2dof"))
    with pytest.raises(InputFileError, match="does not exist"):
        load_calibrations([tmp_path / "nope.json"], load_model("link2dof"))
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="broken.json: not valid JSON"):
        read_calibration(tmp_path / "broken.json")


def test_capture_cli_reports_calibration_errors(tmp_path, capsys):
    from accmocap import simulate
    from accmocap.cli import main
    from accmocap import make_motion
    m = load_model("link2dof")
    simulate(m, make_motion("static", m), duration_s=1, rate_hz=20).write(tmp_path / "s")
    p = _write(tmp_path, "cal.json", {"A": UnitCalibration("A", K=np.eye(3))})
    d = json.loads(p.read_text())
    d["version"] = 0
    p.write_text(json.dumps(d))
    assert main(["capture", "link2dof", str(tmp_path / "s" / "recording.csv"), "--calibration", str(p),
                 "--out", str(tmp_path / "o")]) == 2
    assert "field 'version' is 0" in capsys.readouterr().err


def test_pipeline_with_calibration_batch_equals_chunked():
    """The calibration is applied per sample: a chunked (streaming) run equals the batch run."""
    from accmocap import CapturePipeline, simulate
    from accmocap import make_motion
    m = load_model("link2dof")
    sim = simulate(m, make_motion("swing", m), duration_s=3, rate_hz=50, seed=2)
    cal = CalibrationSet({"A": UnitCalibration("A", K=np.diag([1.02, 0.98, 1.0]), bias_g=np.array([0.02, 0, 0]),
                                               R_attach=rotation_from_rpy_deg([1, 2, 3]))})
    p = CapturePipeline(m, calibration=cal)
    whole = p.run(sim.recording).angles
    parts = p.run(sim.recording, chunk_size=37).angles
    np.testing.assert_array_equal(whole.q_rad, parts.q_rad)
    assert np.abs(whole.q_rad - CapturePipeline(m).run(sim.recording).angles.q_rad).max() > 1e-3
