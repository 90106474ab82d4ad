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
   a fraction of it.  The same for float32: the float32 floor (read 3 + write 2 float32 per sample)
   and ``GravityMethod(dtype="float32").step`` on float32 readings, as a fraction of it and of the
   float64 floor.  Issue 17 asks the float32 closed-form path within 3x of the (float32) floor.
   Then why not (``--breakdown``): ns per sample of the parts (the causal motion variance, libm's
   atan2 four times: what the 2-DOF solve calls), and a stripped float32 probe (the tilt and its
   noise-only sd, a polynomial atan2, no flags, limits, motion, fusion table: not the method), on
   the (N, 1, 3) readings and on one array per axis.

Times are the best of ``--repeat`` runs, interleaved (CPU time of this process; wall time beside).

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=src python benchmarks/bench_speed.py [--samples 1000000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import math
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
    """Read 3, write 2 per sample (the memory floor's pass; float64 or float32)."""
    for i in range(a.shape[0]):
        x, y, z = a[i, 0], a[i, 1], a[i, 2]
        out[i, 0] = x + y
        out[i, 1] = y + z


@_jit.njit(error_model="numpy")
def _atan2_x4(f, out):
    """libm's atan2 four times per sample (the 2-DOF solve's count: two candidates, two angles each)."""
    for i in range(f.shape[0]):
        x, y, z = f[i, 0, 0], f[i, 0, 1], f[i, 0, 2]
        out[i, 0] = math.atan2(x, y) + math.atan2(y, x)
        out[i, 1] = math.atan2(z, y) + math.atan2(y, z)


@_jit.njit(fastmath=True, error_model="numpy", inline="always")
def _atan2_poly32(y, x):
    """float32 atan2 by an 11th-order polynomial (max error 1.1e-4 deg), selects instead of branches."""
    ax, ay = abs(x), abs(y)
    a = min(ax, ay) / (max(ax, ay) + np.float32(1e-30))
    s = a * a
    r = a * (np.float32(0.99997726) + s * (np.float32(-0.33262347) + s * (np.float32(0.19354346) + s * (
        np.float32(-0.11643287) + s * (np.float32(0.05265332) + s * np.float32(-0.01172120))))))
    r = np.float32(1.57079637) - r if ay > ax else r
    r = np.float32(3.14159274) - r if x < 0 else r
    return -r if y < 0 else r


@_jit.njit(fastmath=True, error_model="numpy")
def _tilt_sd_probe32(f, q, sd, var_g2):
    """A stripped float32 kernel: a one-unit 2-DOF tilt (two polynomial atan2) and a noise-only sd
    (three square roots, two divisions) per sample; no fusion, flags, limits, branches or motion term.
    A speed probe for what a kernel within 3x of the floor could still do, not the method."""
    for i in range(f.shape[0]):
        x, y, z = f[i, 0, 0], f[i, 0, 1], f[i, 0, 2]
        r2 = y * y + z * z
        q[i, 0] = _atan2_poly32(x, math.sqrt(r2))
        q[i, 1] = _atan2_poly32(-z, y)
        sd[i, 0] = math.sqrt(var_g2 / (r2 + x * x))
        sd[i, 1] = math.sqrt(var_g2 / (r2 + np.float32(1e-12)))


@_jit.njit(fastmath=True, error_model="numpy")
def _tilt_sd_probe32_soa(x_, y_, z_, q0, q1, s0, s1, var_g2):
    """:func:`_tilt_sd_probe32` on one array per axis (structure of arrays): LLVM vectorises this one
    (8 float32 lanes), not the (N, 1, 3) one."""
    for i in range(x_.shape[0]):
        x, y, z = x_[i], y_[i], z_[i]
        r2 = y * y + z * z
        q0[i] = _atan2_poly32(x, math.sqrt(r2))
        q1[i] = _atan2_poly32(-z, y)
        s0[i] = math.sqrt(var_g2 / (r2 + x * x))
        s1[i] = math.sqrt(var_g2 / (r2 + np.float32(1e-12)))


def memory_floor(repeat, n=8_000_000, dtype=np.float64):
    """Samples/s of a read-3/write-2 pass over (n, 3) -> (n, 2) arrays of ``dtype`` (320 MB float64,
    160 MB float32: far beyond any cache); the compiled loop where numba is installed, else two
    numpy adds."""
    a = np.random.default_rng(1).normal(size=(n, 3)).astype(dtype)
    out = np.empty((n, 2), dtype)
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
    ap.add_argument("--only3", action="store_true", help="item 3 (the floors and the method's kernel) only")
    ap.add_argument("--breakdown", action="store_true", help="item 3: also the parts, ns per sample")
    args = ap.parse_args(argv)
    n = args.samples
    print(f"{n} samples, best of {args.repeat}; numba {'on' if _jit.jit_enabled() else 'off'}; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    model = one_unit_model()
    t, f = tilt_recording(n)
    if not args.only3:
        items_1_2(args, n, model, t, f)
    item_3(args, n, model, t, f)


def items_1_2(args, n, model, t, f):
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


def item_3(args, n, model, t, f):
    """The float64 and float32 memory floors and the method's kernel in each precision, one run."""
    floor_wall, floor_cpu, how = memory_floor(args.repeat)
    floor32_wall, floor32_cpu, _ = memory_floor(args.repeat, dtype=np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        meth = GravityMethod(model, noise_cov_g2={"imu": np.eye(3) * 25e-6})
        meth32 = GravityMethod(model, noise_cov_g2={"imu": np.eye(3) * 25e-6}, dtype="float32")
    ok = np.ones((n, 1), bool)
    f32 = f.astype(np.float32)                                    # float32 readings in
    meth.step(meth.init_state(), t[:10], f[:10], ok[:10])
    meth32.step(meth32.init_state(), t[:10], f32[:10], ok[:10])
    cpu, wall = best_times([lambda: meth.step(meth.init_state(), t, f, ok),
                            lambda: meth32.step(meth32.init_state(), t, f32, ok)], args.repeat)
    r64, r32 = n / wall[0], n / wall[1]
    print(f"3. memory floor (read 3 + write 2 per sample, {how}, 8e6 samples): float64 {floor_wall:.3g} samples/s "
          f"wall ({floor_cpu:.3g} CPU), float32 {floor32_wall:.3g} ({floor32_cpu:.3g} CPU)")
    print(f"   GravityMethod.step float64 (sd, flags) {r64:.3g} samples/s wall = 1/{floor_wall / r64:.1f} of the "
          f"float64 floor")
    x32 = floor32_wall / r32
    print(f"   GravityMethod.step float32 (float32 in and out) {r32:.3g} samples/s wall = 1/{x32:.1f} of the float32 "
          f"floor (CPU: 1/{floor32_cpu * cpu[1] / n:.1f}), 1/{floor_wall / r32:.1f} of the float64 floor "
          f"({wall[0] / wall[1]:.2f}x float64's speed); "
          f"target within 3x of the floor: {'met' if x32 <= 3.0 else 'MISSES'}")
    if not args.breakdown or not _jit.jit_enabled():      # (the probes are compiled loops)
        return
    st = meth.init_state()
    out2 = np.empty((n, 2))
    q32, s32 = np.empty((n, 2), np.float32), np.empty((n, 2), np.float32)
    v32 = np.float32(25e-6)
    xyz = [np.ascontiguousarray(f32[:, 0, k]) for k in range(3)]
    outs = [np.empty(n, np.float32) for _ in range(4)]
    out2_32 = np.empty((n, 2), np.float32)
    _atan2_x4(f[:10], out2[:10])
    _atan2_x4(f32[:10], out2_32[:10])
    _tilt_sd_probe32(f32[:10], q32[:10], s32[:10], v32)
    _tilt_sd_probe32_soa(*[a[:10] for a in xyz + outs], v32)
    cpu, wall = best_times([lambda: meth._motion_var(st, t, f, ok), lambda: meth._motion_var(st, t, f32, ok),
                            lambda: _atan2_x4(f, out2), lambda: _tilt_sd_probe32(f32, q32, s32, v32),
                            lambda: _tilt_sd_probe32_soa(*xyz, *outs, v32), lambda: _atan2_x4(f32, out2_32)],
                           args.repeat)
    ns = [w / n * 1e9 for w in wall]
    print(f"   ns/sample (wall): step float64 {1e9 / r64:.1f}, float32 {1e9 / r32:.1f}; of which the causal motion "
          f"variance (compiled) {ns[0]:.1f} (float32 in: {ns[1]:.1f}); libm atan2 x4 alone {ns[2]:.1f} "
          f"(atan2f x4: {ns[5]:.1f}); the float32 "
          f"floor {1e9 / floor32_wall:.2f}, 3x of it {3e9 / floor32_wall:.2f}")
    x_aos, x_soa = floor32_wall * ns[3] / 1e9, floor32_wall * ns[4] / 1e9
    print(f"   stripped float32 probe (2 polynomial atan2 + 3 sqrt + 2 div, no flags/fusion/motion): (N, 1, 3) "
          f"readings {ns[3]:.1f} ns/sample = {x_aos:.1f}x the float32 floor's time (scalar code); one array per axis "
          f"{ns[4]:.2f} ns/sample = {x_soa:.2f}x (vectorised): within 3x {'yes' if x_soa <= 3 else 'no'}")


if __name__ == "__main__":
    main()
