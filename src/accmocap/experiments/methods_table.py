"""``accmocap experiment methods``: joint-angle RMSE of every capture method on every motion.

Motions: the seed's arm swing (Fig. 12, ``arm`` preset) and pendulum (Fig. 8/10, ``pendulum``
preset), and real people's arm motion mapped onto the ``arm`` preset
(:data:`accmocap.humanmotion.HUMAN_MOTIONS`: CMU BVH takes and OpenSim inverse-kinematics
results).  Two sensor conditions:

* ``noise``: calibrated units, 5 mg white noise only;
* ``realistic``: 5 mg noise plus what remains after calibration -- bias up to +-2 mg, scale up
  to +-0.2 %, axis misalignment up to +-0.2 deg, mounting rotation up to +-0.5 deg, unit position
  error up to +-3 mm, 12-bit quantisation over +-8 g -- and soft-tissue wobble (a rotation of up
  to 0.5 deg at 3-6 Hz per unit, :mod:`accmocap.experiments.softtissue`).

The model-based estimator assumes 5 mg measurement noise under ``noise`` and 15 mg under
``realistic`` (:data:`METHOD_OPTIONS`; noise plus an allowance for the errors it cannot model).
A last case adds the running subject's pelvis translation (vertical accelerations up to 1.8 g) as
a moving root; there the model-based rows estimate the root acceleration under the centred prior
(``moving_root=True, root_prior="centred"``: a running body's acceleration averages out;
``docs/model-based.md``, "A moving root").
With ``gyro=True`` (``--gyro``) every unit also carries a gyroscope: white noise only (0.1 deg/s)
under ``noise``, a consumer MEMS gyroscope (:data:`accmocap.simulate.gyro.GYRO_REALISTIC`:
+-1 deg/s bias, +-1 % scale, ...) under ``realistic``; the methods that use gyroscopes (``model``,
``model-rts``, ``imu``, and ``imu-smooth``: the ``imu`` method's offline smoother) get them, the others
ignore them.
Methods are looked up in :data:`accmocap.capture.METHODS` at run time, so every registered method
that applies to a model is run (``gravity``, ``dual`` where present, ``model``), plus
``model-rts``: the model-based estimator offline (filter and Rauch-Tung-Striebel smoother,
:meth:`accmocap.estimate.ModelBasedMethod.smooth`).  A method that
fails on a case is reported in the table with its error, not dropped.
"""

from __future__ import annotations

import csv
import json
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..capture import METHODS, CapturePipeline
from ..errors import AccmocapError, MotionError
from ..model.load import load_model
from ..report.metrics import angle_errors
from ..simulate import ErrorModel
from ..simulate.gyro import GYRO_IDEAL, GYRO_REALISTIC
from ..motions import make_motion
from .softtissue import Wobble, simulate_with_wobble

__all__ = ["CONDITIONS", "METHOD_OPTIONS", "Case", "default_cases", "run_methods_table", "format_markdown"]

CONDITIONS = {
    "noise": (ErrorModel(noise_mg=5.0, bias_mg=0, scale_pct=0, misalign_deg=0, attach_deg=0, position_error_mm=0,
                         range_g=0, adc_bits=0, time_offset_ms=0), None),
    "realistic": (ErrorModel(noise_mg=5.0, bias_mg=2.0, scale_pct=0.2, misalign_deg=0.2, attach_deg=0.5,
                             position_error_mm=3.0, range_g=8.0, adc_bits=12, time_offset_ms=0),
                  Wobble(0.5, (3.0, 6.0))),
}

GYRO_CONDITIONS = {
    "noise": replace(GYRO_IDEAL, noise_dps=0.1),
    "realistic": GYRO_REALISTIC,
}
"""The gyroscope errors of each condition with ``gyro=True``."""

METHOD_OPTIONS = {
    # the model-based estimator is told the measurement noise it should assume: 5 mg for
    # calibrated units; 15 mg with residual calibration errors and wobble (white noise plus an
    # allowance for the model errors it does not know about)
    ("realistic", "model"): {"noise_cov_g2": "15mg"},
}


def _options(condition: str, method: str, model, moving_root: bool = False) -> dict:
    opts = dict(METHOD_OPTIONS.get((condition, method), {}))
    if moving_root and method == "model":
        opts.update(moving_root=True, root_prior="centred")     # a running body: it goes nowhere on average
    if opts.get("noise_cov_g2") == "15mg":
        opts["noise_cov_g2"] = {u: (0.015 ** 2) * np.eye(3) for u in model.unit_names}
    return opts


@dataclass(frozen=True)
class Case:
    """One motion on one model: ``label``, model preset, motion spec (make_motion or human_motion)."""

    label: str
    model: str
    motion: str
    human: bool = False
    side: str = "right"
    moving_root: bool = False      # the shoulder translates with the pelvis; model methods estimate it


def default_cases() -> list[Case]:
    from ..humanmotion import HUMAN_MOTIONS
    cases = [Case("arm-swing (seed Fig. 12)", "arm", "arm-swing"),
             Case("pendulum (seed Fig. 8)", "pendulum", "pendulum")]
    for name in HUMAN_MOTIONS:
        sides = ("right",) if name == "opensim:arm26" else ("right", "left")
        cases += [Case(f"{name} {side} arm", "arm", name, human=True, side=side) for side in sides]
    cases.append(Case("opensense:running right arm + pelvis translation (moving root)", "arm", "opensense:running",
                      human=True, moving_root=True))
    return cases


def _motion(case: Case, model, data_dir):
    if case.human:
        from ..humanmotion import human_motion
        return human_motion(case.motion, model, data_dir=data_dir, side=case.side, with_root=case.moving_root)
    return make_motion(case.motion, model)


def run_methods_table(duration_s: float | None = 10.0, rate_hz: float = 100.0, seed: int = 0,
                      data_dir=None, cases: list[Case] | None = None, conditions: list[str] | None = None,
                      methods: list[str] | None = None, echo=None, gyro: bool = False) -> list[dict]:
    """Rows ``{case, model, condition, method, frames, fps, rmse_deg: {dof: .}, max_deg: {dof: .},
    worst_rmse_deg, error}``.  ``duration_s`` caps each motion's length (None: full length);
    ``gyro``: every unit also carries a gyroscope (:data:`GYRO_CONDITIONS`)."""
    cases = default_cases() if cases is None else cases
    conditions = list(CONDITIONS) if conditions is None else conditions
    rows = []
    for ci, case in enumerate(cases):
        model = load_model(case.model)
        try:
            motion = _motion(case, model, data_dir)
        except (MotionError, AccmocapError) as exc:
            rows.append({"case": case.label, "model": case.model, "condition": "-", "method": "-", "frames": 0,
                         "fps": None, "rmse_deg": {}, "max_deg": {}, "worst_rmse_deg": None,
                         "error": f"motion unavailable: {exc}"})
            continue
        dur = motion.default_duration_s if duration_s is None else min(float(duration_s), motion.default_duration_s)
        for cond in conditions:
            em, wob = CONDITIONS[cond]
            sim = simulate_with_wobble(model, motion, dur, rate_hz, em, wob, seed=seed + 1000 * ci,
                                       gyro=GYRO_CONDITIONS[cond] if gyro else None)
            names = [m for m in METHODS if methods is None or m in methods]
            if "model" in METHODS and (methods is None or "model-rts" in methods):
                names.append("model-rts")
            if gyro and "imu" in METHODS and (methods is None or "imu-smooth" in methods):
                names.append("imu-smooth")
            for name in names:
                if name == "model-rts":
                    rows.append(_rts_row(case, model, cond, sim))
                    if echo:
                        echo(_line(rows[-1]))
                    continue
                smooth = name == "imu-smooth"      # the imu method's offline smoother (both directions)
                factory, _, applies, _ = METHODS["imu" if smooth else name]
                row = {"case": case.label, "model": case.model, "condition": cond, "method": name,
                       "frames": len(sim.recording), "fps": None, "rmse_deg": {}, "max_deg": {},
                       "worst_rmse_deg": None, "error": None}
                if not applies(model):
                    row["error"] = "does not apply to this model's units"
                    rows.append(row)
                    continue
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        pipe = (CapturePipeline(model, method="imu", smooth=True) if smooth else
                                CapturePipeline(model, method=name, **_options(cond, name, model, case.moving_root)))
                        t0 = time.perf_counter()
                        res = pipe.run(sim.recording)
                        row["fps"] = len(sim.recording) / (time.perf_counter() - t0)
                except Exception as exc:  # reported in the table, never dropped
                    row["error"] = f"{type(exc).__name__}: {exc}"
                    rows.append(row)
                    continue
                errs = angle_errors(res.angles, sim.truth)
                row["rmse_deg"] = {d: e["rmse"] for d, e in errs.items()}
                row["max_deg"] = {d: e["max"] for d, e in errs.items()}
                finite = [v for v in row["rmse_deg"].values() if v is not None]
                row["worst_rmse_deg"] = max(finite) if finite else None
                rows.append(row)
                if echo:
                    echo(_line(row))
    return rows


def _rts_row(case, model, cond, sim) -> dict:
    """The model-based estimator offline: filter plus RTS smoother (not a streaming method)."""
    from ..estimate import ModelBasedMethod
    from ..io.tables import AnglesTable
    row = {"case": case.label, "model": case.model, "condition": cond, "method": "model-rts",
           "frames": len(sim.recording), "fps": None, "rmse_deg": {}, "max_deg": {}, "worst_rmse_deg": None,
           "error": None}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            meth = ModelBasedMethod(model, **_options(cond, "model", model, case.moving_root))
            t0 = time.perf_counter()
            rec = sim.recording
            if rec.omega_radps is not None:
                out = meth.smooth(rec.time_s, rec.f_g, omega_radps=rec.omega_radps)
            else:
                out = meth.smooth(rec.time_s, rec.f_g)
            row["fps"] = len(sim.recording) / (time.perf_counter() - t0)
    except Exception as exc:  # reported in the table, never dropped
        row["error"] = f"{type(exc).__name__}: {exc}"
        return row
    errs = angle_errors(AnglesTable(sim.recording.time_s, out.q_rad, model.dof_names, out.sd_rad), sim.truth)
    row["rmse_deg"] = {d: e["rmse"] for d, e in errs.items()}
    row["max_deg"] = {d: e["max"] for d, e in errs.items()}
    finite = [v for v in row["rmse_deg"].values() if v is not None]
    row["worst_rmse_deg"] = max(finite) if finite else None
    return row


def _fmt(v, nd=2):
    return "n/a" if v is None else f"{v:.{nd}f}"


def _line(row) -> str:
    per = ", ".join(f"{d} {_fmt(v)}" for d, v in row["rmse_deg"].items())
    worst = _fmt(row["worst_rmse_deg"])
    return f"{row['case']:32s} {row['condition']:9s} {row['method']:9s} worst {worst:>6s} deg  ({per})"


def format_markdown(rows: list[dict]) -> str:
    out = ["| motion | errors | method | worst RMSE (deg) | RMSE per DOF (deg) | max error per DOF (deg) | frames/s |",
           "|---|---|---|---:|---|---|---:|"]
    for r in rows:
        if r["error"]:
            out.append(f"| {r['case']} | {r['condition']} | {r['method']} | - | {r['error']} | | |")
            continue
        per = ", ".join(f"{d} {_fmt(v)}" for d, v in r["rmse_deg"].items())
        mx = ", ".join(f"{d} {_fmt(v, 1)}" for d, v in r["max_deg"].items())
        out.append(f"| {r['case']} | {r['condition']} | {r['method']} | {_fmt(r['worst_rmse_deg'])} | {per} | {mx} | "
                   f"{_fmt(r['fps'], 0)} |")
    return "\n".join(out) + "\n"


def write_outputs(rows: list[dict], out_dir: Path, meta: dict) -> dict[str, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out / "methods.csv", "json": out / "methods.json", "markdown": out / "methods.md"}
    with open(paths["csv"], "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["case", "model", "condition", "method", "dof", "rmse_deg", "max_deg", "frames", "fps", "error"])
        for r in rows:
            if r["error"] or not r["rmse_deg"]:
                w.writerow([r["case"], r["model"], r["condition"], r["method"], "", "", "", r["frames"],
                            "", r["error"] or ""])
                continue
            for d, v in r["rmse_deg"].items():
                w.writerow([r["case"], r["model"], r["condition"], r["method"], d, "" if v is None else f"{v:.4f}",
                            "" if r["max_deg"][d] is None else f"{r['max_deg'][d]:.4f}", r["frames"],
                            "" if r["fps"] is None else f"{r['fps']:.0f}", ""])
    paths["json"].write_text(json.dumps({"format": "accmocap-methods-table", "version": 1, **meta, "rows": rows},
                                        indent=2))
    conds = "; ".join(f"**{k}**: " + ", ".join(f"{f}={getattr(em, f)}" for f in
                                               ("noise_mg", "bias_mg", "scale_pct", "misalign_deg", "attach_deg",
                                                "position_error_mm", "range_g", "adc_bits"))
                      + (f", wobble {wb.amplitude_deg} deg at {wb.freq_hz[0]}-{wb.freq_hz[1]} Hz" if wb else "")
                      for k, (em, wb) in CONDITIONS.items())
    head = (f"# Joint-angle RMSE per capture method\n\n{conds}.  Rate {meta['rate_hz']} Hz, "
            f"duration cap {meta['duration_s']} s, seed {meta['seed']}.\n\n")
    paths["markdown"].write_text(head + format_markdown(rows))
    return paths
