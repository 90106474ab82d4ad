"""Run many recordings on a Dask distributed cluster: a local one by default, or any existing one.

One Dask task per group of recordings (:func:`accmocap.batch.worker.process_jobs`; groups shrink
towards the end of the run, down to one recording, so that no worker waits long on another; see
:func:`task_groups`), each recording as :func:`accmocap.batch.worker.process_job`.  A local cluster has one
worker process per core, one thread each (Dask's nanny also pins OpenMP/BLAS to one thread per
worker; see :func:`_local_worker_config` for the settings changed from Dask's defaults, and the
warm-up each worker runs as it starts).
``scheduler="tcp://HOST:PORT"`` sends the same tasks to an existing cluster instead; its workers need
accmocap installed and the input and output paths visible under the same names (start them with
``--preload accmocap.batch._warmup`` to warm them as the local cluster's are).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..errors import AccmocapError
from ..errors import SchedulerError, BatchError  # noqa: F401 (defined in errors.py, importable here too)
from .jobs import Job
from .summary import write_summary
from .worker import failed_row, process_job, process_jobs  # noqa: F401 (process_job: one recording)

__all__ = ["BatchResult", "BatchError", "SchedulerError", "run_batch", "dask_client", "default_workers", "task_groups"]

WARMUP_PRELOAD = "accmocap.batch._warmup"
"""The worker preload of the local cluster (imports and compiled kernels loaded before the first task)."""

TASKS_PER_WORKER_LEFT = 4
"""Guided grouping: each task takes this fraction (1 / (this x workers)) of the recordings not yet
grouped, at least one.  Dask's own cost per task (scheduling, the result's round trip: a few
milliseconds of CPU on a busy 2-core machine) is then paid by a handful of tasks per worker instead
of every recording, and the last tasks are single recordings, so the workers finish together."""


@dataclass
class BatchResult:
    """rows: one summary row per job, in job order; paths: the summary table files."""

    rows: list[dict]
    paths: dict[str, Path]

    @property
    def n_failed(self) -> int:
        return sum(r["status"] != "ok" for r in self.rows)

    @property
    def n_reused(self) -> int:
        return sum(bool(r.get("reused")) for r in self.rows)

    @property
    def ok(self) -> bool:
        return self.n_failed == 0


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # pragma: no cover - not Linux
        return max(os.cpu_count() or 1, 1)


def _have_bokeh() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


def _local_worker_config() -> dict:
    """Dask settings for the local cluster's workers (measured with ``benchmarks/bench_batch.py``).

    * Dask's nanny sets ``MALLOC_TRIM_THRESHOLD_`` in each worker's environment.  Setting it
      turns off glibc's dynamic mmap threshold, so every numpy temporary above 128 KiB becomes a
      fresh ``mmap`` with its page faults; a capture then costs about 20 % more CPU in a worker
      than in a plain loop.  Our tasks are short and free what they allocate, so it is left unset.
    * The worker's statistical profiler (a stack sample every 10 ms) is switched off: it costs a
      few per cent and nobody reads it for this work.
    * Every process (scheduler, nannies, workers) checks its event loop every 20 ms by default
      (``distributed.admin.tick.interval``) and samples CPU and memory for the dashboard every
      500 ms (``distributed.admin.system-monitor.interval``): an idle 2-worker cluster then burns
      0.85-1.1 s of CPU every 10 s, taken from the captures on a small machine.  At 200 ms and 2 s it
      burns 0.32 s (the event-loop check only warns later of a blocked loop; the dashboard's
      resource plots are coarser).  The nannies' memory monitor (which restarts a worker over its
      memory limit) keeps its 100 ms.
    * Each worker runs :mod:`accmocap.batch._warmup` as a preload while the cluster starts (the
      imports and the compiled kernels' load, about 1.9 s): without it the first recordings of each
      worker paid for it, 20 ms per recording over a batch of 100 (``bench_batch.py``).
    The OpenMP/BLAS one-thread settings of the nanny are kept.
    """
    import dask
    import distributed  # noqa: F401 - registers the distributed.* defaults
    env = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ", {}).items()
           if k != "MALLOC_TRIM_THRESHOLD_"}
    preload = [p for p in dask.config.get("distributed.worker.preload", []) or [] if p != WARMUP_PRELOAD]
    return {"distributed.nanny.pre-spawn-environ": env, "distributed.worker.profile.enabled": False,
            "distributed.worker.preload": [*preload, WARMUP_PRELOAD],
            "distributed.admin.tick.interval": "200ms", "distributed.admin.system-monitor.interval": "2s"}


@contextlib.contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None, echo: Callable[[str], None] = print):
    """A ``dask.distributed.Client``: to ``scheduler`` if given, else to a new local cluster.

    The local cluster has ``workers`` processes (default: one per core), one thread each, and is
    closed on exit.  Its dashboard address (``http://127.0.0.1:PORT/status``, loopback only, a free
    port) is echoed; without bokeh (the ``batch`` extra installs it) there is no dashboard and that
    is said instead.
    """
    from .._optional import require
    dask = require("dask", "dask[distributed]", "batch", "accmocap batch")
    require("distributed", "dask[distributed]", "batch", "accmocap batch")
    from dask.distributed import Client, LocalCluster
    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise SchedulerError(f"cannot reach the Dask scheduler at '{scheduler}': {exc}; start one "
                                 "(`dask scheduler` and `dask worker ADDRESS`) or leave out the scheduler to use "
                                 "a local cluster", option="scheduler") from None
        try:
            n = len(client.scheduler_info().get("workers", {}))
            echo(f"using the Dask cluster at {scheduler} ({n} worker{'s' if n != 1 else ''}); "
                 f"dashboard: {client.dashboard_link or 'none'}")
            yield client
        finally:
            client.close()
        return
    n = default_workers() if workers is None else int(workers)
    if n < 1:
        raise BatchError(f"workers must be at least 1, got {n}", option="workers")
    dash = _have_bokeh()   # the HTTP server (health, metrics) runs anyway: on a free port, not 8787,
    # and on the loopback interface only (the dashboard has no authentication)
    with dask.config.set(_local_worker_config()), \
            _started_ignoring_sigint(LocalCluster, n_workers=n, threads_per_worker=1, processes=True,
                                     dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL) as cluster, \
            Client(cluster) as client:
        if not dash:
            echo(f"started a local Dask cluster: {n} worker process{'es' if n != 1 else ''}, 1 thread each; "
                 "dashboard unavailable (bokeh is not installed: pip install bokeh)")
        else:
            echo(f"started a local Dask cluster: {n} worker process{'es' if n != 1 else ''}, 1 thread each; "
                 f"dashboard: {client.dashboard_link}")
        yield client


def _started_ignoring_sigint(factory, **kwargs):
    """``factory(**kwargs)`` (a local cluster) with SIGINT ignored while its worker processes start: they
    inherit the ignored SIGINT, so Ctrl-C in the terminal (sent to the whole process group) stops only
    this process, which then shuts the cluster down, and no worker prints a KeyboardInterrupt traceback.
    The workers' own log is kept to CRITICAL (``silence_logs``): while the cluster shuts down they would
    log lost-heartbeat tracebacks; a recording's failure is reported in its summary row, and a worker
    that dies makes its task fail in this process, which reports it."""
    import signal
    import threading
    if threading.current_thread() is not threading.main_thread():
        return factory(**kwargs)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return factory(**kwargs)
    finally:
        signal.signal(signal.SIGINT, previous)


def task_groups(n: int, workers: int, per_worker: int = TASKS_PER_WORKER_LEFT) -> list[tuple[int, int]]:
    """``(start, stop)`` of each task's recordings: guided self-scheduling, each group
    ``ceil(left / (per_worker x workers))`` recordings, so groups shrink to single recordings at the end."""
    out, a, k = [], 0, max(int(per_worker), 1) * max(int(workers), 1)
    while a < n:
        g = max(-(-(n - a) // k), 1)
        out.append((a, a + g))
        a += g
    return out


def _worker_threads(client) -> int:
    """Worker threads of the cluster (at least 1)."""
    try:
        info = client.scheduler_info().get("workers", {})
        return max(sum(int(w.get("nthreads", 1)) for w in info.values()), 1)
    except Exception:  # noqa: BLE001 - an unusual client: group as for one worker
        return 1


def run_batch(jobs: list[Job], out_dir: str | Path, *, workers: int | None = None, scheduler: str | None = None,
              client=None, progress: bool | None = None, echo: Callable[[str], None] = print) -> BatchResult:
    """Capture every job into ``out_dir/<name>/`` and write the summary table.

    Parameters
    ----------
    jobs : from :func:`accmocap.batch.discover_jobs`.
    workers, scheduler : see :func:`dask_client` (ignored when ``client`` is given).
    client : an open ``dask.distributed.Client`` to use as it is.
    progress : tqdm bar over recordings on stderr; ``None``: only when stderr is a terminal.

    A recording that fails is a row with ``status == "failed"`` and its error; the others go on.
    Recordings whose outputs are complete and valid are not redone (``reused``).
    """
    from dask.distributed import as_completed
    from tqdm import tqdm
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    names = [j.name for j in jobs]
    if len(set(names)) != len(names):
        dup = sorted({x for x in names if names.count(x) > 1})
        raise BatchError(f"jobs share output name(s) {', '.join(dup)}; give each recording its own name")
    rows: list[dict | None] = [None] * len(jobs)
    with (contextlib.nullcontext(client) if client is not None
          else dask_client(workers, scheduler, echo)) as cl:
        token = uuid.uuid4().hex[:8]
        n_workers = _worker_threads(cl)
        futures = {}
        for a, b in task_groups(len(jobs), n_workers):
            key = f"capture-{jobs[a].name}" + (f"+{b - a - 1}" if b - a > 1 else "") + f"-{token}"
            futures[cl.submit(process_jobs, jobs[a:b], str(out), key=key, pure=False)] = (a, b)
        failed = 0
        with tqdm(total=len(jobs), unit="rec", desc="batch", file=sys.stderr, dynamic_ncols=True,
                  disable=(not sys.stderr.isatty()) if progress is None else not progress) as bar:
            pending = as_completed(futures)
            for fut in pending:
                a, b = futures[fut]
                try:
                    got = fut.result()
                except Exception as exc:  # noqa: BLE001 - a worker died (e.g. KilledWorker): report, go on
                    if b - a > 1:
                        # a group: run its recordings one task each, so that one bad recording (a worker
                        # that dies on it) fails alone
                        for i in range(a, b):
                            f1 = cl.submit(process_jobs, jobs[i:i + 1], str(out),
                                           key=f"capture-{jobs[i].name}-retry-{token}", pure=False)
                            futures[f1] = (i, i + 1)
                            pending.add(f1)
                        continue
                    got = [failed_row(jobs[a], f"the Dask task failed: {type(exc).__name__}: {exc}")]
                for i, row in zip(range(a, b), got):
                    rows[i] = row
                    failed += row["status"] != "ok"
                bar.set_postfix(failed=failed, refresh=False)
                bar.update(b - a)
    paths = write_summary(rows, out)
    return BatchResult(rows, paths)
