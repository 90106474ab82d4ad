"""VQF (offline and online) beside the project's single-unit result on the BROAD trials, same run.

Inclination error (the angle between the estimated and the optical "up" in the sensor frame, deg)
per trial, RMSE at rest (BROAD's ``movement`` False) and in motion (True), samples without optical
truth left out and counted.  Estimators:

* ``gravity``: the project's accelerometer-only gravity method (``capture --method gravity`` on a
  one-unit 2-DOF model, as ``accmocap experiment broad`` runs it);
* ``raw``: the reading taken as gravity, ``a/|a|`` (seed eq. 2), for reference;
* ``vqf-offline``: ``vqf.offlineVQF(gyr, acc, None, Ts)`` (acausal), its 6-D quaternion;
* ``vqf-online``: ``vqf.VQF(Ts).updateBatch(gyr, acc)`` (causal, sample by sample in C++);
* ``gyro-tilt``: the project's causal gyroscope + accelerometer inclination of one unit
  (``accmocap.fuse.inclination.InclinationFilter``, default parameters, not tuned to BROAD);
* ``imu``: the capture method ``capture --method imu`` on the one-unit model (that filter, then the
  chain solver: angles, limits, branches), default options, batch; causal, so equal to streaming;
* ``imu-smooth``: the same method's offline smoother (``capture --method imu --smooth``: the filter
  forward and backward in time, combined by their variances; acausal), default options.

VQF's quaternion maps the sensor frame to a z-up earth frame, like the optical truth, so "up" in the
sensor frame is the third row of its rotation matrix for both (heading does not enter).

    pip install vqf          # optional; the project does not depend on it
    OPENBLAS_NUM_THREADS=1 PYTHONPATH=src python benchmarks/bench_vqf.py [--data ../shared/data/broad] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from accmocap.experiments.broad import (BROAD_DIR, _method_up, inclination_error_deg, load_broad_trial,
                                        one_unit_model, true_up_sensor)


def _rmse(err, mask):
    e = err[mask & np.isfinite(err)]
    return float(np.sqrt(np.mean(e ** 2))) if len(e) else float("nan")


def _imu_up(model, t, acc_g, gyr, smooth=False):
    """"up" in the sensor frame from ``capture(..., method="imu")`` on the one-unit model (the
    capture method: the inclination filter, then the chain solver), default options; ``smooth``:
    ``CapturePipeline(model, method="imu", smooth=True).run`` (the forward-backward smoother)."""
    from accmocap.capture.pipeline import CapturePipeline
    from accmocap.io.tables import Recording
    from accmocap.kinematics.forward import joint_rotation
    rec = Recording(t, acc_g[:, None, :], model.unit_names, gyr[:, None, :])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = CapturePipeline(model, method="imu", smooth=smooth).run(rec)
    R = joint_rotation(model.joints[0], np.nan_to_num(res.angles.q_rad))
    return np.einsum("nji,j->ni", R, model.up_world)


def run(data_dir: Path, trials=None):
    try:
        import vqf
    except ImportError:
        sys.exit("bench_vqf needs vqf: pip install vqf")
    files = sorted(Path(data_dir).glob("*.npz"))
    if trials:
        files = [f for f in files if any(t in f.stem for t in trials)]
    if not files:
        sys.exit(f"no BROAD trials (.npz) in {data_dir}")
    model = one_unit_model()
    rows = []
    for f in files:
        tr = load_broad_trial(f)
        z = np.load(f)
        gyr = np.ascontiguousarray(z["imu_gyr"], float)        # rad/s, sensor frame
        acc = np.ascontiguousarray(z["imu_acc"], float)        # m/s^2, sensor frame
        rate = tr["rate_hz"]
        Ts = 1.0 / rate
        t = np.arange(len(acc)) / rate
        up_true, mov = tr["up_true"], tr["movement"]
        ests, secs = {}, {}
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ests["gravity"] = _method_up("gravity", model, t, tr["acc_g"])
        secs["gravity"] = time.perf_counter() - t0
        ests["raw"] = tr["acc_g"]
        secs["raw"] = 0.0
        t0 = time.perf_counter()
        ests["vqf-offline"] = true_up_sensor(vqf.offlineVQF(gyr, acc, None, Ts)["quat6D"])
        secs["vqf-offline"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        ests["vqf-online"] = true_up_sensor(vqf.VQF(Ts).updateBatch(gyr, acc)["quat6D"])
        secs["vqf-online"] = time.perf_counter() - t0
        from accmocap.fuse.inclination import InclinationFilter
        t0 = time.perf_counter()
        ests["gyro-tilt"] = InclinationFilter().run(t, tr["acc_g"], gyr)[0]
        secs["gyro-tilt"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        ests["imu"] = _imu_up(model, t, tr["acc_g"], gyr)
        secs["imu"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        ests["imu-smooth"] = _imu_up(model, t, tr["acc_g"], gyr, smooth=True)
        secs["imu-smooth"] = time.perf_counter() - t0
        missing = int((~np.isfinite(up_true).all(axis=1)).sum())
        for name, up in ests.items():
            err = inclination_error_deg(up, up_true)
            rows.append({"trial": tr["name"], "estimator": name, "rest_rmse_deg": _rmse(err, ~mov),
                         "motion_rmse_deg": _rmse(err, mov), "samples": len(err), "missing_truth": missing,
                         "seconds": secs[name], "x_real_time": (len(err) / rate) / secs[name] if secs[name] else None})
    return rows


def table(rows) -> str:
    names = list(dict.fromkeys(r["estimator"] for r in rows))
    trials = list(dict.fromkeys(r["trial"] for r in rows))
    by = {(r["trial"], r["estimator"]): r for r in rows}
    head = "| trial | " + " | ".join(f"{n} rest / motion" for n in names) + " |"
    out = [head, "| --- |" + " ---: |" * len(names)]
    for tname in trials:
        cells = [f"{by[tname, n]['rest_rmse_deg']:.2f} / {by[tname, n]['motion_rmse_deg']:.2f}" for n in names]
        out.append(f"| {tname} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def ratio_table(rows, est="imu-smooth", ref="vqf-offline") -> str:
    """``est`` against ``ref`` per trial, 3 decimals: rest / motion RMSE of each, the motion ratio
    (issue 15's target: <= 1.2) and whether ``est``'s rest RMSE is <= ``ref``'s."""
    by = {(r["trial"], r["estimator"]): r for r in rows}
    trials = [tn for tn in dict.fromkeys(r["trial"] for r in rows) if (tn, est) in by and (tn, ref) in by]
    out = [f"| trial | {est} rest / motion | {ref} rest / motion | motion ratio | rest <= {ref} |",
           "| --- | ---: | ---: | ---: | --- |"]
    for tn in trials:
        a, b = by[tn, est], by[tn, ref]
        ok = a["rest_rmse_deg"] <= b["rest_rmse_deg"]
        out.append(f"| {tn} | {a['rest_rmse_deg']:.3f} / {a['motion_rmse_deg']:.3f} | {b['rest_rmse_deg']:.3f} / "
                   f"{b['motion_rmse_deg']:.3f} | {a['motion_rmse_deg'] / b['motion_rmse_deg']:.2f} | "
                   f"{'yes' if ok else 'no'} ({a['rest_rmse_deg'] - b['rest_rmse_deg']:+.4f}) |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=BROAD_DIR)
    ap.add_argument("--trials", nargs="*", default=None, help="substrings of trial names (default: all)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    rows = run(a.data, a.trials)
    print("inclination RMSE, deg (rest / motion), BROAD, one run:")
    print(table(rows))
    for est in ("imu", "imu-smooth"):
        print(f"\n{est} against vqf-offline (3 decimals):")
        print(ratio_table(rows, est))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
