"""`accmocap check`: each common mix-up is made by corrupting a simulated static recording."""

import json

import numpy as np
import pytest

from accmocap import ErrorModel, Recording, load_model, simulate, write_recording_csv
from accmocap.calibrate import check_recording
from accmocap.cli import main
from accmocap.simulate import StaticMotion

POSE_DEG = [30, 20, 70]


@pytest.fixture(scope="module")
def arm_static():
    m = load_model("arm")
    sim = simulate(m, StaticMotion(np.radians(POSE_DEG)), duration_s=4, rate_hz=50, errors=ErrorModel(), seed=1)
    return m, sim.recording


def _corrupt(rec, fn):
    f = rec.f_g.copy()
    fn(f)
    return Recording(rec.time_s, f, rec.unit_names)


def _errors(findings):
    return [(f.kind, f.unit) for f in findings if f.severity == "error"]


def test_clean_recording_passes(arm_static):
    m, rec = arm_static
    for pose in (np.radians(POSE_DEG), None):
        fs = check_recording(m, rec, pose)
        assert fs[0].kind == "ok" and not _errors(fs)


def test_mps2_instead_of_g(arm_static):
    m, rec = arm_static
    fs = check_recording(m, _corrupt(rec, lambda f: f.__imul__(9.80665)), np.radians(POSE_DEG))
    assert sorted(_errors(fs)) == sorted(("units", u) for u in m.unit_names)
    assert "m/s^2" in fs[0].message and "9.80665" in fs[0].fix


def test_axis_with_wrong_sign(arm_static):
    m, rec = arm_static

    def flip(f):
        f[:, 2, 0] *= -1
    fs = check_recording(m, _corrupt(rec, flip), np.radians(POSE_DEG))
    assert _errors(fs) == [("axes", "fa_near")]
    msg = [f.message for f in fs if f.severity == "error"][0]
    assert "axis x has the wrong sign" in msg


def test_swapped_axes(arm_static):
    m, rec = arm_static

    def swap(f):
        f[:, 0, [0, 1]] = f[:, 0, [1, 0]]
    fs = check_recording(m, _corrupt(rec, swap), np.radians(POSE_DEG))
    assert _errors(fs) == [("axes", "ua_near")]
    assert "axes x and y are swapped" in [f.message for f in fs if f.severity == "error"][0]


@pytest.mark.parametrize("with_pose", [True, False])
def test_unit_on_the_wrong_segment(arm_static, with_pose):
    m, rec = arm_static

    def move(f):      # ua_far strapped on the forearm: it reads what the forearm units read
        f[:, 1] = f[:, 3] + 0.001
    fs = check_recording(m, _corrupt(rec, move), np.radians(POSE_DEG) if with_pose else None)
    assert _errors(fs) == [("segment", "ua_far")]
    assert "matches segment 'forearm'" in [f.message for f in fs if f.severity == "error"][0]


def test_cli_exit_status(arm_static, tmp_path, capsys):
    m, rec = arm_static
    good, bad = tmp_path / "good.csv", tmp_path / "bad.csv"
    write_recording_csv(good, rec)
    write_recording_csv(bad, _corrupt(rec, lambda f: f.__imul__(9.80665)))
    assert main(["check", "arm", str(good), "--pose", "30,20,70"]) == 0
    assert "ok: all units agree" in capsys.readouterr().out
    assert main(["check", "arm", str(bad), "--json"]) == 2
    out = json.loads(capsys.readouterr().out)
    assert {d["kind"] for d in out if d["severity"] == "error"} == {"units"}
    assert main(["check", "arm", str(good), "--pose", "30,20"]) == 2
    assert "model 'arm' has 3 DOF" in capsys.readouterr().err
