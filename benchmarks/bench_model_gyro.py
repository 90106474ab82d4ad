"""Frames per second of the model-based method on the ``arm`` preset (arm swing, 100 Hz) with and without
gyroscopes, in the same run (CPU time, best of 3, one chunk, one BLAS thread), and the factor over real time;
with the compiled kernels (numba, ``accmocap._jit``) and, in the same run, the numpy reference path.

    PYTHONPATH=src python benchmarks/bench_model_gyro.py [frames]
"""
import os
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
import sys
import time, warnings, numpy as np
from accmocap import _jit, load_model, make_motion, simulate, ErrorModel
from accmocap.simulate.gyro import GyroErrorModel
from accmocap.estimate import ModelBasedMethod
warnings.simplefilter("ignore")
model = load_model("arm"); N = int(sys.argv[1]) if len(sys.argv) > 1 else 3000
sim = simulate(model, make_motion("arm-swing", model), duration_s=N / 100, rate_hz=100,
               errors=ErrorModel(bias_mg=0, scale_pct=0, misalign_deg=0), gyro=GyroErrorModel(), seed=1)
r = sim.recording; valid = np.ones(r.f_g.shape[:2], bool)
print(f"load average {os.getloadavg()[0]:.2f}")
for path in ("compiled", "numpy path"):
    if path == "compiled" and not _jit.jit_enabled():
        continue
    ctx = _jit.jit_disabled() if path == "numpy path" else None
    if ctx is not None:
        ctx.__enter__()
    for label, om in (("accelerometers only", None), ("with gyroscopes", r.omega_radps)):
        m = ModelBasedMethod(model)
        m.step(m.init_state(), r.time_s[:50], r.f_g[:50], valid[:50], omega_radps=None if om is None else om[:50])
        cpus = []
        for _ in range(3):
            c0 = time.process_time()
            m.step(m.init_state(), r.time_s, r.f_g, valid, omega_radps=om)
            cpus.append(time.process_time() - c0)
        print(f"{path}, {label}: {N / min(cpus):.0f} frames/s CPU, {N / min(cpus) / 100:.1f}x real time at 100 Hz")
    if ctx is not None:
        ctx.__exit__(None, None, None)
print(f"load average {os.getloadavg()[0]:.2f}")
