"""Hinge RMSE (deg) of the model-based method with and without gyroscopes, of gravity, and of the default
(``auto``; on a recording where every unit has a gyroscope it picks ``imu``) on the real
chains (``accmocap.experiments.realchains``), scored after the fitting part against the reference.

    PYTHONPATH=src python benchmarks/model_gyro_realchains.py [repoimu diodem openaxes] [--smooth]

Per recording and hinge DOF: RMSE over ``score_mask`` where the truth is finite, coverage (share of
errors within 1.96 sd), samples without an estimate; and the factor over real time of each run
(CPU time, whole recording as one chunk).
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import sys
import time
import warnings

import numpy as np

from accmocap import CapturePipeline
from accmocap.experiments.realchains import load_real_chain


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    smooth = "--smooth" in argv
    names = [a for a in argv if not a.startswith("--")] or ["repoimu", "diodem", "openaxes"]
    for name in names:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            c = load_real_chain(name, with_gyro=True)
        rec = c.recording
        dur = float(rec.time_s[-1] - rec.time_s[0])
        gy = [u for u, h in zip(rec.unit_names, rec.has_gyro) if h]
        print(f"=== {name}: {len(rec)} frames, {dur:.0f} s, {len(rec.unit_names)} units, gyroscopes on {len(gy)}; "
              f"moving_root={c.moving_root}; hinges {', '.join(c.hinge_dofs)}")
        runs = {}
        for label, method, opts in (("gravity", "gravity", {}),
                                    ("model", "model", {"use_gyro": False}),
                                    ("model+gyro", "model", {"use_gyro": True}),
                                    ("auto", "auto", {})):
            if method == "model" and c.moving_root:
                opts = dict(opts, moving_root=True)
            if method == "auto" and not all(rec.has_gyro):
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                c0 = time.process_time()
                pipe = CapturePipeline(c.model, method=method, smooth=smooth and method in ("model", "auto"), **opts)
                if method == "auto":
                    label = f"auto={pipe._resolved_for(rec).method.name}"
                res = pipe.run(rec)
                cpu = time.process_time() - c0
            runs[label] = (res.angles.q_rad, res.angles.sd_rad, cpu)
        mask = c.score_mask
        for d in c.hinge_dofs:
            k = c.model.dof_names.index(d)
            tr = c.truth.q_rad[:, k]
            line = [f"{d:>14s}"]
            for label, (q, sd, _) in runs.items():
                e = np.degrees(np.angle(np.exp(1j * (q[:, k] - tr))))
                ok = mask & np.isfinite(e)
                rmse = float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else float("nan")
                cov = float(np.mean(np.abs(e[ok]) <= 1.96 * np.degrees(sd[ok, k]))) if ok.any() and sd is not None \
                    else float("nan")
                line.append(f"{label} {rmse:6.2f} deg (cov95 {cov:4.2f})")
            print("  ".join(line))
        print("  real-time factor (CPU): " + ", ".join(f"{lb} {dur / cpu:.1f}x" for lb, (_, _, cpu) in runs.items()))


if __name__ == "__main__":
    main()
