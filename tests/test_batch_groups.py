"""The batch engine's grouping of recordings into Dask tasks, and the fingerprint's model cache (issue 17:
the engine's cost per recording).  The Dask runs themselves are in test_batch_dask.py."""

from __future__ import annotations

import os

import pytest

from accmocap.batch import Job
from accmocap.batch.engine import task_groups
from accmocap.batch.worker import job_fingerprint, process_jobs
from accmocap.model.load import preset_path


@pytest.mark.parametrize("n,workers", [(0, 1), (1, 4), (3, 2), (100, 1), (100, 2), (1000, 16)])
def test_task_groups_cover_every_recording_once_in_order_ending_with_single_ones(n, workers):
    g = task_groups(n, workers)
    assert [i for a, b in g for i in range(a, b)] == list(range(n))
    sizes = [b - a for a, b in g]
    assert sizes == sorted(sizes, reverse=True) and all(s >= 1 for s in sizes)
    if n >= workers:
        # the last task of each worker is one recording: no worker waits on a big group at the end
        assert sizes[-workers:] == [1] * workers
    # far fewer tasks than recordings once there are many per worker (the point of grouping)
    if n >= 100:
        assert len(g) <= n / 3


def test_fingerprint_follows_an_edited_model_file(tmp_path):
    rec = tmp_path / "r.csv"
    rec.write_text("time,x\n0,1\n")
    model = tmp_path / "m.toml"
    text = preset_path("arm").read_text()
    model.write_text(text)
    job = Job("r", str(rec), str(model))
    first = job_fingerprint(job)
    assert job_fingerprint(job) == first                       # the same file: the same fingerprint
    assert 'origin = [0.0, -0.30, 0.0]' in text
    model.write_text(text.replace('origin = [0.0, -0.30, 0.0]', 'origin = [0.0, -0.31, 0.0]'))   # a longer upper arm
    os.utime(model, ns=(1, 1))                                 # even with an old modification time
    assert job_fingerprint(job) != first
    # the model is fingerprinted as data: the preset itself is the unedited copy
    assert job_fingerprint(Job("r", str(rec), "arm")) == first


def test_process_jobs_gives_one_row_per_job_in_order(tmp_path):
    missing = [Job(f"m{i}", str(tmp_path / f"none{i}.csv"), "arm") for i in range(3)]
    rows = process_jobs(missing, str(tmp_path / "out"))
    assert [r["name"] for r in rows] == ["m0", "m1", "m2"] and all(r["status"] == "failed" for r in rows)


def test_the_local_cluster_names_the_warm_up_preload_once():
    pytest.importorskip("distributed")
    import dask
    from accmocap.batch.engine import WARMUP_PRELOAD, _local_worker_config
    assert _local_worker_config()["distributed.worker.preload"].count(WARMUP_PRELOAD) == 1
    with dask.config.set({"distributed.worker.preload": ["mine", WARMUP_PRELOAD]}):   # a user's own preload is kept
        assert _local_worker_config()["distributed.worker.preload"] == ["mine", WARMUP_PRELOAD]


def test_local_cluster_workers_are_warm_before_the_first_recording():
    pytest.importorskip("distributed")
    from accmocap.batch import dask_client
    from accmocap.batch._warmup import WARM_METHODS
    with dask_client(workers=1, echo=lambda s: None) as client:
        warmed = list(client.run(lambda: __import__("accmocap.batch._warmup", fromlist=["WARMED"]).WARMED).values())
    assert len(warmed) == 1
    assert warmed[0]["methods"] == list(WARM_METHODS) and warmed[0]["error"] == "" and warmed[0]["seconds"] > 0


def test_a_failed_warm_up_is_recorded_not_raised(monkeypatch):
    import importlib
    from accmocap.batch import _warmup
    pipeline = importlib.import_module("accmocap.capture.pipeline")   # (accmocap.capture is also a function)

    def broken(*a, **k):
        raise RuntimeError("no kernels today")
    monkeypatch.setattr(pipeline, "capture", broken)
    monkeypatch.setattr(_warmup, "WARMED", {})
    got = _warmup.warm_up()
    assert got["methods"] == [] and got["error"] == "RuntimeError: no kernels today"
