"""Speed of the model-based estimator (capture method ``model``) on the ``arm`` preset.

Prints frames per second of ``model`` beside the gravity-only method in the same run, the factor
over real time at 100 Hz, and the per-call cost of the lean sensor model against
``accmocap.kinematics.sensor_model`` for one frame's cubature points.

    PYTHONPATH=src python benchmarks/bench_model_estimator.py [--seconds 20] [--repeat 3]
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import replace

import numpy as np

from accmocap.capture import CapturePipeline
from accmocap.estimate import SpecificForceModel
from accmocap.kinematics import sensor_model
from accmocap.model import load_model
from accmocap.simulate import IDEAL, simulate
from accmocap import make_motion


def best_of(fn, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the simulated arm swing, s")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs")
    args = ap.parse_args()
    model = load_model("arm")
    rate = 100.0
    sim = simulate(model, make_motion("arm-swing", model), duration_s=args.seconds, rate_hz=rate,
                   errors=replace(IDEAL, noise_mg=5.0), seed=0)
    n = len(sim.recording)
    print(f"arm preset, arm swing, {n} frames at {rate:g} Hz ({args.seconds:g} s), best of {args.repeat}")
    fps = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name in ("gravity", "model"):
            pipe = CapturePipeline(model, method=name)
            fps[name] = n / best_of(lambda: pipe.run(sim.recording), args.repeat)
    print(f"{'method':10s} {'frames/s':>12s} {'x real time @100 Hz':>20s} {'relative to gravity':>20s}")
    for name, v in fps.items():
        print(f"{name:10s} {v:12.0f} {v / rate:20.1f} {v / fps['gravity']:20.4f}")
    # one frame's cubature points: 2 n_state = 18 points in one call
    pts = 18
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.normal(0, 1, (3, pts, model.ndof))
    fast = SpecificForceModel(model)
    calls = 2000
    t_fast = best_of(lambda: [fast(q, qd, qdd) for _ in range(calls)], args.repeat) / calls
    t_ref = best_of(lambda: [sensor_model(model, q, qd, qdd) for _ in range(calls // 4)], args.repeat) / (calls // 4)
    print(f"sensor model, {pts} points per call: lean {t_fast * 1e6:.0f} us, sensor_model {t_ref * 1e6:.0f} us "
          f"(lean is {t_ref / t_fast:.1f}x faster)")


if __name__ == "__main__":
    main()
