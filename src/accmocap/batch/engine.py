"""Run many recordings on a Dask distributed cluster: a local one by default, or any existing one.

One Dask task per recording (:func:`accmocap.batch.worker.process_job`).  A local cluster has one
worker process per core, one thread each (Dask's nanny also pins OpenMP/BLAS to one thread per
worker; see :func:`_local_worker_config` for the two settings changed from Dask's defaults).
``scheduler="tcp://HOST:PORT"`` sends the same tasks to an existing cluster instead; its workers need
accmocap installed and the input and output paths visible under the same names.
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
from .worker import failed_row, process_job

__all__ = ["BatchResult", "BatchError", "SchedulerError", "run_batch", "dask_client", "default_workers"]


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
    The OpenMP/BLAS one-thread settings of the nanny are kept.
    """
    import dask
    import distributed  # noqa: F401 - registers the distributed.* defaults
    env = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ", {}).items()
           if k != "MALLOC_TRIM_THRESHOLD_"}
    return {"distributed.nanny.pre-spawn-environ": env, "distributed.worker.profile.enabled": False}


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
        futures = {cl.submit(process_job, job, str(out), key=f"capture-{job.name}-{token}", pure=False): i
                   for i, job in enumerate(jobs)}
        failed = 0
        with tqdm(total=len(jobs), unit="rec", desc="batch", file=sys.stderr, dynamic_ncols=True,
                  disable=(not sys.stderr.isatty()) if progress is None else not progress) as bar:
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    row = fut.result()
                except Exception as exc:  # noqa: BLE001 - a worker died (e.g. KilledWorker): report, go on
                    row = failed_row(jobs[i], f"the Dask task failed: {type(exc).__name__}: {exc}")
                rows[i] = row
                failed += row["status"] != "ok"
                bar.set_postfix(failed=failed, refresh=False)
                bar.update(1)
    paths = write_summary(rows, out)
    return BatchResult(rows, paths)
