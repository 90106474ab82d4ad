"""Long fuzz run of every parser: random mutations of valid files, counting crashes and hangs.

The mutations and the property checked are those of the suite's property tests
(``tests/_fuzz_cases.py``): each case must give a clean ``AccmocapError`` or a valid result.  A
*crash* is any other exception (or a failed validity check); a *hang* is a case that runs longer than
``--timeout`` seconds (stopped with SIGALRM).  A numpy ``RuntimeWarning`` (overflow, invalid value) is
raised as an error, as in the suite, so it counts as a crash.  Parsers: model TOML, recording CSV, calibration JSON,
stream lines, angles CSV, Parquet.

    python benchmarks/fuzz_parsers.py                  # 10,000 cases per parser
    python benchmarks/fuzz_parsers.py --cases 500 --parser model_toml --seed 3

Prints, per parser: cases, clean errors, valid results, crashes, hangs; then the first crashes with
their tracebacks, and writes each crashing input to ``--save`` (if given) for replay.  Exit status 1
if anything crashed or hung.
"""

from __future__ import annotations

import argparse
import random
import signal
import sys
import tempfile
import time
import traceback
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "tests"))

from _fuzz_cases import RUNNERS, mutate, seed_files  # noqa: E402


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10_000, help="cases per parser")
    ap.add_argument("--parser", action="append", choices=sorted(RUNNERS), help="only these parsers (repeatable)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds before a case counts as a hang")
    ap.add_argument("--save", type=Path, default=None, help="folder for crashing inputs")
    args = ap.parse_args(argv)
    # accmocap's warnings (degenerate but legal input) are fine; numpy's RuntimeWarning (an overflow, an
    # invalid value) is an error, as in the suite (filterwarnings = error): counted as a crash
    warnings.simplefilter("ignore")
    warnings.simplefilter("error", RuntimeWarning)
    seeds = seed_files()
    signal.signal(signal.SIGALRM, _alarm)
    bad_total = 0
    examples: list[str] = []
    print(f"{'parser':18s} {'cases':>7s} {'errors':>7s} {'valid':>7s} {'crashes':>8s} {'hangs':>6s} {'s':>7s}",
          flush=True)
    for name in args.parser or sorted(RUNNERS):
        if name not in seeds:
            print(f"{name:18s} skipped (pyarrow is not installed)")
            continue
        rng = random.Random(f"{args.seed}-{name}")
        counts = {"error": 0, "ok": 0, "crash": 0, "hang": 0}
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as d:
            for case in range(args.cases):
                data = mutate(seeds[name], rng)
                signal.setitimer(signal.ITIMER_REAL, args.timeout)
                try:
                    counts[RUNNERS[name](data, Path(d))] += 1
                except _Hang:
                    counts["hang"] += 1
                    examples.append(f"{name} case {case}: hang (> {args.timeout:g} s)")
                    _save(args.save, name, case, data)
                except Exception:  # noqa: BLE001 - a crash is what is counted
                    counts["crash"] += 1
                    if len(examples) < 20:
                        examples.append(f"{name} case {case}: {traceback.format_exc(limit=6)}")
                    _save(args.save, name, case, data)
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
        bad_total += counts["crash"] + counts["hang"]
        print(f"{name:18s} {args.cases:7d} {counts['error']:7d} {counts['ok']:7d} {counts['crash']:8d} "
              f"{counts['hang']:6d} {time.perf_counter() - t0:7.1f}", flush=True)
    for ex in examples:
        print("\n" + ex)
    return 1 if bad_total else 0


def _save(folder, name, case, data):
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{name}-{case}.bin").write_bytes(data)


if __name__ == "__main__":
    sys.exit(main())
