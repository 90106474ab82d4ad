"""float32 against float64 for the gravity method (issue 17): max and RMS of the angle difference (deg)
and of the sd's relative difference, on the seed's arm swing, random poses (near-singular ones
among them, and a set within 1e-4..3 deg of a 2-DOF joint's gimbal direction), the arm and fullbody
with every unit a random direction, and optionally a real recording (a folder with ``model.toml``
and ``rec.csv`` from ``accmocap import``, e.g. RepoIMU: ``docs/import.md``).  Prints a Markdown table
(``docs/fusion.md``, "float32"); notes on stderr.

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=src python benchmarks/float32_accuracy.py [IMPORTED_FOLDER]
"""
import sys
import warnings

import numpy as np
from scipy.spatial.transform import Rotation

import accmocap as am
from accmocap.flags import Flag
from accmocap.methods.gravity import GravityMethod
from accmocap.model.body import BodyModel


def stats(name, q64, q32, s64, s32, fl=None):
    q64, q32, s64, s32 = (np.asarray(x, float) for x in (q64, q32, s64, s32))
    ok = np.isfinite(q64)
    assert np.array_equal(ok, np.isfinite(q32))
    dq = np.degrees(np.abs(np.angle(np.exp(1j * (q32 - q64)))))[ok]   # wrapped (a +-pi branch: not a difference)
    okS = np.isfinite(s64) & (s64 > 0)
    rs = np.abs(s32[okS] / s64[okS] - 1.0)
    line = (f"| {name} | {ok.sum()} | {dq.max():.2g} | {np.sqrt(np.mean(dq**2)):.2g} | {rs.max():.2g} | "
            f"{np.sqrt(np.mean(rs**2)):.2g} |")
    print(line, flush=True)
    return dq


def rand_dirs(rng, n):
    v = rng.normal(size=(n, 3)); return v / np.linalg.norm(v, axis=1, keepdims=True)


def one_unit():
    return BodyModel.build("one_unit", [{"name": "tilt", "parent": "world", "segment": "box", "origin": [0, 0, 0],
                                         "axes": "zx", "limits": [[-180, 180], [-180, 180]]}],
                           [{"name": "imu", "segment": "box", "position": [0, 0, 0]}])


def run(meth_opts, model, t, f, valid):
    out = {}
    for d in ("float64", "float32"):
        m = GravityMethod(model, dtype=d, **meth_opts)
        o, _ = m.step(m.init_state(), t, f, valid)
        out[d] = o
    return out


print("| case | samples (DOF values) | angle max deg | angle RMS deg | sd rel. max | sd rel. RMS |")
print("| --- | --- | --- | --- | --- | --- |")
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    # 1. the seed's arm swing, through accmocap.capture (noise estimated, realistic errors)
    arm = am.load_model("arm")
    sim = am.simulate(arm, am.make_motion("arm-swing", arm), duration_s=60.0, errors=am.REALISTIC, seed=0)
    a = am.capture(arm, sim.recording, method="gravity")
    b = am.capture(arm, sim.recording, method="gravity", dtype="float32")
    assert b.angles.q_rad.dtype == np.float32
    stats("arm swing (seed, 60 s, realistic errors), capture", a.angles.q_rad, b.angles.q_rad, a.angles.sd_rad,
          b.angles.sd_rad)
    for c in a.angles.extra:
        assert np.array_equal(a.angles.extra[c], b.angles.extra[c]), c
    # 2. random poses: every reading direction on the sphere, |f| 1 +- 0.05, one unit 2-DOF and the arm
    rng = np.random.default_rng(0)
    n = 200_000
    m1 = one_unit()
    f = (rand_dirs(rng, n) * rng.uniform(0.95, 1.05, (n, 1)))[:, None, :]
    t = np.arange(n) / 100.0
    o = run(dict(noise_cov_g2={"imu": np.eye(3) * 25e-6}), m1, t, f, np.ones((n, 1), bool))
    fl = o["float64"].joint_flags[:, 0]
    sing = (fl & int(Flag.SINGULAR)) != 0
    stats("one unit 2-DOF (zx), random directions, not singular", o["float64"].q_rad[~sing], o["float32"].q_rad[~sing],
          o["float64"].sd_rad[~sing], o["float32"].sd_rad[~sing])
    stats("one unit 2-DOF (zx), random directions, FLAG_SINGULAR", o["float64"].q_rad[sing], o["float32"].q_rad[sing],
          o["float64"].sd_rad[sing], o["float32"].sd_rad[sing])
    print(f"  (flags equal: {np.mean(o['float64'].joint_flags == o['float32'].joint_flags):.6f})", file=sys.stderr)
    # near-singular: directions within 1e-4 .. 3 deg of the singular ones found above
    d0 = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])[rng.integers(0, 2, n)]   # +-x: the zx joint's gimbal (c3 = 0)
    ax = rand_dirs(rng, n)
    ang = np.radians(10 ** rng.uniform(-4, np.log10(3.0), n))
    fn = Rotation.from_rotvec(ax * ang[:, None]).apply(d0 / np.linalg.norm(d0, axis=1, keepdims=True))[:, None, :]
    o = run(dict(noise_cov_g2={"imu": np.eye(3) * 25e-6}), m1, t, fn, np.ones((n, 1), bool))
    dq = stats("one unit 2-DOF, within 1e-4..3 deg of its gimbal direction (+-x)", o["float64"].q_rad, o["float32"].q_rad,
               o["float64"].sd_rad, o["float32"].sd_rad)
    print(f"  (flags equal: {np.mean(o['float64'].joint_flags == o['float32'].joint_flags):.6f})", file=sys.stderr)
    # exactly at a gimbal direction (the 2-DOF zx joint's c3 = 0 cases) - the grid of axis directions
    for name in ("arm", "fullbody"):
        model = am.load_model(name)
        k = len(model.units)
        nn = 20_000 if name == "fullbody" else n
        f = rand_dirs(rng, nn * k).reshape(nn, k, 3) * rng.uniform(0.95, 1.05, (nn, k, 1))
        o = run({}, model, np.arange(nn) / 100.0, f, np.ones((nn, k), bool))
        sg = ((o["float64"].joint_flags & int(Flag.SINGULAR)) != 0).any(axis=1)
        for lab, sel in (("no joint singular", ~sg), ("a joint FLAG_SINGULAR", sg)):
            stats(f"{name}: every unit a random direction, {lab}", o["float64"].q_rad[sel], o["float32"].q_rad[sel],
                  o["float64"].sd_rad[sel], o["float32"].sd_rad[sel])
        s64, s32 = o["float64"].sd_rad, o["float32"].sd_rad.astype(float)
        r = np.abs(s32 / s64 - 1)
        print(f"  ({name}: sd rel > 1e-4 in {np.mean(r > 1e-4):.2e} of DOF values, of those in a sample with a singular joint: "
              f"{np.mean(sg[np.nonzero(r > 1e-4)[0]]) if (r > 1e-4).any() else float('nan'):.3f})", file=sys.stderr)
        print(f"  (flags equal: {np.mean(o['float64'].joint_flags == o['float32'].joint_flags):.6f})", file=sys.stderr)
    # 3. a real recording: RepoIMU pendulum (accmocap import repoimu), gravity method
    if len(sys.argv) > 1:
        model = am.load_model(sys.argv[1] + "/model.toml")
        rec = am.read_recording(sys.argv[1] + "/rec.csv", model)
        a = am.capture(model, rec, method="gravity")
        b = am.capture(model, rec, method="gravity", dtype="float32")
        stats("RepoIMU pendulum (3 hinges, 174 s at 25 Hz), capture", a.angles.q_rad, b.angles.q_rad,
              a.angles.sd_rad, b.angles.sd_rad)
        print(f"  (extra columns equal: {all(np.array_equal(a.angles.extra[c], b.angles.extra[c]) for c in a.angles.extra)})",
              file=sys.stderr)
