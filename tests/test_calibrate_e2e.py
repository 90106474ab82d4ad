"""End to end through the CLI: bench intrinsics + body mounting -> `capture --calibration` (twice)."""

from dataclasses import replace

import numpy as np

from accmocap import load_model, read_angles_csv, simulate
from accmocap.cli import main
from accmocap.simulate import PiecewiseStaticMotion

from _calib_helpers import DONE_WHEN, bench_session

TEST_POSES_DEG = [[30, 20], [-40, 60], [10, -30], [45, 120]]


def _pose_mean_errors(angles_csv, model, hold_s):
    tab = read_angles_csv(angles_csv, model)
    out = []
    for p, pose in enumerate(TEST_POSES_DEG):
        sel = (tab.time_s >= p * hold_s + 0.5) & (tab.time_s < (p + 1) * hold_s - 0.5)
        out.append(np.abs(np.degrees(tab.q_rad[sel]).mean(axis=0) - pose))
    return np.array(out)           # (poses, DOF) |mean error| in degrees


def test_static_angles_after_both_calibrations_within_0p05_deg(tmp_path, capsys):
    model = load_model("link2dof")
    units = DONE_WHEN.draw(2, np.random.default_rng(11))
    _, bench = bench_session(units=units)
    bench.write(tmp_path / "bench")
    body_units = [replace(u, attach_rpy_deg=np.random.default_rng(12 + i).uniform(-3, 3, 3)) for i, u in
                  enumerate(units)]
    body = simulate(model, PiecewiseStaticMotion(np.radians([[0, 0], [60, 0]]), 10.0), rate_hz=50,
                    errors=body_units, seed=13)
    body.write(tmp_path / "body")
    hold = 10.0
    test = simulate(model, PiecewiseStaticMotion(np.radians(TEST_POSES_DEG), hold), rate_hz=50, errors=body_units,
                    seed=14)
    test.write(tmp_path / "test")
    d = str(tmp_path)
    assert main(["calibrate", "link2dof", f"{d}/bench/recording.csv", "--reference", f"{d}/bench/truth.csv",
                 "--out", f"{d}/intrinsics.json"]) == 0
    assert main(["calibrate", "link2dof", f"{d}/body/recording.csv", "--mounting", "--reference",
                 f"{d}/body/truth.csv", "--calibration", f"{d}/intrinsics.json", "--out", f"{d}/mounting.json"]) == 0
    # static poses held then jumped between instantly: the gravity-only method is the exact estimator here
    g = ["--method", "gravity"]
    assert main(["capture", "link2dof", f"{d}/test/recording.csv", "--out", f"{d}/raw", *g]) == 0
    assert main(["capture", "link2dof", f"{d}/test/recording.csv", "--calibration", f"{d}/intrinsics.json",
                 "--calibration", f"{d}/mounting.json", "--out", f"{d}/cal", *g]) == 0
    before = _pose_mean_errors(f"{d}/raw/angles.csv", model, hold)
    after = _pose_mean_errors(f"{d}/cal/angles.csv", model, hold)
    print("before", before.round(3).tolist(), "after", after.round(4).tolist())
    assert before.mean() > 1.0 and before.max() > 3.0     # off by degrees before
    assert after.max() < 0.05
    # the intrinsics alone are not enough: the mounting rotation matters
    assert main(["capture", "link2dof", f"{d}/test/recording.csv", "--calibration", f"{d}/intrinsics.json",
                 "--out", f"{d}/intr", *g]) == 0
    assert _pose_mean_errors(f"{d}/intr/angles.csv", model, hold).max() > 0.5


def test_multi_position_then_mounting_also_reaches_0p05_deg():
    """The reference-free frame (x along sensing axis x) differs from the nominal frame by a rotation of
    a few degrees; the mounting calibration absorbs it."""
    from accmocap.calibrate import CalibrationSet, calibrate_mounting, calibrate_multi_position
    from accmocap.capture import capture
    model = load_model("link2dof")
    units = DONE_WHEN.draw(2, np.random.default_rng(21))
    _, bench = bench_session(units=units)
    intr = calibrate_multi_position(bench.recording, params="full")
    body_units = [replace(u, attach_rpy_deg=np.random.default_rng(22 + i).uniform(-3, 3, 3)) for i, u in
                  enumerate(units)]
    body = simulate(model, PiecewiseStaticMotion(np.radians([[0, 0], [60, 0]]), 10.0), rate_hz=50,
                    errors=body_units, seed=23)
    mount = calibrate_mounting(model, body.recording, body.truth, CalibrationSet(intr.units))
    both = CalibrationSet({n: intr.units[n].merged(mount.units[n]) for n in model.unit_names})
    test = simulate(model, PiecewiseStaticMotion(np.radians(TEST_POSES_DEG), 10.0), rate_hz=50, errors=body_units,
                    seed=24)
    idx = (test.recording.time_s // 10.0).astype(int)

    def worst(cal):
        q = np.degrees(capture(model, test.recording, method="gravity", calibration=cal).angles.q_rad)
        return max(np.abs(q[idx == i][25:-25].mean(axis=0) - p).max() for i, p in enumerate(TEST_POSES_DEG))

    assert worst(CalibrationSet(intr.units)) > 0.3        # intrinsics alone: the frame rotation remains
    assert worst(both) < 0.05
