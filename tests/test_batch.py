"""Batch building blocks without a Dask cluster: discovery, the per-recording worker and its
completion marker, the summary table, and synthetic studies."""

from __future__ import annotations

import csv
from pathlib import Path
import json

import numpy as np
import pytest

from accmocap import load_model, read_angles_csv
from accmocap.batch import (MARKER_NAME, Job, discover_jobs, process_job, read_summary_parquet, simulate_study,
                            write_summary)
from accmocap.capture import capture_files
from accmocap.cli import main
from accmocap.errors import InputFileError, RecordingFormatError

from _batch_data import add_corrupt, make_study


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    return root, make_study(root, n=3)


def _job(root, name, **kw):
    d = root / name
    return Job(name, str(d / "recording.csv"), "arm", truth=str(d / "truth.csv") if (d / "truth.csv").exists()
               else None, **kw)


# ---------------------------------------------------------------------------- discovery
def test_folder_discovery_finds_files_and_subfolders_and_says_what_it_skipped(study, tmp_path):
    root, _ = study
    (tmp_path / "a.csv").write_text((root / "rec_0000" / "recording.csv").read_text())
    (tmp_path / "b").mkdir()
    for f in ("recording.csv", "truth.csv"):
        (tmp_path / "b" / f).write_text((root / "rec_0001" / f).read_text())
    (tmp_path / "c").mkdir()
    (tmp_path / "list.csv").write_text("recording\nb/recording.csv\n")
    (tmp_path / "notes.txt").write_text("x")
    jobs, notes = discover_jobs(tmp_path, model="arm", exclude=tmp_path / "out")
    assert [j.name for j in jobs] == ["a", "b"]
    assert jobs[0].truth is None and jobs[1].truth == str((tmp_path / "b" / "truth.csv").resolve())
    assert any("c/: no recording.csv" in n for n in notes)
    assert any("list.csv: it is a manifest" in n for n in notes)
    assert any("notes.txt" in n for n in notes)


def test_manifest_rows_resolve_relative_paths_and_take_defaults(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "m.toml").write_text("")
    (tmp_path / "sub" / "list.csv").write_text(
        "recording,model,calibration,truth,subject\n"
        "../x/recording.csv,link2dof,c1.json;c2.json,../x/truth.csv,S01\n"
        "../y.csv,,,,S02\n"
        "../z.csv,../m.toml,,,S03\n")
    jobs, _ = discover_jobs(tmp_path / "sub" / "list.csv", model="arm", calibrations=[str(tmp_path / "default.json")])
    assert [j.name for j in jobs] == ["x", "y", "z"]
    assert jobs[0].model == "link2dof" and jobs[1].model == "arm"
    assert jobs[2].model == str((tmp_path / "m.toml").resolve())
    assert jobs[0].calibrations == (str((tmp_path / "sub" / "c1.json").resolve()),
                                    str((tmp_path / "sub" / "c2.json").resolve()))
    assert jobs[1].calibrations == (str((tmp_path / "default.json").resolve()),)
    assert jobs[0].recording == str((tmp_path / "x" / "recording.csv").resolve())
    assert [j.meta["subject"] for j in jobs] == ["S01", "S02", "S03"]


@pytest.mark.parametrize("text, match", [
    ("path\na.csv\n", r"row 1: manifest has no 'recording' column"),
    ("recording\na.csv\nb/a.csv\n", r"row 3, column 'name': recording name 'a' is also used by row 2"),
    ("recording,model\n,arm\n", r"row 2, column 'recording': is empty"),
    ("recording,model\na.csv,\n", r"row 2, column 'model': has no model and none was given for all rows"),
    ("recording,name\na.csv,../up\n", r"row 2, column 'name': .*cannot be used as an output folder name"),
    ("recording\n", r"manifest has a header but no rows"),
])
def test_manifest_errors_name_row_and_column(tmp_path, text, match):
    p = tmp_path / "list.csv"
    p.write_text(text)
    with pytest.raises(RecordingFormatError, match=match):
        discover_jobs(p, model=None if "none was given" in match else "arm")


def test_bad_usage_exits_2(tmp_path, capsys):
    assert main(["batch", str(tmp_path / "missing"), "--model", "arm", "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["batch", str(tmp_path), "--model", "nosuch", "--out", str(tmp_path / "o")]) == 2
    assert "unknown model 'nosuch'" in capsys.readouterr().err
    assert main(["batch", str(tmp_path), "--model", "arm", "--out", str(tmp_path / "o"), "--workers", "2",
                 "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "--workers sizes a local cluster" in capsys.readouterr().err
    with pytest.raises(InputFileError, match="no recordings in folder"):
        discover_jobs(tmp_path, model="arm")


# ---------------------------------------------------------------------------- the worker
def test_worker_output_equals_capture_then_is_reused_until_something_changes(study, tmp_path):
    root, _ = study
    job = _job(root, "rec_0000")
    ref = capture_files("arm", job.recording, tmp_path / "ref", truth=job.truth)
    row = process_job(job, str(tmp_path / "out"))
    out = tmp_path / "out" / "rec_0000"
    assert row["status"] == "ok" and row["reused"] is False
    for f in ("angles.csv", "summary.json"):
        assert (out / f).read_bytes() == ref.paths[f.split(".")[0]].read_bytes()
    # the row's RMSE, recomputed here from the written files with plain numpy
    est, truth = np.loadtxt(out / "angles.csv", delimiter=",", skiprows=1), \
        np.loadtxt(job.truth, delimiter=",", skiprows=1)
    assert np.array_equal(est[:, 0], truth[:, 0])
    for k, dof in enumerate(load_model("arm").dof_names):
        assert row["rmse_deg"][dof] == pytest.approx(np.sqrt(np.mean((est[:, 1 + k] - truth[:, 1 + k]) ** 2)),
                                                     abs=2e-5)
    assert row["frames_in"] == len(truth) and row["duration_s"] == pytest.approx(truth[-1, 0] - truth[0, 0])
    assert row["flags"]["motion"] == json.loads((out / "summary.json").read_text())["joint_flags"]["shoulder"][
        "motion"] + json.loads((out / "summary.json").read_text())["joint_flags"]["elbow"]["motion"]

    mtime = (out / "angles.csv").stat().st_mtime_ns
    again = process_job(job, str(tmp_path / "out"))
    assert again["reused"] is True and (out / "angles.csv").stat().st_mtime_ns == mtime
    assert {k: v for k, v in again.items() if k != "reused"} == {k: v for k, v in row.items() if k != "reused"}

    # an edited output is not trusted: redone, and the same as before
    (out / "angles.csv").write_text((out / "angles.csv").read_text()[:-50])
    redo = process_job(job, str(tmp_path / "out"))
    assert redo["reused"] is False
    assert (out / "angles.csv").read_bytes() == ref.paths["angles"].read_bytes()
    # other inputs (another method name) give another fingerprint: redone, not reused
    other = process_job(Job(job.name, job.recording, "arm", truth=None, method="gravity"), str(tmp_path / "out"))
    assert other["reused"] is False and other["status"] == "ok"
    assert not list(out.glob("*.part"))


def test_worker_reports_each_bad_recording_with_its_own_error(study, tmp_path):
    import shutil
    root0, _ = study
    root = tmp_path / "s"
    shutil.copytree(root0, root)
    bad = add_corrupt(root, root / "manifest.csv")
    for name, fragment in bad.items():
        row = process_job(_job(root, name), str(tmp_path / "out"))
        assert row["status"] == "failed"
        assert row["error_type"] == "RecordingFormatError"
        assert fragment in row["error"], row["error"]
        assert not (tmp_path / "out" / name / MARKER_NAME).exists()
        assert fragment in (tmp_path / "out" / name / "error.txt").read_text()
        assert not (tmp_path / "out" / name / "angles.csv").exists()
    row = process_job(Job("gone", str(root / "gone.csv"), "arm"), str(tmp_path / "out"))
    assert row["status"] == "failed" and row["error_type"] == "InputFileError" and "gone.csv" in row["error"]


# ---------------------------------------------------------------------------- the summary table
def test_summary_table_csv_and_parquet_agree_and_carry_units(study, tmp_path):
    pytest.importorskip("pyarrow", reason="Parquet needs the optional pyarrow (pip install \"accmocap[parquet]\")")
    root, _ = study
    rows = [process_job(_job(root, n), str(tmp_path / "out")) for n in ("rec_0000", "rec_0001")]
    rows.append(process_job(Job("missing", str(root / "nope.csv"), "arm", meta={"subject": "S9"}),
                            str(tmp_path / "out")))
    paths = write_summary(rows, tmp_path / "out")
    with open(paths["csv"], newline="") as fh:
        table = list(csv.DictReader(fh))
    par = read_summary_parquet(paths["parquet"])
    assert [r["name"] for r in table] == [r["name"] for r in par] == ["rec_0000", "rec_0001", "missing"]
    assert [r["status"] for r in par] == ["ok", "ok", "failed"]
    assert par[2]["subject"] == "S9" and table[2]["subject"] == "S9" and "nope.csv" in par[2]["error"]
    for c, p in zip(table[:2], par[:2]):
        assert int(c["frames_in"]) == p["frames_in"] == rows[0]["frames_in"]
        assert float(c["rmse_deg_elbow_1"]) == pytest.approx(p["rmse_deg_elbow_1"], rel=1e-8)
    pq = pytest.importorskip("pyarrow.parquet", reason="Parquet needs the optional pyarrow (pip install \"accmocap[parquet]\")")
    schema = pq.read_schema(paths["parquet"])
    assert schema.field("duration_s").metadata[b"unit"] == b"s"
    assert schema.field("rmse_deg_shoulder_1").metadata[b"unit"] == b"deg"
    assert json.loads(schema.metadata[b"units"])["time_s"] == "s"


# ---------------------------------------------------------------------------- synthetic studies
def test_simulate_study_is_reproducible_and_varies_each_recording(tmp_path):
    m1 = simulate_study("arm", 3, tmp_path / "a", motions=("arm-swing",), duration_s=1.0, rate_hz=50, seed=3)
    m2 = simulate_study("arm", 3, tmp_path / "b", motions=("arm-swing",), duration_s=1.0, rate_hz=50, seed=3)
    for i in range(3):
        for f in ("recording.csv", "truth.csv", "errors.json"):
            a, b = (tmp_path / d / f"rec_{i:04d}" / f for d in "ab")
            assert a.read_bytes() == b.read_bytes()
    assert m1.read_text() == m2.read_text()
    model = load_model("arm")
    truths = [read_angles_csv(tmp_path / "a" / f"rec_{i:04d}" / "truth.csv", model).q_rad for i in range(3)]
    assert not np.allclose(truths[0], truths[1]) and not np.allclose(truths[1], truths[2])
    lim = model.limits_rad()
    for q in truths:   # varied motions stay inside the joint limits
        assert np.all(q >= lim[:, 0] - 1e-9) and np.all(q <= lim[:, 1] + 1e-9)
    biases = [json.loads((tmp_path / "a" / f"rec_{i:04d}" / "errors.json").read_text())["units"]["ua_near"]["bias_g"]
              for i in range(3)]
    assert biases[0] != biases[1]
    rows = list(csv.DictReader(Path(m1).read_text().splitlines()))
    assert [r["name"] for r in rows] == ["rec_0000", "rec_0001", "rec_0002"] and rows[0]["model"] == "arm"
    jobs, _ = discover_jobs(m1, model=None)
    assert jobs[0].truth == str((tmp_path / "a" / "rec_0000" / "truth.csv").resolve())
