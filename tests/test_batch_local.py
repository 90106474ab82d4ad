"""``accmocap batch`` as a user runs it: a subprocess that starts its own local Dask cluster
(2 worker processes), on a folder made by ``accmocap simulate-study``; the exit status says whether
everything succeeded."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("distributed", reason="batch needs the optional dask (pip install \"accmocap[batch]\")")
pytest.importorskip("pyarrow", reason="batch writes a Parquet summary: pip install \"accmocap[batch]\"")

SRC = Path(__file__).resolve().parents[1] / "src"


def _run(*args, cwd):
    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "accmocap", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=120)


def test_cli_local_cluster_on_a_simulated_study_folder(tmp_path):
    r = _run("simulate-study", "--model", "arm", "--n", "3", "--out", "study", "--duration", "1", "--rate", "50",
             "--motion", "arm-swing", "--seed", "1", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "study" / "manifest.csv").is_file()
    (tmp_path / "study" / "broken.csv").write_text("time,ua_near_x\n0,1\n")
    r = _run("batch", "study", "--model", "arm", "--out", "study/results", "--workers", "2", cwd=tmp_path)
    assert r.returncode == 1, r.stdout + r.stderr         # one recording failed
    assert "started a local Dask cluster: 2 worker processes, 1 thread each" in r.stdout
    assert "dashboard" in r.stdout
    assert "note: skipped manifest.csv: it is a manifest" in r.stderr
    rows = list(csv.DictReader((tmp_path / "study" / "results" / "batch_summary.csv").read_text().splitlines()))
    assert [(x["name"], x["status"]) for x in rows] == [("broken", "failed"), ("rec_0000", "ok"),
                                                         ("rec_0001", "ok"), ("rec_0002", "ok")]
    assert "recording has 2 columns, expected 13" in rows[0]["error"]
    assert all(float(x["rmse_deg_elbow_1"]) >= 0 for x in rows[1:])    # truth.csv found in each subfolder
    (tmp_path / "study" / "broken.csv").unlink()
    r = _run("batch", "study", "--model", "arm", "--out", "study/results", "--workers", "1", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "3 ok (3 already complete, reused), 0 failed" in r.stdout


def test_a_run_killed_mid_recording_restarts_and_redoes_only_the_unfinished(tmp_path):
    """A real kill: the last recording's file is a FIFO, so its worker blocks inside the run; the
    test learns that moment by opening the FIFO's other end (no sleeps, no timing), then kills the
    whole process group (the command and its Dask workers) with SIGKILL and runs again."""
    import signal
    import threading

    from accmocap.batch import discover_jobs, is_complete, job_fingerprint
    from accmocap.capture import capture_files

    from _batch_data import make_study
    manifest = make_study(tmp_path / "s", n=5)
    jobs, _ = discover_jobs(manifest, model="arm")
    for j in jobs:   # the reference: capture on each recording
        capture_files("arm", j.recording, tmp_path / "ref" / j.name, truth=j.truth)
    blocked = Path(jobs[-1].recording)
    real = blocked.read_bytes()
    blocked.unlink()
    os.mkfifo(blocked)

    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = tmp_path / "out"
    with open(tmp_path / "log1", "w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "accmocap", "batch", str(manifest), "--out", str(out),
                                 "--workers", "1"], env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
    opened = []
    opener = threading.Thread(target=lambda: opened.append(open(blocked, "wb")), daemon=True)
    opener.start()
    opener.join(timeout=90)            # returns when the worker has opened the FIFO to read it
    try:
        assert opened, "the batch never reached the last recording: " + (tmp_path / "log1").read_text()
        done_before = {j.name: (out / j.name / "angles.csv").stat().st_mtime_ns for j in jobs[:-1]
                       if is_complete(out / j.name, job_fingerprint(j)) is not None}
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        if opened:
            opened[0].close()
        else:   # unblock the thread
            os.close(os.open(blocked, os.O_RDONLY | os.O_NONBLOCK))
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "batch_summary.csv").exists()      # it really died part way
    blocked.unlink()
    blocked.write_bytes(real)

    r = _run("batch", str(manifest), "--out", str(out), "--workers", "1", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = {x["name"]: x for x in csv.DictReader((out / "batch_summary.csv").read_text().splitlines())}
    assert {n for n, x in rows.items() if x["reused"] == "true"} == set(done_before)
    assert jobs[-1].name not in done_before
    assert len(done_before) >= 1, "nothing had finished before the kill: the restart path was not exercised"
    for n, mtime in done_before.items():   # finished work was not redone
        assert (out / n / "angles.csv").stat().st_mtime_ns == mtime
    for j in jobs:                          # and everything equals capture's outputs
        for f in ("angles.csv", "summary.json"):
            assert (out / j.name / f).read_bytes() == (tmp_path / "ref" / j.name / f).read_bytes(), f"{j.name}/{f}"
    assert not list(out.rglob("*.part"))
