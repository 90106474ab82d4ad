"""Accelerometer-only geometry (``calibrate --geometry`` without gyroscope columns) on a model other than
the arm preset (not a test): the ``chain3`` model of ``tests/test_geometry.py`` (2-DOF hip, 2-DOF knee,
hinge ankle, one unit per segment), 60 s of motion ``swing`` at 100 Hz, 5 mg noise, every unit position
and joint origin started up to 3 cm off (uniform, per seed).

    PYTHONPATH=src python benchmarks/geometry_accel_models.py                 # seeds 1-3, refined
    PYTHONPATH=src python benchmarks/geometry_accel_models.py --no-refine     # the fixed point alone

Prints, per seed, the refusal or each unit's and joint's error against the simulator's true geometry
(mm; across a hinge's axis only) beside its standard error.  ``docs/calibration.md``, "Without
gyroscopes", gives the figures.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from accmocap import BodyModel, ErrorModel, make_motion, simulate  # noqa: E402
from accmocap.calibrate.geometry import calibrate_geometry  # noqa: E402
from accmocap.errors import CalibrationError  # noqa: E402
from test_geometry import CHAIN  # noqa: E402

ACC = ErrorModel(bias_mg=0.0, scale_pct=0.0, misalign_deg=0.0)


def wrong(model: BodyModel, rng) -> BodyModel:
    """The user's model: every unit position and non-root joint origin moved by up to 3 cm per axis."""
    d = model.to_dict()
    for j in d["joints"][1:]:
        j["origin"] = (np.asarray(j["origin"]) + rng.uniform(-0.03, 0.03, 3)).tolist()
    for u in d["units"]:
        u["position"] = (np.asarray(u["position"]) + rng.uniform(-0.03, 0.03, 3)).tolist()
    return BodyModel.build(model.name + "_wrong", d["joints"], d["units"], d["gravity"])


def observable(err, joint):
    """Across a hinge's axis only (a hinge's centre can sit anywhere on its axis)."""
    if joint.ndof == 1:
        a = joint.axis_vectors[0]
        err = err - (err @ a) * a
    return err


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of motion (default 60)")
    ap.add_argument("--no-refine", action="store_true", help="the fixed-point stage alone (refine=False)")
    a = ap.parse_args()
    model = CHAIN
    for seed in [int(s) for s in a.seeds.split(",")]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sim = simulate(model, make_motion("swing", model), duration_s=a.duration, rate_hz=100.0, seed=seed,
                           errors=ACC)
        t0 = time.time()
        try:
            res = calibrate_geometry(wrong(model, np.random.default_rng(seed)), sim.recording,
                                     accel_options={"refine": not a.no_refine})
        except CalibrationError as e:
            print(f"seed {seed}, {a.duration:g} s: refused ({time.time() - t0:.0f} s): {e}", flush=True)
            continue
        ref = res.report.get("refinement")
        print(f"seed {seed}, {a.duration:g} s: {res.report['iterations']} fixed-point iterations"
              + (f", refinement steps {np.round(np.array(ref['steps_m']) * 1e3, 2)} mm, {ref['evaluations']} "
                 f"filter runs, innovation variance {ref['innovation_variance']:.3f}, started from {ref.get('start', 'fixed point')} "
                 f"(-2 log L: model {ref['start_neg2_loglik']['model']:.7g}, fixed point "
                 f"{ref['start_neg2_loglik']['fixed point']:.7g}), tempering "
                 + (", ".join(f"x{st['noise_scale']:.3g} -> {st['variance_after']:.3g}" for st in ref["tempering"])
                    or "none") if ref else "") + f" ({time.time() - t0:.0f} s)", flush=True)
        for u in model.units:
            err = observable(res.units[u.name].position_m - u.position_m, model.joint_of_segment(u.segment))
            se = np.asarray(res.units[u.name].std_errors["position_m"])
            print(f"  unit {u.name:6s} error {np.round(err * 1e3, 2)} mm, sd {np.round(se * 1e3, 2)} mm")
        for j in model.joints[1:]:
            r = res.report["joints"][j.name]
            err = observable(np.asarray(r["origin_m"]) - j.origin_m, j)
            print(f"  joint {j.name:5s} error {np.round(err * 1e3, 2)} mm, sd "
                  f"{np.round(np.asarray(r['origin_sd_m']) * 1e3, 2)} mm")


if __name__ == "__main__":
    main()
