"""OpenSense's IMU inverse kinematics on orientations exported from a whole converted OpenSim model.

    PYTHONPATH=src python benchmarks/opensense_accuracy.py [--osim PATH] [--keep-below-knee]

The model (default: ../shared/data/opensim_opensense/Rajagopal_2015.osim) is converted with
``accmocap model from-osim``; every coordinate that OpenSim does not lock moves by a sinusoid of
20-40 deg peak to peak (starting from the default pose, 26 frames at 50 Hz); the segments'
orientations are exported with ``--format opensense``; OpenSim's ``IMUPlacer`` and
``IMUInverseKinematicsTool`` run on the .osim itself; the script prints, per coordinate, the motion's
range and the largest difference between OpenSim's result and accmocap's angles (deg).  By default
the bodies below the knees are left out (``""`` in the mapping's ``[bodies]``), because the converted
model lacks the walker knee's coupled rotations (``from-osim`` names them); ``--keep-below-knee``
writes them too.  Not a test: it measures how far an approximate conversion carries.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np

from accmocap.io.opensense import write_opensense
from accmocap.io.osim_model import load_osim, model_from_osim
from accmocap.io.osim_names import OsimNames
from accmocap.io.tables import AnglesTable

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "opensim_opensense"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--osim", default=str(SHARED / "Rajagopal_2015.osim"))
    ap.add_argument("--keep-below-knee", action="store_true")
    args = ap.parse_args()
    conv = model_from_osim(args.osim)
    model = conv.model
    osim, om, state = load_osim(args.osim)
    t = np.arange(26) / 50.0
    lim = model.limits_rad()
    q = np.zeros((len(t), model.ndof))
    for k, dof in enumerate(model.dof_names):
        c = om.getCoordinateSet().get(conv.coordinates[dof])
        if c.get_locked():
            continue                                    # OpenSim's IK keeps a locked coordinate at 0
        lo, hi = lim[k]
        a = min(np.radians(20.0), (hi - lo) / 3)
        if lo < 0 < hi:
            q[:, k] = np.clip(a * np.sin(2 * np.pi * t + k), lo, hi)
        else:
            q[:, k] = lo + a * np.sin(np.pi * t) ** 2
    q[0] = 0.0                                          # the default pose, for IMUPlacer
    left_out = [] if args.keep_below_knee else [f"{b}_{s}" for b in ("tibia", "talus", "calcn", "toes") for s in "rl"]
    left_out = [b for b in left_out if b in model.segments]
    with tempfile.TemporaryDirectory() as d:
        os.chdir(d)
        sto = Path(d) / "motion_orientations.sto"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            write_opensense(sto, AnglesTable(t, q, model.dof_names), model,
                            names=OsimNames(bodies={b: "" for b in left_out}))
        placer = osim.IMUPlacer()
        placer.set_model_file(str(Path(args.osim).resolve()))
        placer.set_orientation_file_for_calibration(str(sto))
        placer.set_sensor_to_opensim_rotations(osim.Vec3(0, 0, 0))
        placer.run(False)
        placer.getCalibratedModel().printToXML("calibrated.osim")
        ik = osim.IMUInverseKinematicsTool()
        ik.set_model_file("calibrated.osim")
        ik.set_orientations_file(str(sto))
        ik.set_sensor_to_opensim_rotations(osim.Vec3(0, 0, 0))
        ik.set_results_directory("ik")
        ik.set_time_range(0, float(t[0]))
        ik.set_time_range(1, float(t[-1]))
        ik.run(False)
        res = osim.TimeSeriesTable("ik/ik_motion_orientations.mot")
        print(f"{Path(args.osim).name}: {model.ndof} DOF, {len(model.segments) - len(left_out)} segments written"
              f"{' (left out: ' + ', '.join(left_out) + ')' if left_out else ''}")
        errs = osim.TimeSeriesTable("ik/ik_motion_orientations_orientationErrors.sto")
        worst = {c: float(np.max(np.abs(errs.getDependentColumn(c).to_numpy()))) for c in errs.getColumnLabels()}
        print("OpenSim's own orientation error, largest per IMU (deg): " +
              ", ".join(f"{c} {np.degrees(v):.3f}" for c, v in worst.items()))
        print(f"{'coordinate':22s} {'range deg':>9s} {'max |OpenSim - accmocap| deg':>30s}")
        for k, dof in enumerate(model.dof_names):
            c = conv.coordinates[dof]
            err = np.max(np.abs(res.getDependentColumn(c).to_numpy() - np.degrees(q[:, k])))
            print(f"{c:22s} {np.degrees(np.ptp(q[:, k])):9.1f} {err:30.4f}")


if __name__ == "__main__":
    main()
