"""``accmocap batch`` as a user runs it: a subprocess that starts its own local Dask cluster
(2 worker processes), on a folder made by ``accmocap simulate-study``; the exit status says whether
everything succeeded."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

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
    rows = list(csv.DictReader(open(tmp_path / "study" / "results" / "batch_summary.csv")))
    assert [(x["name"], x["status"]) for x in rows] == [("broken", "failed"), ("rec_0000", "ok"),
                                                         ("rec_0001", "ok"), ("rec_0002", "ok")]
    assert "recording has 2 columns, expected 13" in rows[0]["error"]
    assert all(float(x["rmse_deg_elbow_1"]) >= 0 for x in rows[1:])    # truth.csv found in each subfolder
    (tmp_path / "study" / "broken.csv").unlink()
    r = _run("batch", "study", "--model", "arm", "--out", "study/results", "--workers", "1", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "3 ok (3 already complete, reused), 0 failed" in r.stdout
