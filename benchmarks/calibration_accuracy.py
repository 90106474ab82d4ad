"""Accuracy of the calibrations against the simulator's truth (issue 4's done-when), over seeds.

    PYTHONPATH=src python benchmarks/calibration_accuracy.py [--seeds 10] [--rate 100]

Conditions: misalignment up to +-3 deg per axis, bias +-50 mg, scale +-3 %, noise 5 mg, 12-bit +-5 g,
10 s per pose; the link2dof fixture's two units (so 2 units x seeds samples per figure).  Prints the
worst case over all units and seeds, and the real imucal figures when ../shared/data is present.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from accmocap import ErrorModel, load_model, simulate
from accmocap.calibrate import (CalibrationSet, axis_angle_errors_deg, calibrate_mounting, calibrate_multi_position,
                                calibrate_reference_poses, canonical_lower, find_static_stretches, from_imucal,
                                g_norm_spread, read_sensor_csv, rotation_angle_deg)
from accmocap.capture import capture
from accmocap.experiments.fig6 import FIXTURE_POSES_DEG
from accmocap.simulate import PiecewiseStaticMotion

EM = ErrorModel(noise_mg=5, bias_mg=50, scale_pct=3, misalign_deg=3, attach_deg=0, position_error_mm=0,
                range_g=5, adc_bits=12, time_offset_ms=0)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--rate", type=float, default=100.0)
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    m = load_model("link2dof")
    ref_ax, ref_b, mp_ax, mp_b, mount, ang_before, ang_after = [], [], [], [], [], [], []
    for seed in range(a.seeds):
        units = EM.draw(2, np.random.default_rng(seed))
        bench = simulate(m, PiecewiseStaticMotion(np.radians(FIXTURE_POSES_DEG), 10.0), rate_hz=a.rate,
                         errors=units, seed=1000 + seed)
        r = calibrate_reference_poses(m, bench.recording, bench.truth, params="full")
        p = calibrate_multi_position(bench.recording, params="full")
        for k, n in enumerate(m.unit_names):
            ref_ax.append(axis_angle_errors_deg(r.units[n].K, units[k].K).max())
            ref_b.append(1e3 * np.abs(r.units[n].bias_g - units[k].bias_g).max())
            mp_ax.append(axis_angle_errors_deg(p.units[n].K, canonical_lower(units[k].K)).max())
            mp_b.append(1e3 * np.abs(p.units[n].bias_g - units[k].bias_g).max())
        rng = np.random.default_rng(5000 + seed)
        body_units = [replace(u, attach_rpy_deg=rng.uniform(-3, 3, 3)) for u in units]
        body = simulate(m, PiecewiseStaticMotion(np.radians([[0, 0], [60, 0]]), 10.0), rate_hz=a.rate,
                        errors=body_units, seed=2000 + seed)
        intr = CalibrationSet(r.units)
        mo = calibrate_mounting(m, body.recording, body.truth, intr)
        for k, n in enumerate(m.unit_names):
            mount.append(rotation_angle_deg(mo.units[n].R_attach, body_units[k].R_attach))
        cal = CalibrationSet({n: r.units[n].merged(mo.units[n]) for n in m.unit_names})
        poses = np.array([[30, 20], [-40, 60], [10, -30], [45, 120]], float)
        test = simulate(m, PiecewiseStaticMotion(np.radians(poses), 10.0), rate_hz=a.rate, errors=body_units,
                        seed=3000 + seed)
        for store, c in ((ang_before, None), (ang_after, cal)):
            q = np.degrees(capture(m, test.recording, method="gravity", calibration=c).angles.q_rad)
            idx = (test.recording.time_s // 10.0).astype(int)
            for i in range(len(poses)):
                sel = (idx == i)
                store.append(np.abs(q[sel][25:-25].mean(axis=0) - poses[i]).max())
    n = 2 * a.seeds
    print(f"simulation, {a.seeds} seeds x 2 units, {a.rate:g} Hz, 10 s per pose (worst | median)")
    print(f"  reference-pose, 12 poses: axis direction {max(ref_ax):.4f} | {np.median(ref_ax):.4f} deg   "
          f"bias {max(ref_b):.3f} | {np.median(ref_b):.3f} mg   (target 0.05 deg, 1 mg)")
    print(f"  multi-position, 12 orient.: axis direction {max(mp_ax):.4f} | {np.median(mp_ax):.4f} deg   "
          f"bias {max(mp_b):.3f} | {np.median(mp_b):.3f} mg   (target 0.1 deg, 2 mg)")
    print(f"  mounting, 2 poses 60 deg apart: {max(mount):.4f} | {np.median(mount):.4f} deg (target 0.5 deg)")
    print(f"  static joint angles, |mean error| per pose, worst DOF: before {np.mean(ang_before):.3f} mean / "
          f"{max(ang_before):.3f} max deg; after {np.mean(ang_after):.4f} mean / {max(ang_after):.4f} max deg "
          f"(target < 0.05)  [{len(ang_after)} poses]")
    d = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "imucal_ferraris"
    if not d.is_dir():
        print(f"real data: {d} absent, skipped")
        return 0
    for fname, kw, refcal in (
            ("annotated_session.csv", dict(rate_hz=204.8, units="counts", counts_per_g=2048.0),
             "annotated_session_reference_cal.json"),
            ("example_ferraris_session.csv", dict(rate_hz=102.4, units="m/s2"), None)):
        rec = read_sensor_csv(d / fname, columns=["acc_x", "acc_y", "acc_z"], **kw)
        res = calibrate_multi_position(rec)
        c = res.units["acc"]
        st = find_static_stretches(rec.f_g, rec.rate_hz)
        b, af = g_norm_spread(rec.f_g, st, None), g_norm_spread(rec.f_g, st, c)
        print(f"real {fname}: {c.method}, {len(st)} static stretches, {c.residuals['orientations']} orientations")
        print(f"  |g| sd over static poses: before {1e3 * b['sd_over_poses']:.3f} mg, after {1e3 * af['sd_over_poses']:.4f} mg; "
              f"sd over samples before {1e3 * b['sd_over_samples']:.3f}, after {1e3 * af['sd_over_samples']:.3f} mg")
        if refcal:
            rc = from_imucal(d / refcal, "acc", kw["counts_per_g"])
            rs = g_norm_spread(rec.f_g, st, rc)
            print(f"  imucal reference: sd over poses {1e3 * rs['sd_over_poses']:.4f} mg, over samples "
                  f"{1e3 * rs['sd_over_samples']:.3f} mg; bias ours {np.round(1e3 * c.bias_g, 2).tolist()} mg vs "
                  f"reference {np.round(1e3 * rc.bias_g, 2).tolist()} mg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
