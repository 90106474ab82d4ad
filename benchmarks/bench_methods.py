"""Frames per second of every registered capture method on the ``arm`` model, beside the gravity-only
method in the same run, and the factor over real time at 100 Hz.

    PYTHONPATH=src python benchmarks/bench_methods.py [--frames 200000] [--repeat 3]

Batch: the whole recording as one chunk (time vectorised).  Methods that do not apply to the arm are
listed and skipped.  The closed-form methods (gravity, dual, rigid) also run with the noise covariance given (``noise
given``: no noise estimate from the recording's static stretches, which ``run`` otherwise does first;
``noise estimate alone`` is that estimate's own cost), without their uncertainty output
(``with_sd=False``) and, for dual, without tracking, to show what each part costs.
"""

from __future__ import annotations

import argparse
import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")      # one thread: CPU time = the method's own cost, fair across methods

import time
import warnings
from dataclasses import replace

import numpy as np

from accmocap import IDEAL, CapturePipeline, load_model, make_motion, simulate
from accmocap.capture.methods import METHODS


def best_time(fn, repeat):
    """Best of ``repeat`` runs: (wall seconds, CPU seconds of this process).  On a shared machine the
    CPU time is the fairer figure (other people's jobs stretch the wall time, not the CPU time)."""
    walls, cpus = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return min(walls), min(cpus)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200_000, help="frames per run (100 Hz)")
    ap.add_argument("--repeat", type=int, default=5, help="runs per method; the best counts (a shared machine has blips)")
    ap.add_argument("--slow-frames", type=int, default=5_000,
                    help="frames for methods slower than 2e4 frames/s in a first 1000-frame probe")
    args = ap.parse_args(argv)
    arm = load_model("arm")
    print(f"arm model ({arm.ndof} DOF, {len(arm.units)} units); 'arm+1' adds a third unit per segment "
          "(in the plane of the joints) so that 'rigid' applies")
    for label, model in (("arm", arm), ("arm+1", _arm_plus_one(arm))):
        print(f"--- {label}")
        _bench_model(model, args)


def _arm_plus_one(arm):
    d = arm.to_dict()
    units = d["units"] + [{"name": "ua_side", "segment": "upper_arm", "position": [0.03, -0.18, 0.0]},
                          {"name": "fa_side", "segment": "forearm", "position": [0.03, -0.15, 0.0]}]
    return arm.replace_units(units)


def _bench_model(model, args):
    motion = make_motion("arm-swing", model)
    sim = simulate(model, motion, duration_s=args.frames / 100.0, rate_hz=100.0,
                   errors=replace(IDEAL, noise_mg=5.0), seed=0)
    rec = sim.recording
    runs = []
    noise = {u: np.eye(3) * 0.005 ** 2 for u in model.unit_names}
    for name, (_f, _d, applies, _r) in METHODS.items():
        if not applies(model):
            print(f"skip {name}: does not apply to this model")
            continue
        if getattr(_f, "needs_gyro", False):
            print(f"skip {name}: needs gyroscope readings (this recording is accelerometer-only)")
            continue
        runs.append((name, name, {}))
        if name == "gravity":
            runs.append(("gravity (noise sd only)", name, {"motion_tau_s": 0.0, "mounting_sd_deg": 0.0}))
        if name in ("gravity", "dual", "rigid"):
            # the method alone: run() first estimates the noise from the static stretches (fuse.noise),
            # which a given covariance skips
            runs.append((f"{name} (noise given)", name, {"noise_cov_g2": noise}))
        if name in ("dual", "rigid"):
            runs.append((f"{name} (no sd)", name, {"with_sd": False}))
            runs.append((f"{name} (no sd, per sample)", name, {"with_sd": False, "track_jerk_g_ps3": None}))
    results = {}
    for label, name, opts in runs:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pipe = CapturePipeline(model, method=name, **opts)
        probe = rec.slice(0, 1000)
        t_probe = best_time(lambda: pipe.run(probe), 3)[0]
        r = rec if 1000 / t_probe > 2e4 else rec.slice(0, min(args.slow_frames, len(rec)))
        wall, cpu = best_time(lambda: pipe.run(r), args.repeat)
        results[label] = (len(r), len(r) / wall, len(r) / cpu)
    from accmocap.fuse.noise import estimate_noise_cov
    valid = np.isfinite(rec.f_g).all(axis=2)
    _, t_noise = best_time(lambda: estimate_noise_cov(rec.time_s, rec.f_g, rec.unit_names, valid), args.repeat)
    results["noise estimate alone"] = (len(rec), np.nan, len(rec) / t_noise)
    base = results.get("gravity")
    print(f"{model.name}: {len(model.units)} units, batch, best of {args.repeat}; numpy {np.__version__}; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"{'method':30s} {'frames':>7s} {'frames/s wall':>14s} {'frames/s CPU':>13s} {'x real time (CPU)':>18s} "
          f"{'vs gravity (CPU)':>17s}")
    for label, (nf, fw, fc) in results.items():
        rel = f"{fc / base[2]:17.2f}" if base else f"{'n/a':>17s}"
        print(f"{label:30s} {nf:7d} {fw:14.4g} {fc:13.4g} {fc / 100.0:18.4g} {rel}")
    # the targets of issue 5, on each method as a user runs it (noise estimated from the recording)
    for name, target in (("gravity", 1e4), ("dual", 1e4), ("rigid", 1e4), ("model", 20.0)):
        if name in results:
            x = results[name][2] / 100.0
            print(f"target {name}: >= {target:g}x real time at 100 Hz (CPU): {x:.4g}x "
                  f"{'met' if x >= target else 'NOT MET'}")


if __name__ == "__main__":
    main()
