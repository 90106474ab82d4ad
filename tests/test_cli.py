"""The command line: simulate -> capture end to end; bad input exits 2 with one 'error:' line."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from accmocap import capture, load_model, read_angles_csv, read_recording_csv
from accmocap.cli import main

SRC = str(Path(__file__).resolve().parents[1] / "src")


def run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_simulate_then_capture_in_process(tmp_path, capsys):
    rc, out, err = run(capsys, "simulate", "link2dof", "--motion", "table1", "--out", str(tmp_path / "sim"),
                       "--duration", "6", "--rate", "50", "--seed", "3")
    assert rc == 0, err
    assert "simulated 300 frames of 'link2dof'" in out
    for f in ("recording.csv", "truth.csv", "errors.json"):
        assert (tmp_path / "sim" / f).is_file()
    m = load_model("link2dof")
    rec = read_recording_csv(tmp_path / "sim" / "recording.csv", m)
    assert len(rec) == 300 and rec.rate_hz == pytest.approx(50)
    assert json.loads((tmp_path / "sim" / "errors.json").read_text())["seed"] == 3
    rc, out, err = run(capsys, "capture", "link2dof", str(tmp_path / "sim" / "recording.csv"), "--out",
                       str(tmp_path / "cap"), "--method", "gravity", "--truth", str(tmp_path / "sim" / "truth.csv"),
                       "--range-g", "5")
    assert rc == 0, err
    est = read_angles_csv(tmp_path / "cap" / "angles.csv", m)
    truth = read_angles_csv(tmp_path / "sim" / "truth.csv", m)
    assert {"joint_flags", "A_status", "B_status"} <= set(est.extra)
    # static poses with realistic errors: the gravity method is within a couple of degrees
    err_deg = np.degrees(np.abs(est.q_rad - truth.q_rad))
    assert np.median(err_deg) < 2.0
    summary = json.loads((tmp_path / "cap" / "summary.json").read_text())
    assert summary["method"] == "gravity" and summary["frames_in"] == 300
    assert summary["errors_deg"]["joint_1"]["rmse"] == pytest.approx(np.sqrt(np.mean(err_deg[:, 0] ** 2)), rel=1e-3)


def test_ideal_simulation_captures_exactly(tmp_path, capsys):
    rc, _, err = run(capsys, "simulate", "arm", "--motion", "static:30,20,60", "--ideal", "--out", str(tmp_path),
                     "--duration", "0.5")
    assert rc == 0, err
    rc, _, err = run(capsys, "capture", "arm", str(tmp_path / "recording.csv"), "--out", str(tmp_path / "c"),
                     "--method", "gravity")
    assert rc == 0, err
    est = read_angles_csv(tmp_path / "c" / "angles.csv", load_model("arm"))
    np.testing.assert_allclose(np.degrees(est.q_rad), np.broadcast_to([30, 20, 60], est.q_rad.shape), atol=1e-5)


def test_simulate_from_an_angles_csv(tmp_path, capsys):
    t = np.arange(0, 2, 0.01)
    q = np.degrees(0.4 * np.sin(2 * np.pi * t))
    (tmp_path / "m.csv").write_text("time,hinge_1\n" + "\n".join(f"{a:.3f},{b:.6f}" for a, b in zip(t, q)) + "\n")
    rc, out, err = run(capsys, "simulate", "pendulum", "--motion", str(tmp_path / "m.csv"), "--rate", "40",
                       "--out", str(tmp_path / "s"), "--ideal")
    assert rc == 0, err
    truth = read_angles_csv(tmp_path / "s" / "truth.csv", load_model("pendulum"))
    assert len(truth) == 80                 # the table's 1.99 s at 40 Hz
    mid = (truth.time_s > 0.3) & (truth.time_s < 1.7)
    np.testing.assert_allclose(truth.q_rad[mid, 0], 0.4 * np.sin(2 * np.pi * truth.time_s[mid]), atol=1e-4)


@pytest.mark.parametrize("argv, match", [
    (["simulate", "armm", "--out", "{tmp}/o"], "unknown model 'armm'"),
    (["simulate", "arm", "--motion", "wobble", "--out", "{tmp}/o"], "unknown motion 'wobble'"),
    (["simulate", "{tmp}/bad.toml", "--out", "{tmp}/o"], "malformed TOML"),
    (["simulate", "{tmp}/nogravity.toml", "--out", "{tmp}/o"], "'gravity' must be a unit vector"),
    (["simulate", "arm", "--out", "{tmp}/o", "--range-g", "0"], "needs a measurement range.*--adc-bits 0"),
    (["capture", "arm", "{tmp}/missing.csv", "--out", "{tmp}/o"], "recording '.*missing.csv' does not exist"),
    (["capture", "arm", "{tmp}/pend.csv", "--out", "{tmp}/o"], "recording has 7 columns, expected 13 .*missing ua_near_x.*unexpected A_x"),
    (["capture", "pendulum", "{tmp}/nan.csv", "--out", "{tmp}/o"], "row 3, column 'B_y': is 'nan'"),
    (["capture", "pendulum", "{tmp}/pend.csv", "--out", "{tmp}/o", "--method", "magic"], "unknown method 'magic'"),
])
def test_bad_input_exits_2_with_one_error_line(tmp_path, capsys, argv, match):
    (tmp_path / "bad.toml").write_text("name = 'x'\n[[joints]\n")
    (tmp_path / "nogravity.toml").write_text(
        'gravity = [0, -9.81, 0]\n[[joints]]\nname="j"\nparent="world"\nsegment="s"\norigin=[0,0,0]\naxes="z"\n')
    (tmp_path / "pend.csv").write_text("time,A_x,A_y,A_z,B_x,B_y,B_z\n0,0,1,0,0,1,0\n0.1,0,1,0,0,1,0\n")
    (tmp_path / "nan.csv").write_text("time,A_x,A_y,A_z,B_x,B_y,B_z\n0,0,1,0,0,1,0\n0.1,0,1,0,0,nan,0\n")
    rc, out, err = run(capsys, *[a.format(tmp=tmp_path) for a in argv])
    assert rc == 2
    assert err.startswith("error: ") and "Traceback" not in err
    assert re.search(match, err), err


def test_usage_errors_exit_2(capsys, tmp_path):
    rc, _, err = run(capsys, "simulate", "arm", "--out", str(tmp_path), "--rate", "-5")
    assert rc == 2 and "--rate" in err and "Traceback" not in err


def test_unobservable_dof_warns_on_the_command_line(tmp_path, capsys):
    (tmp_path / "turn.toml").write_text(
        '[[joints]]\nname="turn"\nparent="world"\nsegment="s"\norigin=[0,0,0]\naxes="y"\n'
        '[[units]]\nname="u"\nsegment="s"\nposition=[0.1,0,0]\n')
    rc, _, err = run(capsys, "simulate", str(tmp_path / "turn.toml"), "--out", str(tmp_path / "s"), "--ideal",
                     "--duration", "1")
    assert rc == 0, err
    rc, _, err = run(capsys, "capture", str(tmp_path / "turn.toml"), str(tmp_path / "s" / "recording.csv"),
                     "--out", str(tmp_path / "c"), "--method", "gravity")
    assert rc == 0
    assert "warning: gravity cannot observe turn_1 (rotation about the vertical)" in err
    est = read_angles_csv(tmp_path / "c" / "angles.csv", dof_names=["turn_1"], allow_nan=True)
    assert np.isnan(est.q_rad).all()


def test_subprocess_python_m_accmocap(tmp_path):
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    ok = subprocess.run([sys.executable, "-m", "accmocap", "simulate", "pendulum", "--motion", "pendulum",
                         "--duration", "1", "--out", str(tmp_path / "s")], capture_output=True, text=True, env=env)
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "s" / "recording.csv").is_file()
    bad = subprocess.run([sys.executable, "-m", "accmocap", "capture", "pendulum", str(tmp_path / "none.csv"),
                          "--out", str(tmp_path / "c")], capture_output=True, text=True, env=env)
    assert bad.returncode == 2
    assert bad.stderr.startswith("error: recording") and "Traceback" not in bad.stderr


def test_capture_fusion_option(tmp_path, capsys):
    """--fusion picks the gravity method's fusion level; both agree with the truth on static poses, and a
    method without that option is refused with exit status 2."""
    rc, _, err = run(capsys, "simulate", "link2dof", "--motion", "static:20,10", "--out", str(tmp_path / "s"),
                     "--duration", "2", "--bias-mg", "0", "--scale-pct", "0", "--misalign-deg", "0")
    assert rc == 0, err
    rec = str(tmp_path / "s" / "recording.csv")
    m = load_model("link2dof")
    means, libs = {}, {}
    for mode in ("measurement", "information"):
        rc, _, err = run(capsys, "capture", "link2dof", rec, "--out", str(tmp_path / mode), "--method", "gravity",
                         "--fusion", mode)
        assert rc == 0, err
        got = read_angles_csv(tmp_path / mode / "angles.csv", m).q_rad
        means[mode] = np.degrees(got).mean(axis=0)
        np.testing.assert_allclose(means[mode], [20, 10], atol=0.05)
        # the option reaches the method: the file holds that fusion's angles (the CSV's 6 decimals of a
        # degree round by 5e-7 deg)
        lib = capture(m, read_recording_csv(rec, m), method="gravity", fusion=mode).angles.q_rad
        np.testing.assert_allclose(np.degrees(got), np.degrees(lib), atol=6e-7, rtol=0)
        libs[mode] = np.degrees(lib)
    # which the comparison above can tell apart: the two fusions differ by far more than the rounding
    assert np.abs(libs["measurement"] - libs["information"]).max() > 1e-4
    rc, _, err = run(capsys, "capture", "link2dof", rec, "--out", str(tmp_path / "d"), "--method", "dual",
                     "--fusion", "information")
    assert rc == 2 and "method 'dual' has no option 'fusion'" in err and "Traceback" not in err
