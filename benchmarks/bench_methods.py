"""Frames per second of every registered capture method on the ``arm`` model, beside the gravity-only
method in the same run, and the factor over real time at 100 Hz.

    PYTHONPATH=src python benchmarks/bench_methods.py [--frames 200000] [--repeat 3]

Batch: the whole recording as one chunk (time vectorised).  Methods that do not apply to the arm are
listed and skipped.  The closed-form methods (gravity, dual) also run without their uncertainty output
(``with_sd=False``) and, for dual, without tracking, to show what each part costs.
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import replace

import numpy as np

from accmocap import IDEAL, CapturePipeline, load_model, make_motion, simulate
from accmocap.capture.methods import METHODS


def best_time(fn, repeat):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200_000, help="frames per run (100 Hz)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--slow-frames", type=int, default=5_000,
                    help="frames for methods slower than 1e5 frames/s in a first 1000-frame probe")
    args = ap.parse_args(argv)
    model = load_model("arm")
    motion = make_motion("arm-swing", model)
    sim = simulate(model, motion, duration_s=args.frames / 100.0, rate_hz=100.0,
                   errors=replace(IDEAL, noise_mg=5.0), seed=0)
    rec = sim.recording
    runs = []
    for name, (_f, _d, applies, _r) in METHODS.items():
        if not applies(model):
            print(f"skip {name}: does not apply to the arm model")
            continue
        runs.append((name, name, {}))
        if name in ("dual", "rigid"):
            runs.append((f"{name} (no sd)", name, {"with_sd": False}))
            runs.append((f"{name} (no sd, per sample)", name, {"with_sd": False, "track_jerk_g_ps3": None}))
    results = {}
    for label, name, opts in runs:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pipe = CapturePipeline(model, method=name, **opts)
        probe = rec.slice(0, 1000)
        t_probe = best_time(lambda: pipe.run(probe), 1)
        r = rec if 1000 / t_probe > 1e5 else rec.slice(0, min(args.slow_frames, len(rec)))
        t = best_time(lambda: pipe.run(r), args.repeat)
        results[label] = len(r) / t
    base = results.get("gravity")
    print(f"arm model ({model.ndof} DOF, {len(model.units)} units), batch of up to {len(rec)} frames, "
          f"best of {args.repeat}; numpy {np.__version__}")
    print(f"{'method':30s} {'frames/s':>12s} {'x real time @100 Hz':>20s} {'vs gravity':>11s}")
    for label, fps in results.items():
        rel = f"{fps / base:11.2f}" if base else f"{'n/a':>11s}"
        print(f"{label:30s} {fps:12.4g} {fps / 100.0:20.4g} {rel}")


if __name__ == "__main__":
    main()
