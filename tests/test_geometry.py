"""Geometry calibration (issue 13, item 6): joint centres and lever arms from free motion, against the
simulator's true geometry (independent: the model the readings were made from)."""

import json
import warnings

import numpy as np
import pytest

from accmocap import BodyModel, ErrorModel, load_model, make_motion, simulate
from accmocap.calibrate.geometry import calibrate_geometry
from accmocap.cli import main
from accmocap.errors import CalibrationError
from accmocap.io.calibration import load_calibrations
from accmocap.io.tables import write_recording_csv
from accmocap.simulate.gyro import GyroErrorModel

CHAIN = BodyModel.build("chain3", [
    {"name": "hip", "parent": "world", "segment": "thigh", "origin": [0, 0, 0], "axes": "zx",
     "limits": [[-90, 90], [-90, 90]]},
    {"name": "knee", "parent": "thigh", "segment": "shank", "origin": [0.01, -0.40, 0.02], "axes": "zx",
     "limits": [[-90, 90], [-90, 90]]},
    {"name": "ankle", "parent": "shank", "segment": "foot", "origin": [0.0, -0.38, -0.01], "axes": "z",
     "limits": [[-90, 90]]}],
    [{"name": "t", "segment": "thigh", "position": [0.03, -0.2, 0.05]},
     {"name": "s", "segment": "shank", "position": [-0.02, -0.15, 0.04]},
     {"name": "f", "segment": "foot", "position": [0.06, -0.04, 0.0]}])


# Units after an intrinsic calibration: accelerometer noise 5 mg, 12-bit ADC over +-5 g; gyroscope noise
# 0.1 deg/s, bias up to 1 deg/s with its random walk, accelerometer-gyroscope misalignment 0.5 deg. Scale,
# misalignment and accelerometer bias are left out: uncalibrated (20 mg bias, 2 % scale) they bias the lever
# arms of units t and s by 37-74 mm on the chain3 model (seeds 1-3; the centripetal accelerations, ~0.2 m/s^2, are of the
# size of a 20 mg bias), so geometry is calibrated after the intrinsics.
ACC = ErrorModel(bias_mg=0.0, scale_pct=0.0, misalign_deg=0.0)
GYRO = GyroErrorModel(scale_pct=0.0, misalign_deg=0.0, g_sens_dps_per_g=0.0)


def _sim(model, seed, duration_s=20.0):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(model, make_motion("swing", model), duration_s=duration_s, rate_hz=100.0, seed=seed,
                        errors=ACC, gyro=GYRO)


@pytest.mark.parametrize("model", [load_model("arm"), CHAIN], ids=["arm", "chain3"])
@pytest.mark.parametrize("seed", [1, 2])
def test_recovers_joint_centres_and_lever_arms_within_5_mm(model, seed):
    """Sensor errors ACC and GYRO above. 5 mm: the issue's target; the errors seen are 0.2-2.5 mm."""
    sim = _sim(model, seed)
    res = calibrate_geometry(model, sim.recording)

    def observable(err, joint):
        """A hinge's centre can sit anywhere on its axis (every point of the axis belongs to both segments):
        only the error across the axis is defined."""
        if joint.ndof == 1:
            a = joint.axis_vectors[0]          # the same vector in the parent and (at any angle) the child
            err = err - (err @ a) * a
        return np.abs(err).max()

    for u in model.units:
        j = model.joint_of_segment(u.segment)
        err = observable(res.units[u.name].position_m - u.position_m, j)
        assert err < 5e-3, (u.name, err)
        assert np.all(np.asarray(res.units[u.name].std_errors["position_m"]) > 0)
    for j in model.joints[1:]:
        r = res.report["joints"][j.name]
        err = observable(np.asarray(r["origin_m"]) - j.origin_m, j)
        assert err < 5e-3, (j.name, r["origin_m"])
    # a hinge: its axis direction is found unobservable and said so; 2-DOF joints are fully observed
    for j in model.joints:
        assert (res.report["joints"][j.name]["axial"] is None) == (j.ndof == 1 and j.parent != "world")


def test_cli_writes_the_calibration_file_and_capture_applies_it(tmp_path, capsys):
    true = load_model("arm")
    sim = _sim(true, 3, duration_s=12.0)
    write_recording_csv(tmp_path / "rec.csv", sim.recording)
    # the user's model has wrong geometry (lever arms 3-4 cm off, elbow 3 cm off)
    d = true.to_dict()
    d["joints"][1]["origin"] = [0.0, -0.27, 0.0]
    for u in d["units"]:
        u["position"] = [0.0, u["position"][1] + 0.04, 0.0]
    wrong = BodyModel.build("arm_wrong", d["joints"], d["units"], d["gravity"])
    (tmp_path / "wrong.toml").write_text(wrong.to_toml())
    assert main(["calibrate", str(tmp_path / "wrong.toml"), str(tmp_path / "rec.csv"), "--geometry",
                 "--out", str(tmp_path / "geom.json")]) == 0
    out = capsys.readouterr().out
    assert "joint elbow: origin" in out and "unit fa_far: position" in out
    data = json.loads((tmp_path / "geom.json").read_text())
    assert data["format"] == "accmocap-calibration" and "elbow" in data["joints"]
    assert set(data["units"]) == set(true.unit_names)
    cal = load_calibrations([tmp_path / "geom.json"], wrong)
    fixed = cal.apply_mounting(wrong)
    for u in true.units:
        assert np.abs(fixed.unit(u.name).position_m - u.position_m).max() < 5e-3
    assert np.abs(fixed.joint("elbow").origin_m - true.joint("elbow").origin_m).max() < 5e-3
    assert main(["capture", str(tmp_path / "wrong.toml"), str(tmp_path / "rec.csv"), "--calibration",
                 str(tmp_path / "geom.json"), "--out", str(tmp_path / "cap")]) == 0


def test_without_gyroscope_the_accelerometer_only_path_is_taken():
    """Without gyroscope columns the accelerometer-only path runs (its accuracy and refusals:
    tests/test_geometry_accel.py)."""
    m = load_model("arm")
    sim = simulate(m, make_motion("swing", m), duration_s=2.0, rate_hz=50.0, seed=0)
    assert calibrate_geometry(m, sim.recording).report["path"] == "accelerometer-only"


def test_with_gyroscopes_the_report_names_the_path():
    res = calibrate_geometry(CHAIN, _sim(CHAIN, 1, duration_s=5.0).recording)
    assert res.report["path"] == "gyroscope"
