"""``accmocap demo``: the whole pipeline on the arm swing of the seed's Fig. 12.

1. Four units with realistic errors (noise, bias, scale, misalignment, +-5 g 12-bit range, a few
   degrees of mounting rotation and millimetres of position error) are calibrated on a bench fixture
   (the ``link2dof`` joint, 12 static poses of known angles: the seed's robot procedure), then strapped
   on the arm and their mounting is calibrated from three static body poses.
2. The arm swings (shoulder 0-80 deg, elbow 5-175 deg); each applicable method captures it with the
   calibration, and the best method also without it.
3. The report: metrics.json (RMSE and maximum error per DOF), angles_<label>.csv, PNG plots, a 3-D
   stick figure, calibration.json and index.html.
"""

from __future__ import annotations

import html
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..calibrate import CalibrationSet, calibrate_mounting, calibrate_reference_poses, write_calibration
from ..capture.methods import METHODS, default_method
from ..capture.pipeline import CapturePipeline
from ..io.tables import write_angles_csv
from ..model.body import BodyModel
from ..model.load import load_model
from ..simulate.errors import REALISTIC
from ..simulate.motions import PiecewiseStaticMotion
from ..motions import make_motion
from ..simulate.simulator import simulate
from ..report.metrics import angle_errors
from ..report.plots import plot_angles, plot_stick_figures

__all__ = ["run_demo", "DEMO_ERRORS"]

DEMO_ERRORS = replace(REALISTIC, attach_deg=3.0, position_error_mm=3.0)
"""REALISTIC (5 mg noise, +-20 mg bias, +-2 % scale, +-1 deg misalignment, +-5 g 12-bit) plus
+-3 deg mounting rotation per axis and +-3 mm position error."""

BENCH_POSES_DEG = [[0, b] for b in (0, 90, 180, -90)] + [[a, b] for a in (-60, 60) for b in (45, 135, -135, -45)]
BODY_POSES_DEG = [[0, 0, 0], [60, 0, 0], [60, 30, 90]]   # arm hanging, arm forward, forward+abducted+elbow bent


def _bench_fixture(model: BodyModel) -> BodyModel:
    """The link2dof joint with every unit of ``model`` mounted on its link (exactly, by the fixture)."""
    fx = load_model("link2dof").to_dict()
    units = [{"name": u.name, "segment": "link", "position": [0.0, -0.1 * (i + 1), 0.0]}
             for i, u in enumerate(model.units)]
    return BodyModel.build("bench", fx["joints"], units, fx["gravity"])


def run_demo(out: Path, seed: int = 0, echo=print, duration_s: float = 10.0) -> dict:
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    model = load_model("arm")
    unit_errors = DEMO_ERRORS.draw(len(model.units), rng)
    # 1a. bench: intrinsics (K, b) from 12 fixture poses; the fixture holds the units exactly
    bench_units = [replace(e, attach_rpy_deg=np.zeros(3), position_error_m=np.zeros(3)) for e in unit_errors]
    fixture = _bench_fixture(model)
    bench = simulate(fixture, PiecewiseStaticMotion(np.radians(BENCH_POSES_DEG), 4.0), rate_hz=100.0,
                     errors=bench_units, seed=seed + 1)
    intr = calibrate_reference_poses(fixture, bench.recording, bench.truth, params="full").units
    # 1b. body: mounting (R_attach) from three static poses, intrinsics applied
    body = simulate(model, PiecewiseStaticMotion(np.radians(BODY_POSES_DEG), 4.0), rate_hz=100.0,
                    errors=unit_errors, seed=seed + 2)
    mount = calibrate_mounting(model, body.recording, body.truth, CalibrationSet(intr)).units
    cal = CalibrationSet({n: intr[n].merged(mount[n]) for n in model.unit_names})
    write_calibration(out / "calibration.json", cal.units, model="arm",
                      source={"demo": "bench reference poses (12) + body mounting poses (3)", "seed": seed})
    # 2. the arm swing
    sim = simulate(model, make_motion("arm-swing", model), duration_s=duration_s, rate_hz=100.0,
                   errors=unit_errors, seed=seed + 3)
    sim.write(out / "simulation")
    best = default_method(model)
    runs = [(best, best, cal)]
    for name in ("model", "dual", "gravity"):
        if name != best and name in METHODS and METHODS[name][2](model):
            runs.append((name, name, cal))
    runs.append((f"{best}-uncalibrated", best, None))
    estimates, metrics, coverage = {}, {}, {}
    for label, name, c in runs:
        res = CapturePipeline(model, method=name, calibration=c).run(sim.recording)
        estimates[label] = res.angles
        metrics[label] = angle_errors(res.angles, sim.truth)
        coverage[label] = _coverage(res.angles, sim.truth)
        write_angles_csv(out / f"angles_{label}.csv", res.angles)
    shown = {k: v for k, v in estimates.items() if not k.endswith("uncalibrated")}
    plot_angles(out / "angles.png", shown, sim.truth,
                title="arm swing (seed Fig. 12), calibrated units: estimate (+-1.96 sd) vs truth")
    est = estimates[best]
    plot_stick_figures(out / "stick.png", model, est.time_s, est.q_rad, sim.truth.q_rad, [0.05, 0.55, 1.05, 1.45],
                       others=_others(best, estimates), label=best)
    report = {"model": "arm", "motion": "arm-swing", "duration_s": duration_s, "rate_hz": 100.0, "seed": seed,
              "errors": "realistic: 5 mg noise, +-20 mg bias, +-2 % scale, +-1 deg misalignment, +-5 g 12-bit, "
                        "+-3 deg mounting, +-3 mm position",
              "calibration": "bench: 12 reference poses (full K, b); body: 3 static poses (mounting)",
              "default_method": best, "rmse_deg": metrics,
              "coverage_1.96sd": coverage}
    (out / "metrics.json").write_text(json.dumps(report, indent=2))
    _write_html(out / "index.html", report)
    labels = [r[0] for r in runs]
    echo(f"accmocap demo: arm swing, {len(sim.recording)} frames, realistic sensor errors (seed {seed}); "
         "units calibrated on a bench fixture and on the body")
    echo(f"{'DOF':12s}" + "".join(f"{lab:>22s}" for lab in labels) + "   RMSE / max [deg]")
    for dof in model.dof_names:
        row = f"{dof:12s}"
        for lab in labels:
            e = metrics[lab][dof]
            row += f"{e['rmse']:13.2f} /{e['max']:6.2f}" if e["rmse"] is not None else f"{'n/a':>22s}"
        echo(row)
    echo(f"{'inside sd':12s}" + "".join(f"{100 * coverage[lab]:21.0f}%" for lab in labels)
         + "   share of errors within +-1.96 sd (95 % if the sd is honest)")
    echo(f"report: {(out / 'index.html').resolve()}  ({time.perf_counter() - t0:.1f} s)")
    return report


def _others(best: str, estimates: dict) -> dict | None:
    """The stick figure's second estimate: gravity only beside a motion-aware default, else the most
    accurate motion-aware method that ran (model, then dual)."""
    if best != "gravity":
        return {"gravity only": estimates["gravity"].q_rad} if "gravity" in estimates else None
    for name in ("model", "dual"):
        if name in estimates:
            return {name: estimates[name].q_rad}
    return None


def _coverage(est, truth) -> float:
    """Share of the samples (all DOFs) whose error lies within +-1.96 reported sd (the trust
    benchmark's :func:`accmocap.experiments.trust.score`, pooled)."""
    from .trust import score
    inside = score(est.q_rad, est.sd_rad, None, truth.q_rad)["inside"]
    return float(np.nanmean(inside)) if np.isfinite(inside).any() else float("nan")


def _write_html(path: Path, report: dict) -> None:
    rows = []
    for m, per in report["rmse_deg"].items():
        for dof, e in per.items():
            rm = "n/a" if e["rmse"] is None else f"{e['rmse']:.3f}"
            mx = "n/a" if e["max"] is None else f"{e['max']:.3f}"
            cov = report.get("coverage_1.96sd", {}).get(m, float("nan"))
            cv = "n/a" if not np.isfinite(cov) else f"{100 * cov:.0f} %"
            rows.append(f"<tr><td>{html.escape(m)}</td><td>{html.escape(dof)}</td><td>{rm}</td><td>{mx}</td>"
                        f"<td>{cv}</td></tr>")
    path.write_text(f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>accmocap demo</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 10px;text-align:right}}</style></head><body>
<h1>accmocap demo: arm swing (seed Fig. 12)</h1>
<p>Model <b>arm</b> (2-DOF shoulder, 1-DOF elbow, two units per segment), motion <b>arm-swing</b>,
{report['duration_s']:g} s at {report['rate_hz']:g} Hz, sensor errors: {html.escape(report['errors'])}.
Calibration: {html.escape(report['calibration'])}.
Default method: <b>{html.escape(report['default_method'])}</b>. Angles in degrees; see
<code>docs/conventions.md</code>.</p>
<p>The default is the method whose sd covers its errors on real recordings (<code>docs/trust.md</code>);
in this fast swing the model-based filter and the dual-unit separation are more accurate, and their sd
covers less: the last column says how much.</p>
<table><tr><th>method</th><th>DOF</th><th>RMSE [deg]</th><th>max [deg]</th><th>inside +-1.96 sd (all DOFs)</th></tr>
{''.join(rows)}</table>
<h2>Joint angles</h2><img src="angles.png" alt="estimated and true joint angles" width="900">
<h2>Stick figure (estimate in colour, truth in grey)</h2><img src="stick.png" alt="3-D stick figure" width="900">
</body></html>
""")
