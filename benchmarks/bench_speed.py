"""Issue 17's closed-form speed targets in one run, each a ratio against a baseline measured in the
same run (the machine is shared: absolute rates drift, ratios are steadier).  Prints each ratio and
whether it meets its target.

1. ``accmocap.capture(model, recording, method="gravity")`` on a one-unit 2-DOF model (everything
   inside: unit status, the noise estimate from static stretches, the method with sd and flags, the
   table) against the bare numpy atan2 tilt of the same samples (``bench_fusion.bare_tilt``).
   Target >= 1.0x.
2. Fused angles with covariance of two units on one segment (``fuse_segment``, measurement mode,
   leaf: no reference vector) against the bare tilt of the same samples.  Target >= 0.33x.
3. The memory floor: a pass that reads 3 and writes 2 float64 per sample over arrays far larger
   than the cache (a compiled loop where numba is installed, else numpy ``add`` into strided
   outputs), samples/s; the closed-form method's own kernel (``GravityMethod.step``, noise given) as
   a fraction of it.  Issue 17 asks a float32 closed-form path within 3x of the floor.

Times are the best of ``--repeat`` runs, interleaved (CPU time of this process; wall time beside).

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=src python benchmarks/bench_speed.py [--samples 1000000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from bench_fusion import bare_tilt  # noqa: E402

import accmocap  # noqa: E402
from accmocap import _jit  # noqa: E402
from accmocap.fuse import fuse_segment, segment_noise_cov  # noqa: E402
from accmocap.io.tables import Recording  # noqa: E402
from accmocap.methods.gravity import GravityMethod  # noqa: E402
from accmocap.model.body import BodyModel  # noqa: E402


def one_unit_model():
    """The model ``accmocap experiment broad`` runs: a free 2-DOF (zx) segment, one unit."""
    return BodyModel.build("one_unit", [{"name": "tilt", "parent": "world", "segment": "box", "origin": [0, 0, 0],
                                         "axes": "zx", "limits": [[-180, 180], [-180, 180]]}],
                           [{"name": "imu", "segment": "box", "position": [0, 0, 0]}])


def tilt_recording(n, k=1, seed=0, rate_hz=100.0):
    """Readings (N, k, 3) g of a segment tilting slowly through +-60 deg, 5 mg noise, with a still
    first tenth (for the noise estimate)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz
    a = 1.0 * np.sin(2 * np.pi * 0.05 * t) * (t > t[n // 10])
    b = 0.8 * np.sin(2 * np.pi * 0.03 * t + 1.0) * (t > t[n // 10])
    f0 = np.column_stack([np.sin(a), np.cos(a) * np.cos(b), -np.cos(a) * np.sin(b)])
    return t, f0[:, None, :] + rng.normal(scale=5e-3, size=(n, k, 3))


def best_times(fns, repeat):
    """Best (CPU, wall) seconds of each function, runs interleaved."""
    cpu = [np.inf] * len(fns)
    wall = [np.inf] * len(fns)
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            c0, w0 = time.process_time(), time.perf_counter()
            fn()
            cpu[i] = min(cpu[i], time.process_time() - c0)
            wall[i] = min(wall[i], time.perf_counter() - w0)
    return cpu, wall


@_jit.njit
def _stream_3_2(a, out):
    """Read 3, write 2 float64 per sample (the memory floor's pass)."""
    for i in range(a.shape[0]):
        x, y, z = a[i, 0], a[i, 1], a[i, 2]
        out[i, 0] = x + y
        out[i, 1] = y + z


def memory_floor(repeat, n=8_000_000):
    """Samples/s of a read-3/write-2 float64 pass over (n, 3) -> (n, 2) arrays (320 MB, far beyond
    any cache); the compiled loop where numba is installed, else two numpy adds."""
    a = np.random.default_rng(1).normal(size=(n, 3))
    out = np.empty((n, 2))
    if _jit.HAVE_NUMBA:
        _stream_3_2(a[:10], out[:10])
        fn, how = (lambda: _stream_3_2(a, out)), "numba loop"
    else:
        def fn():
            np.add(a[:, 0], a[:, 1], out=out[:, 0])
            np.add(a[:, 1], a[:, 2], out=out[:, 1])
        how = "numpy add"
    cpu, wall = best_times([fn], repeat)
    return n / wall[0], n / cpu[0], how


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    n = args.samples
    print(f"{n} samples, best of {args.repeat}; numba {'on' if _jit.jit_enabled() else 'off'}; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    model = one_unit_model()
    t, f = tilt_recording(n)
    rec = Recording(t, f, model.unit_names)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        accmocap.capture(model, Recording(t[:100], f[:100], model.unit_names), method="gravity")   # compile/load
        cpu, wall = best_times([lambda: bare_tilt(f), lambda: accmocap.capture(model, rec, method="gravity")],
                               args.repeat)
    r1 = cpu[0] / cpu[1]
    print(f"1. capture gravity, one unit: {n / cpu[1]:.3g} samples/s CPU ({n / wall[1]:.3g} wall); bare tilt "
          f"{n / cpu[0]:.3g} CPU ({n / wall[0]:.3g} wall); ratio {r1:.3f} (wall {wall[0] / wall[1]:.3f}); "
          f"target >= 1.0: {'met' if r1 >= 1.0 else 'MISSES'}")
    # 2. two units fused with covariance, leaf segment (as bench_fusion.py)
    m2 = BodyModel.build("bench", [dict(name="joint", parent="world", segment="link", origin=[0, 0, 0], axes="zx",
                                        limits=[[-90, 90], [-180, 180]])],
                         [dict(name=f"u{i}", segment="link", position=[0.0, -0.1 * (i + 1), 0.0]) for i in range(2)])
    _, f2 = tilt_recording(n, k=2, seed=2)
    rng = np.random.default_rng(3)
    Q = np.stack([np.diag(rng.uniform(2e-3, 6e-3, 3) ** 2) for _ in range(2)])
    Qs = segment_noise_cov(np.stack([u.R_segment_unit for u in m2.units]), Q)
    up = np.tile([0.0, 1.0, 0.0], (n, 1))
    valid = np.ones((n, 2), bool)
    j = m2.joints[0]
    fuse_segment(j, up[:10], f2[:10], Qs, valid[:10], None, need_reference=False)
    cpu, wall = best_times([lambda: bare_tilt(f2),
                            lambda: fuse_segment(j, up, f2, Qs, valid, None, need_reference=False)], args.repeat)
    r2 = cpu[0] / cpu[1]
    print(f"2. fusion of two units with covariance: {n / cpu[1]:.3g} samples/s CPU; bare tilt of the same "
          f"(2 units) {n / cpu[0]:.3g}; ratio {r2:.3f} (wall {wall[0] / wall[1]:.3f}); target >= 0.33: "
          f"{'met' if r2 >= 0.33 else 'MISSES'}")
    # 3. the memory floor and the method's own kernel (noise given: no estimate)
    floor_wall, floor_cpu, how = memory_floor(args.repeat)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        meth = GravityMethod(model, noise_cov_g2={"imu": np.eye(3) * 25e-6})
    ok = np.ones((n, 1), bool)
    meth.step(meth.init_state(), t[:10], f[:10], ok[:10])
    cpu, wall = best_times([lambda: meth.step(meth.init_state(), t, f, ok)], args.repeat)
    print(f"3. memory floor (read 3 + write 2 float64 per sample, {how}, 8e6 samples): {floor_wall:.3g} samples/s "
          f"wall ({floor_cpu:.3g} CPU); GravityMethod.step (float64, sd, flags) {n / wall[0]:.3g} samples/s wall = "
          f"1/{floor_wall / (n / wall[0]):.1f} of the floor; float32 path: not implemented (the kernel is "
          f"compute-bound, see docs/fusion.md): target within 3x: MISSES")


if __name__ == "__main__":
    main()
