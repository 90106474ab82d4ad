"""The trust benchmark (accmocap.experiments.trust) and the simulator's fault functions
(accmocap.simulate.faults): what is deterministic about them."""

import csv
import json
import warnings

import numpy as np
import pytest

from accmocap.capture.pipeline import CapturePipeline
from accmocap.cli import main
from accmocap.experiments import trust as T
from accmocap.simulate import faults


# --------------------------------------------------------------------------- faults
def test_sample_and_hold_repeats_each_value_hold_rows():
    f = np.arange(30, dtype=float).reshape(10, 1, 3)
    h = faults.sample_and_hold(f, 3)
    np.testing.assert_array_equal(h[:, 0, 0], [0, 0, 0, 9, 9, 9, 18, 18, 18, 27])
    np.testing.assert_array_equal(faults.sample_and_hold(f, 1), f)


def test_spikes_and_dropouts_touch_only_what_they_report():
    rng = np.random.default_rng(1)
    f = np.zeros((200, 2, 3))
    s, where = faults.spikes(f, 3, 5.0, rng)
    changed = (s != 0).any(axis=2)
    np.testing.assert_array_equal(changed, where)
    assert np.all(np.abs(s[s != 0]) == 5.0) and 1 <= where.sum() <= 3
    d, where = faults.dropouts(f, 2, 10, rng)
    np.testing.assert_array_equal(np.isnan(d).any(axis=2), where)
    assert np.isnan(d[where]).all() and 2 <= where.sum() <= 20


def test_timing_jitter_is_the_reading_at_the_jittered_time():
    # a reading sin(w t): with jitter d it must read sin(w (t + d)) to first order (error <= (w d)^2 / 2)
    t = np.arange(2000) / 100.0
    w = 2 * np.pi * 0.5
    f = np.sin(w * t)[:, None, None] * np.ones((1, 1, 3))
    rng = np.random.default_rng(3)
    j = faults.timing_jitter(t, f, 2.0, rng)
    d = np.random.default_rng(3).standard_normal((2000, 1)) * 2e-3           # the same draws
    exact = np.sin(w * (t[:, None] + d))
    # per sample: the neglected second-order term (w d)^2 / 2, plus 1e-5 for the central difference
    # of a 0.5 Hz sine at 100 Hz (relative error (w dt)^2 / 6 = 1.6e-5 of w d)
    bound = (w * d[1:-1]) ** 2 / 2 + 1e-5
    assert np.all(np.abs(j[1:-1, :, 0] - exact[1:-1]) <= bound)


def test_soft_tissue_wobble_has_the_asked_sd():
    rng = np.random.default_rng(4)
    f = np.zeros((5000, 2, 3))
    w = faults.soft_tissue_wobble(f, 100.0, 12.0, rng)
    np.testing.assert_allclose(w.std(axis=0), 0.012, rtol=1e-9)   # scaled to exactly the asked sd


# --------------------------------------------------------------------------- the family
def test_family_is_reproducible_and_covers_every_class():
    a = [T.make_case(7, i, duration_s=2.0) for i in range(4)]
    b = [T.make_case(7, i, duration_s=2.0) for i in range(4)]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.recording.f_g, y.recording.f_g)
        np.testing.assert_array_equal(x.truth_q_rad, y.truth_q_rad)
        assert x.info == y.info
    assert {c.cls for c in a} == set(T.CLASSES)
    other = T.make_case(8, 0, duration_s=2.0)
    assert other.recording.f_g.shape != a[0].recording.f_g.shape or \
        not np.array_equal(np.nan_to_num(other.recording.f_g), np.nan_to_num(a[0].recording.f_g))
    for c in a + [T.make_case(7, i, 2.0) for i in range(4, 40)]:
        m = c.model
        assert 1 <= len(m.joints) <= 4 and m.ndof <= T.MAX_DOF
        assert all(1 <= len(m.units_on(s)) <= 3 for s in m.segments)
        # every DOF of the truth inside the limits the model declares
        assert np.all(np.abs(np.degrees(c.truth_q_rad)) <= T.LIMIT_DEG)
    big = [T.make_case(7, i, 2.0) for i in range(40)]
    # the family has units off the segment line and rotated units, and 1-, 2- and 3-DOF joints
    assert any(not np.allclose(u.R_segment_unit, np.eye(3)) for c in big for u in c.model.units)
    assert any(abs(u.position_m[0]) > 0.01 for c in big for u in c.model.units)
    assert {j.ndof for c in big for j in c.model.joints} == {1, 2, 3}


def test_case_scores_equal_an_independent_recomputation():
    case = T.make_case(0, 11, duration_s=2.0)        # 'singular', small
    r = T.run_case(case)
    assert r["class"] == "singular" and "auto" in r["methods"] and "gravity" in r["methods"]
    common = [case.model.dof_names.index(d) for d in r["common_dofs"]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = CapturePipeline(case.model, method="gravity").run(case.recording)
    diff = (res.angles.q_rad - case.truth_q_rad + np.pi) % (2 * np.pi) - np.pi     # on the circle
    rmse = np.degrees(np.sqrt(np.nanmean(diff[:, common] ** 2, axis=0)))
    got = r["methods"]["gravity"]
    np.testing.assert_allclose(list(got["rmse_deg"].values()), rmse, rtol=1e-12)
    assert got["worst_rmse_deg"] == pytest.approx(rmse.max(), rel=1e-12)
    sd = res.angles.sd_rad[:, common]
    ok = np.isfinite(diff[:, common]) & np.isfinite(sd)
    inside = (np.abs(diff[:, common]) <= 1.96 * sd)[ok]
    assert got["coverage_n"] == ok.sum() and got["coverage_in"] == inside.sum()


def test_class_table_pools_the_cases():
    results = [T.run_case(T.make_case(3, i, duration_s=1.5)) for i in range(4)]
    table = T.class_table(results)
    for row in table:
        rs = [r for r in results if row["class"] in ("all", r["class"]) and row["method"] in r["methods"]]
        v = [r["methods"][row["method"]] for r in rs]
        assert row["cases"] == len(v)
        n_in, n = sum(x["coverage_in"] for x in v), sum(x["coverage_n"] for x in v)
        if n:
            assert row["pooled_coverage"] == pytest.approx(n_in / n)
        assert row["max_worst_rmse_deg"] == pytest.approx(max(x["worst_rmse_deg"] for x in v))
    v = T.verdicts(results)
    assert v[0][1] == all(T._accuracy_ok(r) for r in results)
    # the accuracy rule itself, on made-up numbers
    mk = lambda d, g: {"methods": {"auto": {"worst_rmse_deg": d}, "gravity": {"worst_rmse_deg": g}}}  # noqa: E731
    assert T._accuracy_ok(mk(1.35, 1.0)) and not T._accuracy_ok(mk(1.36, 1.0))


def test_cli_trust_writes_per_case_results(tmp_path, capsys):
    rc = main(["experiment", "trust", "--cases", "4", "--duration", "1.5", "--no-real", "--out", str(tmp_path)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "verdicts" in out and "static-jumps" in out
    data = json.loads((tmp_path / "trust.json").read_text())
    assert len(data["cases"]) == 4
    with open(tmp_path / "trust_cases.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == sum(len(c["methods"]) for c in data["cases"])
    assert main(["experiment", "trust", "--cases", "0", "--no-real"]) == 2
