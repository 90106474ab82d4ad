"""References with gaps (issue 13, item 4): NaN allowed in truth and reference files, those samples left
out of every score and counted; checked against an independent computation on the same samples."""

import numpy as np
import pytest

from accmocap import ErrorModel, load_model, simulate
from accmocap.calibrate.reference import reference_stretches
from accmocap.capture import capture_files
from accmocap.io.tables import AnglesTable, read_angles_csv, write_angles_csv
from accmocap.report.metrics import angle_errors, resample_truth
from accmocap import make_motion
from accmocap.simulate.motions import PiecewiseStaticMotion


def gappy(q_rad, frac, rng):
    """q with about ``frac`` of its rows NaN, in runs of 5-30 samples (optical gaps), per DOF."""
    q = q_rad.copy()
    n, d = q.shape
    for k in range(d):
        lost = np.zeros(n, bool)
        while lost.mean() < frac:
            a = int(rng.integers(0, n - 30))
            lost[a:a + int(rng.integers(5, 31))] = True
        q[lost, k] = np.nan
    return q


def test_truth_with_ten_percent_nan_scores_correctly(tmp_path):
    m = load_model("arm")
    sim = simulate(m, make_motion("arm-swing", m), duration_s=6.0, rate_hz=50.0, errors=ErrorModel(), seed=3)
    sim.write(tmp_path / "sim")
    rng = np.random.default_rng(7)
    q_gap = gappy(sim.truth.q_rad, 0.10, rng)
    write_angles_csv(tmp_path / "truth_gaps.csv", AnglesTable(sim.truth.time_s, q_gap, m.dof_names))
    res = capture_files(m, tmp_path / "sim" / "recording.csv", tmp_path / "out", method="gravity",
                        truth=tmp_path / "truth_gaps.csv")
    got = res.summary["errors_deg"]
    # independent: the estimate and the truth share the sample times, so the errors are plain
    # differences on the rows where both are numbers (the file's 6 decimals of a degree: tolerance 1e-5 deg)
    est = read_angles_csv(res.paths["angles"], m, allow_nan=True)
    true_deg = np.round(np.degrees(q_gap), 6)
    for k, name in enumerate(m.dof_names):
        e = (np.degrees(est.q_rad[:, k]) - true_deg[:, k] + 180.0) % 360.0 - 180.0
        ok = np.isfinite(e)
        assert got[name]["truth_missing"] == int(np.isnan(q_gap[:, k]).sum())
        assert 0.09 <= got[name]["truth_missing"] / len(e) <= 0.2
        assert got[name]["samples"] == int(ok.sum())
        assert got[name]["skipped"] == int((~ok).sum())
        assert got[name]["rmse"] == pytest.approx(np.sqrt(np.mean(e[ok] ** 2)), abs=1e-5)
        assert got[name]["max"] == pytest.approx(np.abs(e[ok]).max(), abs=1e-5)
        assert got[name]["mean"] == pytest.approx(e[ok].mean(), abs=1e-5)


def test_resampled_truth_keeps_gaps_as_gaps_and_interpolates_elsewhere():
    t_true = np.arange(10) * 0.1
    q = np.radians(np.arange(10.0))[:, None] * 10          # 0, 10, ..., 90 deg: linear in time
    q[4, 0] = np.nan
    est = AnglesTable(np.array([0.05, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55]), np.zeros((7, 1)), ["j_1"])
    r = np.degrees(resample_truth(est, AnglesTable(t_true, q, ["j_1"]))[:, 0])
    # 0.35 and 0.45 bracket the NaN at 0.4; 0.3 and 0.5 are exact finite samples
    np.testing.assert_allclose(r, [5.0, 30.0, np.nan, np.nan, np.nan, 50.0, 55.0], atol=1e-12)


def test_reference_with_gaps_leaves_those_samples_out_of_calibration_stretches():
    m = load_model("link2dof")
    poses = np.radians([[0.0, 0.0], [20.0, 0.0], [50.0, 0.0]])
    sim = simulate(m, PiecewiseStaticMotion(poses, hold_s=4.0), rate_hz=50.0, seed=1)
    ref_q = sim.truth.q_rad.copy()
    ref_q[100:110] = np.nan                                   # a gap inside the second pose
    ref = AnglesTable(sim.truth.time_s, ref_q, m.dof_names)
    with pytest.warns(Warning, match=r"NaN at 10 of 600 recording samples"):
        st, q_p = reference_stretches(m, sim.recording, ref)
    assert np.isfinite(q_p).all()
    for s in st:
        assert not (s.start < 110 and s.stop > 100)           # no stretch contains a gap sample
    # the poses found are the true ones (static, noise-free reference)
    for p in poses:
        assert np.min(np.abs(q_p - p).max(axis=1)) < 1e-9
