"""Benchmark of ``accmocap batch`` (not a test): a synthetic study captured with 1 and 2 Dask workers,
against calling capture in a loop in one process.

    PYTHONPATH=src python benchmarks/bench_batch.py                 # 200 x 60 s arm recordings at 100 Hz
    PYTHONPATH=src python benchmarks/bench_batch.py --n 40 --duration 20   # a quick run

Prints recordings per second for each engine, the speed-up of 2 workers over 1, and the per-recording
overhead of the engine (Dask tasks, each a group of recordings, + completion marker) over the plain loop,
in wall time and in CPU time.  Cluster start-up
(processes, and each worker's warm-up: imports and compiled kernels, ``accmocap.batch._warmup``) is timed
apart from the run, as the loops' warm-up recording is.  Every figure is a ratio against a baseline
measured in the same run; the machine's load average (``os.getloadavg``) is printed beside them.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):   # as Dask's nanny does for workers
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402


def _load() -> str:
    return "load average %.2f %.2f %.2f (1, 5, 15 min) on %d cores" % (*os.getloadavg(), os.cpu_count())


def _process_cpu_s() -> float:
    """CPU seconds (user + system) of the calling process, all threads (run on each worker)."""
    import psutil   # a dependency of dask.distributed
    t = psutil.Process().cpu_times()
    return t.user + t.system


def _warmed() -> dict:
    """What the worker's preload warm-up did (``accmocap.batch._warmup.WARMED``; run on each worker)."""
    from accmocap.batch import _warmup
    return dict(_warmup.WARMED) or {"seconds": float("nan"), "methods": [], "error": "no warm-up ran"}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="recordings (default 200)")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per recording (default 60)")
    ap.add_argument("--rate", type=float, default=100.0, help="Hz (default 100)")
    ap.add_argument("--workers", default="1,2", help="worker counts to run, comma-separated (default 1,2)")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each engine; the fastest counts (default 1)")
    ap.add_argument("--study", default=None, help="reuse (or create) the study in this folder")
    ap.add_argument("--method", default="dual",
                    help="capture method for every recording (default dual, the closed-form chain method; "
                         "'auto' picks the model-based filter, about 50x slower per recording)")
    args = ap.parse_args()

    from accmocap.batch import dask_client, discover_jobs, run_batch, simulate_study
    from accmocap.batch.worker import process_job
    from accmocap.capture import capture_files

    tmp = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    study = Path(args.study) if args.study else tmp / "study"
    print(f"before: {_load()}")
    t0 = time.perf_counter()
    if not (study / "manifest.csv").exists():
        simulate_study("arm", args.n, study, motions=("arm-swing", "swing"), duration_s=args.duration,
                       rate_hz=args.rate, seed=0)
    t_sim = time.perf_counter() - t0
    jobs, _ = discover_jobs(study / "manifest.csv", model="arm")
    from dataclasses import replace
    jobs = [replace(j, method=args.method) for j in jobs[:args.n]]
    n = len(jobs)
    frames = n * int(round(args.duration * args.rate))
    print(f"study: {n} recordings of 'arm' (arm-swing, swing), method {args.method}, {args.duration:g} s at {args.rate:g} Hz, "
          f"{frames} frames in all; simulated in {t_sim:.1f} s")

    j = jobs[0]   # warm-up (imports, page cache), not timed
    capture_files(j.model, j.recording, tmp / "warm" / j.name, method=j.method, truth=j.truth)
    process_job(j, str(tmp / "warm2"))
    def loop(fn, tag):
        best = (float("inf"), 0.0)
        for r in range(args.repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            for j in jobs:
                fn(j, tmp / f"{tag}{r}")
            best = min(best, (time.perf_counter() - t0, time.process_time() - c0))
            shutil.rmtree(tmp / f"{tag}{r}")   # not timed: outputs piling up in the page cache slow later runs
        return best

    def capture_loop(j, d):
        capture_files(j.model, j.recording, d / j.name, method=j.method, truth=j.truth)

    def job_loop(j, d):
        process_job(j, str(d))

    # the loops run before and after the Dask runs (the fastest counts), so that a drift of the machine
    # during the benchmark does not favour either side
    (t_loop, cpu_loop) = loop(capture_loop, "loop")
    (t_inproc, cpu_inproc) = loop(job_loop, "inproc")

    # the completion marker's own cost, timed alone (the two loops' difference above moves by a few ms
    # between runs): the inputs' fingerprint, the check for earlier outputs, and writing the marker
    import timeit
    from accmocap.batch.worker import _write_marker, is_complete, job_fingerprint
    done_dir = tmp / "warm2" / j.name
    marker_ms = min(timeit.repeat(lambda: (is_complete(done_dir / "none", "x"), _write_marker(
        done_dir, job_fingerprint(j), {"name": j.name})), number=20, repeat=5)) / 20 * 1000

    results = {}
    for w in [int(x) for x in args.workers.split(",")]:
        t0 = time.perf_counter()
        with dask_client(workers=w, echo=lambda s: None) as client:
            t_start = time.perf_counter() - t0   # each worker's preload warm-up (imports, kernels) included
            warm = client.run(_warmed)
            print(f"dask, {w} worker(s): cluster started in {t_start:.2f} s, the workers' warm-up "
                  + ", ".join(f"{v['seconds']:.2f} s ({'+'.join(v['methods'])}{'; ' + v['error'] if v['error'] else ''})"
                              for v in warm.values()))
            best = (float("inf"), None, 0.0)
            for r in range(args.repeat):
                w0, c0 = sum(client.run(_process_cpu_s).values()), time.process_time()
                t1 = time.perf_counter()
                res = run_batch(jobs, tmp / f"dask{w}_{r}", client=client, progress=False)
                dt = time.perf_counter() - t1
                parent_cpu = time.process_time() - c0
                engine_cpu = (sum(client.run(_process_cpu_s).values()) - w0, parent_cpu)
                best = min(best, (dt, res, engine_cpu), key=lambda x: x[0])
                shutil.rmtree(tmp / f"dask{w}_{r}")   # not timed (as for the loops)
        t_run, res, engine_cpu = best
        assert res.ok, [r["error"] for r in res.rows if r["status"] != "ok"]
        assert not any(r["reused"] for r in res.rows)
        wall = sum(r["time_s"] for r in res.rows) / n
        cpu = sum(r["cpu_s"] for r in res.rows) / n
        results[w] = (t_start, t_run, wall, cpu, engine_cpu)

    (t_loop, cpu_loop) = min((t_loop, cpu_loop), loop(capture_loop, "loop_again"))
    (t_inproc, cpu_inproc) = min((t_inproc, cpu_inproc), loop(job_loop, "inproc_again"))
    print(f"after:  {_load()}")
    print()
    print(f"{'engine':34s} {'time s':>8s} {'rec/s':>8s} {'frames/s':>10s}")
    print(f"{'capture_files loop, 1 process':34s} {t_loop:8.2f} {n / t_loop:8.2f} {frames / t_loop:10.0f}")
    print(f"{'process_job loop (+markers)':34s} {t_inproc:8.2f} {n / t_inproc:8.2f} {frames / t_inproc:10.0f}")
    for w, (ts, tr, wall, cpu, _) in results.items():
        print(f"{f'dask, {w} worker(s), run':34s} {tr:8.2f} {n / tr:8.2f} {frames / tr:10.0f}"
              f"   (+{ts:.2f} s cluster start; per task {wall * 1000:.1f} ms wall, {cpu * 1000:.1f} ms CPU; "
              f"the workers had {cpu * n / (tr * w):.0%} of their {w} core(s))")
    print()
    if 1 in results:
        ov = (results[1][1] - t_loop) / n * 1000
        ov_marker = (t_inproc - t_loop) / n * 1000
        print(f"engine overhead per recording (dask 1 worker vs loop): {ov:+.1f} ms "
              f"(of which completion marker/fingerprint, loop against loop: {ov_marker:+.1f} ms; "
              f"timed alone: {marker_ms:.2f} ms); capture itself {t_loop / n * 1000:.1f} ms per recording")
        print(f"  the Dask part alone (dask 1 worker vs the process_job loop): {(results[1][1] - t_inproc) / n * 1000:+.1f} ms")
    print(f"CPU per recording: loop {cpu_loop / n * 1000:.1f} ms, loop with markers {cpu_inproc / n * 1000:.1f} ms"
          + "".join(f", dask {w} worker(s) {sum(r[4]) / n * 1000:.1f} ms (workers {r[4][0] / n * 1000:.1f} + "
                    f"scheduler/client process {r[4][1] / n * 1000:.1f})" for w, r in results.items())
          + "; CPU time depends far less on the machine's other load than wall time")
    if 1 in results:
        ov_cpu = (sum(results[1][4]) - cpu_loop) / n * 1000
        print(f"engine overhead per recording in CPU time (dask 1 worker, workers + scheduler/client process, vs "
              f"the loop): {ov_cpu:+.1f} ms (the wall-clock figure above needs a quiet machine; this one moves less "
              f"with other load)")
    if 1 in results and 2 in results:
        s_run = results[1][1] / results[2][1]
        s_all = sum(results[1][:2]) / sum(results[2][:2])
        print(f"speed-up 2 workers vs 1: {s_run:.2f}x on the run, {s_all:.2f}x including cluster start "
              f"(aim >= 1.8x); 2 workers vs the 1-process loop: {t_loop / results[2][1]:.2f}x")
        print("  (per-task wall time above its CPU time means the workers waited for a core: the machine's "
              "other load)")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
