"""Hinge RMSE on RepoIMU 02a (three-link pendulum, one IMU per link, Vicon truth): ``imu`` (with the
recording's gyroscopes) against ``gravity`` (accelerometers only), same run, same fitted model.

The model, the accelerometer readings and the truth come from ``accmocap.experiments.realchains``
(geometry, mounting and scale fitted on the first 30 % only; scored after it).  The gyroscope
columns are read from the same files with the same rows kept and attached to the recording (rad/s,
unit frame).

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=src python benchmarks/bench_imu_repoimu.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

from accmocap.capture.pipeline import capture
from accmocap.experiments.realchains import SHARED_DATA_DIR, load_real_chain
from accmocap.io.tables import Recording


def repoimu_gyro(root: Path) -> np.ndarray:
    """(N, 3, 3) rad/s, the rows ``load_repoimu`` keeps."""
    d = root / "repoimu_pendulum"
    data = [np.loadtxt(d / f"Pendulum_Test02a_Trial1_Segment_{k}.csv", delimiter=";", skiprows=2,
                       converters=lambda v: float(v.replace(",", "."))) for k in (1, 2, 3)]
    t = data[0][:, 0]
    keep = np.concatenate([[True], np.diff(t) > 0])
    keep &= np.maximum.accumulate(t) == t
    keep[1:] &= np.diff(t) > 0
    return np.stack([dd[keep, 8:11] for dd in data], 1)


def run(root: Path):
    rc = load_real_chain("repoimu", root)
    gyr = repoimu_gyro(root)
    rec = Recording(rc.recording.time_s, rc.recording.f_g, rc.recording.unit_names, gyr)
    score = rc.score_mask
    q_true = rc.truth.q_rad
    rows = []
    for method in ("gravity", "imu"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = capture(rc.model, rec, method=method)
        for d in rc.hinge_dofs:
            i = rc.model.dof_names.index(d)
            e = np.degrees((res.angles.q_rad[:, i] - q_true[:, i] + np.pi) % (2 * np.pi) - np.pi)
            sd = np.degrees(res.angles.sd_rad[:, i])
            m = score & np.isfinite(e)
            rows.append((method, d, float(np.sqrt(np.mean(e[m] ** 2))),
                         float(np.mean(np.abs(e[m]) < 1.96 * sd[m])), int(m.sum())))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=SHARED_DATA_DIR)
    a = ap.parse_args(argv)
    print("RepoIMU 02a, hinge RMSE after the fitting part (deg), coverage of +-1.96 sd:")
    print("| method | dof | RMSE deg | coverage | samples |\n| --- | --- | ---: | ---: | ---: |")
    for m, d, r, c, n in run(a.data):
        print(f"| {m} | {d} | {r:.2f} | {100 * c:.1f} % | {n} |")


if __name__ == "__main__":
    main()
