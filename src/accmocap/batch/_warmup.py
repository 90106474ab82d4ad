"""Warm a worker process before its first recording: a Dask worker preload (``dask_setup``).

A fresh Python process pays, on its first capture, for the imports (about 1.6 s on the 2-core
machine of ``benchmarks/bench_batch.py``) and for loading the compiled kernels from numba's disk
cache (about 0.23 s for the first method, 0.04 s for each further one; numba's own start-up is
most of it).  Paid inside the first task, that is 20 ms per recording over a batch of 100, and it
lands on whichever recordings come first.  The local cluster (:func:`accmocap.batch.dask_client`)
names this module in ``distributed.worker.preload``, so each worker does it while the cluster
starts, all workers at once; the engine's per-recording cost is then the steady one
(``bench_batch.py`` reports the start, warm-up included, apart).  On a cluster of your own, start
the workers with ``dask worker ADDRESS --preload accmocap.batch._warmup`` for the same effect.

The warm-up runs :data:`WARM_METHODS` on two seconds of the ``arm`` preset (simulated with the default
sensor errors): nothing of it is written anywhere.  A failure here is recorded in :data:`WARMED`
(``client.run(lambda: accmocap.batch._warmup.WARMED)`` shows it) and costs only time: the first
real recording then loads what it needs, and reports its own errors.
"""

from __future__ import annotations

import time
import warnings

__all__ = ["WARM_METHODS", "WARMED", "warm_up", "dask_setup"]

WARM_METHODS = ("gravity", "dual")
"""What ``auto`` picks for accelerometer-only recordings (``gravity``) and the closed-form chain
method (``dual``).  The model-based filter is left out: it is 50x slower per recording than its
one-off load, so warming it would buy nothing a user could see."""

WARMED: dict = {}
"""What :func:`warm_up` did in this process: ``{"methods": [...], "seconds": s, "error": "" or a line}``."""


def warm_up(methods=WARM_METHODS) -> dict:
    """Import the capture path and run each of ``methods`` once on a short simulated recording."""
    t0 = time.perf_counter()
    done, error = [], ""
    try:
        from ..capture.files import capture_files  # noqa: F401 - the imports a recording's task needs
        from ..capture.pipeline import capture
        from ..model.load import load_model
        from ..motions import make_motion
        from ..simulate import simulate
        model = load_model("arm")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # nothing of this run is reported; a real recording warns itself
            sim = simulate(model, make_motion("swing", model), duration_s=2.0, seed=0)
            for m in methods:
                capture(model, sim.recording, method=m)
                done.append(m)
    except Exception as exc:  # noqa: BLE001 - a failed warm-up only costs the first recording time
        error = f"{type(exc).__name__}: {exc}"
    WARMED.update(methods=done, seconds=time.perf_counter() - t0, error=error)
    return dict(WARMED)


def dask_setup(worker=None) -> None:
    """Dask's preload hook: called once in each worker process as it starts."""
    warm_up()
