"""Peak memory (RSS) of `accmocap capture` and `accmocap stream` against the recording's length.

For each number of rows a recording CSV of the ``arm`` preset (4 units, a swinging arm with noise) is
generated in a temporary folder, captured by ``accmocap capture arm REC --out OUT --method gravity``
in a child process, and the child's peak RSS read from ``/usr/bin/time -v`` (or, where that is
missing, ``getrusage(RUSAGE_CHILDREN)``).  With ``--stream`` the same file is also streamed
(``accmocap stream arm --source REC --out OUT``), which must run in constant memory.  The
temporary folder (gigabytes at 1e7 rows) is deleted at the end.

    python benchmarks/bench_memory.py                       # 1e5, 1e6, 1e7 rows
    python benchmarks/bench_memory.py --rows 100000 1000000 --stream

Prints one line per case: rows, CSV size (MB), peak RSS (MB), wall seconds, RSS / CSV size.  The
target (issue 14): peak RSS of the capture at 1e7 rows <= 500 MB, and flat against rows.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def write_recording(path: Path, rows: int, rate_hz: float = 100.0, seed: int = 0, block: int = 200_000) -> None:
    """A recording CSV of the arm preset's units (time + 12 readings, g), written in blocks."""
    sys.path.insert(0, str(ROOT / "src"))
    import accmocap as am
    m = am.load_model("arm")
    rng = np.random.default_rng(seed)
    # one period of a swing, simulated once, then repeated with fresh noise (the file's content only
    # needs to be a valid, realistic recording; its length is what is measured)
    sim = am.simulate(m, am.make_motion("arm-swing", m), duration_s=10.0, rate_hz=rate_hz, errors=am.IDEAL, seed=seed)
    base = sim.recording.f_g.reshape(len(sim.recording), -1)
    with open(path, "w", newline="\n") as fh:
        fh.write(",".join(m.recording_columns) + "\n")
        for a in range(0, rows, block):
            n = min(block, rows - a)
            idx = np.arange(a, a + n)
            f = base[idx % len(base)] + rng.normal(0, 0.005, (n, base.shape[1]))
            np.savetxt(fh, np.column_stack([idx / rate_hz, f]), fmt=["%.4f"] + ["%.5f"] * base.shape[1],
                       delimiter=",")


def peak_rss(cmd: list[str]) -> tuple[float, float, int]:
    """(peak RSS MB, wall s, exit status) of ``cmd`` run as a child."""
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), OPENBLAS_NUM_THREADS="1")
    t0 = time.perf_counter()
    if Path("/usr/bin/time").exists():
        p = subprocess.run(["/usr/bin/time", "-v", *cmd], env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr)
        if p.returncode != 0:
            print(p.stderr[-2000:], file=sys.stderr)
        return (int(m.group(1)) / 1024 if m else float("nan")), wall, p.returncode
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, wall, p.returncode


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, nargs="+", default=[100_000, 1_000_000, 10_000_000])
    ap.add_argument("--stream", action="store_true", help="also stream each file (constant memory)")
    ap.add_argument("--no-capture", action="store_true", help="only stream")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="accmocap-mem-"))
    py = sys.executable
    try:
        print(f"{'case':8s} {'rows':>10s} {'CSV MB':>8s} {'peak RSS MB':>12s} {'wall s':>8s} {'RSS/CSV':>8s}")
        for rows in args.rows:
            rec = tmp / f"rec{rows}.csv"
            write_recording(rec, rows)
            size_mb = rec.stat().st_size / 2 ** 20
            cases = []
            if not args.no_capture:
                cases.append(("capture", [py, "-m", "accmocap", "capture", "arm", str(rec), "--out", str(tmp / "cap"),
                                          "--method", "gravity"]))
            if args.stream:
                cases.append(("stream", [py, "-m", "accmocap", "stream", "arm", "--source", str(rec),
                                         "--out", str(tmp / "str"), "--method", "gravity"]))
            for name, cmd in cases:
                rss, wall, rc = peak_rss(cmd)
                print(f"{name:8s} {rows:10d} {size_mb:8.1f} {rss:12.1f} {wall:8.1f} {rss / size_mb:8.2f}"
                      + ("" if rc == 0 else f"  (exit status {rc})"), flush=True)
                shutil.rmtree(tmp / "cap", ignore_errors=True)
                shutil.rmtree(tmp / "str", ignore_errors=True)
            rec.unlink()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
