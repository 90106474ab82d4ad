"""Benchmark: fused joint angles + covariance for one (leaf) segment with 2 and with 4 units on a 2-DOF
joint (``fuse_segment``: the weighted mean or seed eq. 18-19, the solve, the analytic Jacobian,
``J Q J^T``, the singularity floor/cap and flags; no children, so no reference vector to carry),
against a bare numpy atan2 tilt of the same samples (every unit's alpha, beta; no fusion, no
covariance), measured in the same run.  Prints samples/s and the ratio fused / bare.

    PYTHONPATH=src python benchmarks/bench_fusion.py [--samples 200000] [--repeat 7]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from accmocap.fuse import fuse_segment, segment_noise_cov
from accmocap.model.body import BodyModel


def _model(k):
    units = [dict(name=f"u{i}", segment="link", position=[0.0, -0.1 * (i + 1), 0.0]) for i in range(k)]
    return BodyModel.build("bench", [dict(name="joint", parent="world", segment="link", origin=[0, 0, 0], axes="zx",
                                          limits=[[-90, 90], [-180, 180]])], units)


def bare_tilt(f):
    """Seed eq. 10-11 per unit, the least anyone would compute: (N, K, 2) radians."""
    fx, fy, fz = f[..., 0], f[..., 1], f[..., 2]
    beta = np.arctan2(-fz, fy)
    alpha = np.arctan2(fx, np.hypot(fy, fz))
    return alpha, beta


def best_times(fns, repeat):
    """Best wall time of each function, measured interleaved (the machine may be shared: alternating
    the runs exposes all of them to the same load, and the best of several is the least disturbed)."""
    best = [np.inf] * len(fns)
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            t = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t)
    return best


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n = args.samples
    print(f"{n} samples per run, best of {args.repeat}")
    print(f"{'units':>5s} {'mode':>12s} {'fused samples/s':>16s} {'bare tilt samples/s':>20s} {'ratio':>7s}")
    for k in (2, 4):
        m = _model(k)
        j = m.joints[0]
        q = np.column_stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-2, 2, n)])
        a, b = q[:, 0], q[:, 1]
        f0 = np.column_stack([np.sin(a), np.cos(a) * np.cos(b), -np.cos(a) * np.sin(b)])
        f = f0[:, None, :] + rng.normal(scale=5e-3, size=(n, k, 3))
        Q = np.stack([np.diag(rng.uniform(2e-3, 6e-3, 3) ** 2) for _ in range(k)])
        Qs = segment_noise_cov(np.stack([u.R_segment_unit for u in m.units]), Q)
        up = np.tile([0.0, 1.0, 0.0], (n, 1))
        valid = np.ones((n, k), bool)
        modes = ("measurement", "information")
        times = best_times([lambda: bare_tilt(f)] + [lambda m=m: fuse_segment(j, up, f, Qs, valid, None, mode=m,
                                                                          need_reference=False)
                                                    for m in modes], args.repeat)
        t_bare = times[0]
        for mode, t_f in zip(modes, times[1:]):
            print(f"{k:5d} {mode:>12s} {n / t_f:16.3g} {n / t_bare:20.3g} {t_bare / t_f:7.3f}")


if __name__ == "__main__":
    main()
