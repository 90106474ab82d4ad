"""Where the compiled gravity chain's time goes (issue 17, the float32 target): copies of
``accmocap.fuse._kernels.chain_rows`` cut after each stage (a ``continue`` at the stage's comment
marker), timed on the one-unit 2-DOF recording of ``bench_speed.py`` (limits +-180 deg: both
branches inside, continuity decides every sample), CPU ns per sample, cumulative.  Each copy is
compiled afresh (about 20-40 s each) in its own process.  Figures in ``docs/fusion.md``, "float32".

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=src python benchmarks/chain_stages.py [--samples 1000000]
"""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
MARKERS = ["# ---- fusion: the parent vector", "# ---- the inputs in the joint's axes frame", "# ---- the Jacobians",
           "# ---- V_own", "# ---- floor lambda_min", "# ---- the reference vector", "# ---- outputs"]
LABELS = ["read the unit", "fusion (table row, weighted mean, Q_f + motion variance)",
          "solve (two candidates, four atan2, limits' wraps, continuity pick, flags)", "the two Jacobians",
          "J Q J^T, the fold flag", "floor (closed-form gains), cap", "reference vector (a leaf: none)",
          "outputs (sqrt, motion flag, NaN for unobservable DOFs)"]


def one(stage: int, n: int, folder: str) -> float:
    import accmocap.fuse._kernels as K0
    src = Path(K0.__file__).read_text()
    for a, b in (("from .._jit import", "from accmocap._jit import"),
                 ("from ..angles._kernels import", "from accmocap.angles._kernels import"),
                 ("from ..flags import", "from accmocap.flags import")):
        src = src.replace(a, b)
    out = []
    for ln in src.split("\n"):
        if stage < len(MARKERS) and MARKERS[stage] in ln:
            out.append(ln[:len(ln) - len(ln.lstrip())] + "continue")
        out.append(ln)
    (Path(folder) / f"_chain_cut{stage}.py").write_text("\n".join(out))
    sys.path.insert(0, folder)
    K = importlib.import_module(f"_chain_cut{stage}")
    sys.path.insert(0, str(HERE))
    from bench_speed import one_unit_model, tilt_recording
    from accmocap.methods.gravity import _NO_CP, _NO_F, _NO_I, _NO_UP, _NO_V, _OUT_CU, _OUT_U, GravityMethod
    model = one_unit_model()
    t, f = tilt_recording(n)
    ok = np.ones((n, 1), bool)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = GravityMethod(model, noise_cov_g2={"imu": np.eye(3) * 25e-6})
    c = m._chain
    mvar, _ = m._motion_var(m.init_state(), t, f, ok)
    q, sd = np.empty((n, 2)), np.empty((n, 2))
    fl, last = np.empty((n, 1), np.int64), np.empty((1, 3))

    def go(k):
        K.run_chain(c["ipc"], c["fpc"], c["sing_sin"], f[:k], c["R_su"], True, ok[:k], c["unit_idx"], c["up"], c["W"],
                    c["Qf"], c["lam"], np.ascontiguousarray(mvar[:, :k]), True, 0.1, np.zeros(2), False, c["unobs"],
                    False, _NO_UP, _NO_CP, False, q, sd, fl, _NO_V, _NO_I, _NO_F, _OUT_U, _OUT_CU, last)
    go(10)
    best = np.inf
    for _ in range(5):
        t0 = time.process_time()
        go(n)
        best = min(best, time.process_time() - t0)
    return best / n * 1e9


def wraps(n: int = 2_000_000) -> tuple[float, float]:
    """CPU ns per sample of four ``wrap_pi1`` (the continuity pick's float modulo) and of four
    ``wrap_lim1`` (the limits' shifts), each in a compiled loop."""
    from accmocap._jit import njit
    from accmocap.angles._kernels import wrap_lim1, wrap_pi1

    @njit(error_model="numpy", cache=False)
    def four_pi(a, out):
        for i in range(a.shape[0]):
            x, y = a[i, 0], a[i, 1]
            out[i] = abs(wrap_pi1(x - y)) + abs(wrap_pi1(y - x)) + abs(wrap_pi1(x + y)) + abs(wrap_pi1(x))

    @njit(error_model="numpy", cache=False)
    def four_lim(a, out):
        for i in range(a.shape[0]):
            x, y = a[i, 0], a[i, 1]
            out[i] = (wrap_lim1(x, -3.14159, 3.14159) + wrap_lim1(y, -3.14159, 3.14159)
                      + wrap_lim1(x + y, -3.14159, 3.14159) + wrap_lim1(x - y, -3.14159, 3.14159))
    a = np.random.default_rng(0).uniform(-3, 3, (n, 2))
    o = np.empty(n)
    res = []
    for fn in (four_pi, four_lim):
        fn(a[:5], o[:5])
        best = np.inf
        for _ in range(5):
            t0 = time.process_time()
            fn(a, o)
            best = min(best, time.process_time() - t0)
        res.append(best / n * 1e9)
    return res[0], res[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--stage", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--folder", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.stage is not None:
        print(f"{one(args.stage, args.samples, args.folder):.1f}")
        return
    print(f"{args.samples} samples, CPU time, best of 5; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    prev = 0.0
    with tempfile.TemporaryDirectory() as folder:
        for s in range(len(MARKERS) + 1):
            r = subprocess.run([sys.executable, __file__, "--stage", str(s), "--folder", folder, "--samples",
                                str(args.samples)], capture_output=True, text=True, check=True)
            ns = float(r.stdout.strip().splitlines()[-1])
            print(f"  up to and with {LABELS[s]:75s} {ns:7.1f} ns/sample (this stage {ns - prev:+.1f})", flush=True)
            prev = ns
    pi4, lim4 = wraps()
    print(f"  four wrap_pi1 alone {pi4:.1f} ns/sample, four wrap_lim1 alone {lim4:.1f} (compiled loops)")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
