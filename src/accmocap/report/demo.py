"""``accmocap demo``: the arm swing of the seed's Fig. 12, simulated with realistic errors, captured,
and reported (metrics.json, PNG plots, a 3-D stick figure, index.html)."""

from __future__ import annotations

import html
import json
import time
from pathlib import Path

import numpy as np

from ..capture.methods import default_method
from ..capture.pipeline import CapturePipeline
from ..io.tables import write_angles_csv
from ..model.load import load_model
from ..simulate.errors import REALISTIC
from ..simulate.motions import make_motion
from ..simulate.simulator import simulate
from .metrics import angle_errors
from .plots import plot_angles, plot_stick_figures

__all__ = ["run_demo"]


def run_demo(out: Path, seed: int = 0, echo=print, duration_s: float = 10.0) -> dict:
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model = load_model("arm")
    motion = make_motion("arm-swing", model)
    sim = simulate(model, motion, duration_s=duration_s, rate_hz=100.0, errors=REALISTIC, seed=seed)
    sim.write(out / "simulation")
    best = default_method(model)
    methods = [best] + (["gravity"] if best != "gravity" else [])
    estimates, metrics = {}, {}
    for name in methods:
        pipe = CapturePipeline(model, method=name)
        res = pipe.run(sim.recording)
        estimates[name] = res.angles
        metrics[name] = angle_errors(res.angles, sim.truth)
        write_angles_csv(out / f"angles_{name}.csv", res.angles)
    plot_angles(out / "angles.png", estimates, sim.truth, title="arm swing (seed Fig. 12): estimate vs truth")
    est = estimates[best]
    plot_stick_figures(out / "stick.png", model, est.time_s, est.q_rad, sim.truth.q_rad, [0.5, 1.5, 2.5, 3.5])
    report = {"model": "arm", "motion": "arm-swing", "duration_s": duration_s, "rate_hz": 100.0, "seed": seed,
              "errors": "realistic (5 mg noise, +-20 mg bias, +-2 % scale, +-1 deg misalignment, +-5 g 12-bit)",
              "default_method": best, "rmse_deg": metrics}
    (out / "metrics.json").write_text(json.dumps(report, indent=2))
    _write_html(out / "index.html", report)
    echo(f"accmocap demo: arm swing, {len(sim.recording)} frames, realistic sensor errors (seed {seed})")
    echo(f"{'DOF':12s}" + "".join(f"{m + ' RMSE':>16s}{'max':>8s}" for m in methods) + "   [deg]")
    for dof in model.dof_names:
        row = f"{dof:12s}"
        for m in methods:
            e = metrics[m][dof]
            row += f"{e['rmse']:16.2f}{e['max']:8.2f}" if e["rmse"] is not None else f"{'n/a':>16s}{'':8s}"
        echo(row)
    echo(f"report: {(out / 'index.html').resolve()}  ({time.perf_counter() - t0:.1f} s)")
    return report


def _write_html(path: Path, report: dict) -> None:
    rows = []
    for m, per in report["rmse_deg"].items():
        for dof, e in per.items():
            rm = "n/a" if e["rmse"] is None else f"{e['rmse']:.3f}"
            mx = "n/a" if e["max"] is None else f"{e['max']:.3f}"
            rows.append(f"<tr><td>{html.escape(m)}</td><td>{html.escape(dof)}</td><td>{rm}</td><td>{mx}</td></tr>")
    path.write_text(f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>accmocap demo</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 10px;text-align:right}}</style></head><body>
<h1>accmocap demo: arm swing (seed Fig. 12)</h1>
<p>Model <b>arm</b> (2-DOF shoulder, 1-DOF elbow, two units per segment), motion <b>arm-swing</b>,
{report['duration_s']:g} s at {report['rate_hz']:g} Hz, sensor errors: {html.escape(report['errors'])}.
Default method: <b>{html.escape(report['default_method'])}</b>. Angles in degrees; see
<code>docs/conventions.md</code>.</p>
<table><tr><th>method</th><th>DOF</th><th>RMSE [deg]</th><th>max [deg]</th></tr>
{''.join(rows)}</table>
<h2>Joint angles</h2><img src="angles.png" alt="estimated and true joint angles" width="900">
<h2>Stick figure (estimate in colour, truth in grey)</h2><img src="stick.png" alt="3-D stick figure" width="900">
</body></html>
""")
