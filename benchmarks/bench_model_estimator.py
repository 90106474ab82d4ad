"""Speed of the model-based estimator (capture method ``model``) on the ``arm`` and ``fullbody`` presets.

Prints, in one run (one BLAS thread, CPU time of this process -- steadier than wall time on a shared
machine --, best of ``--repeat``):

* ``arm`` (arm swing, 100 Hz, ``CapturePipeline.run`` as ``capture`` calls it: the filter with its
  closed-form monitor) beside the gravity method: frames per second and the factor over real time for
  the whole recording (``--seconds``, start-up bank included) and for the frames after the start-up
  (the marginal cost: a recording 6 times as long, minus this one), with the compiled kernels
  (numba, ``accmocap._jit``) and with the numpy reference path (``jit_disabled``);
* the lean sensor model for one frame's cubature points, compiled and numpy, against
  ``accmocap.kinematics.sensor_model``;
* with ``--fullbody``: the 27-DOF ``fullbody`` preset (swing, 100 Hz), whole recording and after the
  start-up, compiled kernels only (the numpy path takes minutes there);
* with ``--breakdown``: where one whole run's CPU time goes inside the method (the first frame's
  fit, the cubature updates of the start-up bank, the compiled steady loop, the closed-form checks
  of the bank frames), compiled kernels, for ``arm`` and (with ``--fullbody``) ``fullbody``.

    PYTHONPATH=src python benchmarks/bench_model_estimator.py [--seconds 20] [--repeat 3] [--fullbody] [--breakdown]
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from accmocap import _jit, make_motion  # noqa: E402
from accmocap.capture import CapturePipeline  # noqa: E402
from accmocap.estimate import SpecificForceModel  # noqa: E402
from accmocap.kinematics import sensor_model  # noqa: E402
from accmocap.model import load_model  # noqa: E402
from accmocap.simulate import IDEAL, simulate  # noqa: E402


def best_of(fn, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def run_times(model, motion, seconds, rate, repeat, method="model"):
    """(whole-recording seconds, n frames, seconds for 5x more frames after the start-up) of
    ``CapturePipeline(model, method).run``."""
    short = simulate(model, make_motion(motion, model), duration_s=seconds, rate_hz=rate,
                     errors=replace(IDEAL, noise_mg=5.0), seed=0)
    long = simulate(model, make_motion(motion, model), duration_s=6 * seconds, rate_hz=rate,
                    errors=replace(IDEAL, noise_mg=5.0), seed=0)
    pipe = CapturePipeline(model, method=method)
    res = pipe.run(short.recording)                # compile / load the kernels outside the timing
    err = np.degrees((res.angles.q_rad - short.truth.q_rad + np.pi) % (2 * np.pi) - np.pi)
    run_times.worst_rmse_deg = float(np.nanmax(np.sqrt(np.nanmean(err ** 2, axis=0))))
    t_short = best_of(lambda: pipe.run(short.recording), repeat)
    t_long = best_of(lambda: pipe.run(long.recording), repeat)
    n = len(short.recording)
    return t_short, n, t_long - t_short, len(long.recording) - n


def breakdown(model, motion, seconds, rate):
    """{part: CPU seconds} of one whole ``CapturePipeline.run`` (after a warm-up run), by wrapping the
    method's parts; 'bank updates' are the cubature updates outside the steady loop."""
    from accmocap.estimate import model_method as mm
    rec = simulate(model, make_motion(motion, model), duration_s=seconds, rate_hz=rate,
                   errors=replace(IDEAL, noise_mg=5.0), seed=0).recording
    acc = {}
    saved = []

    def wrap(owner, attr, key):
        f = getattr(owner, attr)
        saved.append((owner, attr, f))

        def timed(*a, **k):
            t0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                acc[key] = acc.get(key, 0.0) + time.process_time() - t0
        setattr(owner, attr, timed)

    pipe = CapturePipeline(model, method="model")
    pipe.run(rec)
    for attr, key in (("_first_update", "first-frame fit"), ("_steady_run", "steady loop"),
                      ("_static_output", "closed-form checks")):
        wrap(mm.ModelBasedMethod, attr, key)
    wrap(mm, "cubature_update", "bank updates")
    try:
        t0 = time.process_time()
        pipe.run(rec)
        acc["whole run"] = time.process_time() - t0
    finally:
        for owner, attr, f in saved:
            setattr(owner, attr, f)
    return acc, len(rec)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the simulated recording, s")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs")
    ap.add_argument("--fullbody", action="store_true", help="also the 27-DOF fullbody preset (slow)")
    ap.add_argument("--breakdown", action="store_true", help="also where one run's time goes inside the method")
    args = ap.parse_args()
    rate = 100.0
    print(f"load average {os.getloadavg()[0]:.2f}; numba {'on' if _jit.jit_enabled() else 'off'}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        arm = load_model("arm")
        rows = []
        t, n, dt, dn = run_times(arm, "arm-swing", args.seconds, rate, args.repeat, "gravity")
        rows.append(("arm gravity", n / t, dn / dt))
        t, n, dt, dn = run_times(arm, "arm-swing", args.seconds, rate, args.repeat)
        rows.append(("arm model, compiled", n / t, dn / dt))
        with _jit.jit_disabled():
            t, n, dt, dn = run_times(arm, "arm-swing", args.seconds, rate, max(1, args.repeat - 1))
        rows.append(("arm model, numpy path", n / t, dn / dt))
        if args.fullbody:
            body = load_model("fullbody")
            t, n, dt, dn = run_times(body, "swing", args.seconds / 2, rate, 1)
            rows.append(("fullbody model, compiled", n / t, dn / dt))
            acc_model = run_times.worst_rmse_deg
            run_times(body, "swing", args.seconds / 2, rate, 1, "gravity")
            print(f"fullbody {args.seconds / 2:g} s swing, 5 mg noise: worst-DOF RMSE model {acc_model:.2f} deg, "
                  f"gravity {run_times.worst_rmse_deg:.2f} deg")
    print(f"{args.seconds:g} s recordings at {rate:g} Hz ('after start-up': 6x as long minus this one; fullbody "
          f"{args.seconds / 2:g} s)")
    print(f"{'method':28s} {'frames/s':>10s} {'x real time':>12s} {'after start-up':>16s} {'x real time':>12s}")
    for name, whole, marg in rows:
        print(f"{name:28s} {whole:10.0f} {whole / rate:12.1f} {marg:16.0f} {marg / rate:12.1f}")
    comp = dict((r[0], r) for r in rows)
    print(f"compiled / numpy path: whole {comp['arm model, compiled'][1] / comp['arm model, numpy path'][1]:.1f}x, "
          f"after start-up {comp['arm model, compiled'][2] / comp['arm model, numpy path'][2]:.1f}x")
    # one frame's cubature points: 2 n_state = 18 points in one call
    pts = 18
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.normal(0, 1, (3, pts, arm.ndof))
    fast = SpecificForceModel(arm)
    calls = 2000
    fast(q, qd, qdd)
    t_fast = best_of(lambda: [fast(q, qd, qdd) for _ in range(calls)], args.repeat) / calls
    with _jit.jit_disabled():
        t_np = best_of(lambda: [fast(q, qd, qdd) for _ in range(calls // 4)], args.repeat) / (calls // 4)
    t_ref = best_of(lambda: [sensor_model(arm, q, qd, qdd) for _ in range(calls // 4)], args.repeat) / (calls // 4)
    print(f"sensor model, {pts} points per call: lean compiled {t_fast * 1e6:.1f} us, lean numpy {t_np * 1e6:.0f} us, "
          f"sensor_model {t_ref * 1e6:.0f} us")
    if args.breakdown:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            runs = [("arm", arm, "arm-swing", args.seconds)]
            if args.fullbody:
                runs.append(("fullbody", body, "swing", args.seconds / 2))
            for name, mdl, motion, secs in runs:
                acc, n = breakdown(mdl, motion, secs, rate)
                parts = ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in acc.items() if k != "whole run")
                print(f"{name} {secs:g} s ({n} frames), one run: whole {acc['whole run'] * 1e3:.1f} ms "
                      f"({n / acc['whole run'] / rate:.1f}x real time); {parts}")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
