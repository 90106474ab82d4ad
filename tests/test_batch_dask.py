"""``accmocap batch`` on a real Dask cluster (2 worker processes, started once for this module and
reached through ``--scheduler``, the path a user's own cluster takes)."""

from __future__ import annotations

import csv
import logging
import shutil

import pytest

from accmocap.batch import MARKER_NAME, read_summary_parquet
from accmocap.cli import main

from _batch_data import add_corrupt, make_study

distributed = pytest.importorskip("dask.distributed")


@pytest.fixture(scope="module")
def scheduler():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=logging.ERROR) as cluster:
        yield cluster.scheduler_address


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    return root, make_study(root, n=4)


def _table(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_batch_equals_capture_and_a_bad_recording_does_not_stop_the_others(scheduler, study, tmp_path, capsys):
    root0, _ = study
    root = tmp_path / "s"
    shutil.copytree(root0, root)
    bad = add_corrupt(root, root / "manifest.csv")
    out = tmp_path / "out"
    rc = main(["batch", str(root / "manifest.csv"), "--model", "arm", "--out", str(out), "--scheduler", scheduler])
    err = capsys.readouterr().err
    assert rc == 1, err                                 # some failed
    rows = _table(out / "batch_summary.csv")
    assert [r["name"] for r in rows] == [f"rec_{i:04d}" for i in range(4)] + list(bad)
    for r in rows[:4]:
        name = r["name"]
        assert r["status"] == "ok" and r["error"] == ""
        ref = tmp_path / "capture" / name
        assert main(["capture", "arm", str(root / name / "recording.csv"), "--out", str(ref),
                     "--truth", str(root / name / "truth.csv")]) == 0
        for f in ("angles.csv", "summary.json"):
            assert (out / name / f).read_bytes() == (ref / f).read_bytes(), f"{name}/{f} differs from capture"
    for r in rows[4:]:
        assert r["status"] == "failed" and r["error_type"] == "RecordingFormatError"
        assert bad[r["name"]] in r["error"]
        assert f"failed {r['name']}:" in err
    par = read_summary_parquet(out / "batch_summary.parquet")
    assert [p["status"] for p in par] == [r["status"] for r in rows]


def test_interrupted_run_restarts_redoing_only_what_is_unfinished(scheduler, study, tmp_path):
    root, manifest = study
    out = tmp_path / "out"
    assert main(["batch", str(manifest), "--out", str(out), "--scheduler", scheduler]) == 0
    reference = {n: {f: (out / n / f).read_bytes() for f in ("angles.csv", "summary.json")}
                 for n in (f"rec_{i:04d}" for i in range(4))}
    # the state a run killed part way leaves behind, made deterministically:
    # rec_0000, rec_0001 finished; rec_0002 renamed its outputs but died before its marker, leaving
    # a half-written temporary too; rec_0003 never started.
    (out / "rec_0002" / MARKER_NAME).unlink()
    (out / "rec_0002" / "angles.csv").write_bytes(reference["rec_0002"]["angles.csv"][:1000])
    (out / "rec_0002" / "angles.csv.part").write_text("time,shoul")
    shutil.rmtree(out / "rec_0003")
    (out / "batch_summary.csv").unlink()
    untouched = {n: (out / n / "angles.csv").stat().st_mtime_ns for n in ("rec_0000", "rec_0001")}

    assert main(["batch", str(manifest), "--out", str(out), "--scheduler", scheduler]) == 0
    rows = {r["name"]: r for r in _table(out / "batch_summary.csv")}
    assert {n: rows[n]["reused"] for n in rows} == {"rec_0000": "true", "rec_0001": "true",
                                                     "rec_0002": "false", "rec_0003": "false"}
    for n, mtime in untouched.items():           # nothing finished was redone
        assert (out / n / "angles.csv").stat().st_mtime_ns == mtime
    for n, files in reference.items():           # and the outputs are the same as an uninterrupted run's
        for f, data in files.items():
            assert (out / n / f).read_bytes() == data, f"{n}/{f}"
        assert (out / n / MARKER_NAME).exists()
    assert not list(out.rglob("*.part"))
    first = {r["name"]: r for r in read_summary_parquet(out / "batch_summary.parquet")}
    for n in rows:
        for col in ("frames_in", "rmse_deg_elbow_1", "flags_motion"):
            assert str(first[n][col]) == rows[n][col] or float(first[n][col]) == pytest.approx(float(rows[n][col]))
