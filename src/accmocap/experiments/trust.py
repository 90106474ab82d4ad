"""``accmocap experiment trust``: can the default method be trusted?  A randomised family of
simulated chains with realistic faults, and the real jointed recordings of ``../shared/data``.

Family (:func:`make_case`, reproducible from ``(seed, index)``): bodies of 1-4 segments, joints of
1-3 DOF (at most :data:`MAX_DOF` in all, so that the model-based method applies and a case runs in
about a second), 1-3 units per segment placed off the segment's line (up to 3 cm) and rotated (up
to 180 deg about a random axis in a third of the units).  Motion classes (:data:`CLASSES`, cycled
over the cases): ``static-jumps`` (poses held 1.5-3 s, instant jumps), ``slow`` (0.05-0.3 Hz),
``fast`` (0.5-2 Hz) and ``singular`` (the first DOF of every joint swept through +-90 deg, the
singular pose of a 2-DOF joint under gravity).  Faults: 1-10 mg white noise, residual calibration
errors (bias +-5 mg, scale +-0.5 %, misalignment +-0.3 deg), mounting error (+-2 deg), position error
(+-5 mm), a time offset between units (+-2 ms), and in a random half each: soft-tissue wobble (5-20
mg), timing jitter (0.2-1 ms), sample-and-hold (every 2-4 rows), 1-3 single-sample spikes (2-8 g),
1-3 drop-outs (1-10 samples) (``accmocap.simulate.faults``).

Scores per case and method (all samples; angles compared on the circle): per-DOF RMSE (deg) over
the DOFs every method reports (finite in at least half the samples: a DOF gravity cannot see is
left out for all), its worst DOF, the coverage of +-1.96 sd (share of finite errors inside), and
the samples flagged ``reset`` (when the method sets that flag).  The "default" is ``auto``.

Verdicts (issue 11): every case, default worst-DOF RMSE <= 1.25 x best closed-form + 0.1 deg;
pooled coverage 93-97 % per class and no case under 85 %; real recordings: every hinge DOF RMSE of
the default <= gravity's with >= 85 % coverage.
"""

from __future__ import annotations

import csv
import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..angles import solve as _solve
from ..capture.methods import METHODS, default_method
from ..capture.pipeline import CapturePipeline
from ..io.tables import Recording
from ..model.body import BodyModel
from ..simulate import faults
from ..simulate.errors import ErrorModel
from ..simulate.motions import PiecewiseStaticMotion, SinusoidMotion
from ..simulate.simulator import simulate

__all__ = ["CLASSES", "MAX_DOF", "TrustCase", "make_case", "run_case", "run_trust", "class_table",
           "real_table", "verdicts", "CLOSED_FORM"]

CLASSES = ("static-jumps", "slow", "fast", "singular")
MAX_DOF = 8
LIMIT_DEG = 95.0
CLOSED_FORM = ("gravity", "dual", "rigid")
FLAG_RESET = getattr(_solve, "FLAG_RESET", None)
"""The ``reset`` joint flag, where the model-based method sets one (``None``: not defined yet)."""


@dataclass
class TrustCase:
    index: int
    cls: str
    model: BodyModel
    recording: Recording
    truth_q_rad: np.ndarray
    info: dict


def _axes(rng, root: bool) -> str:
    n = int(rng.integers(1, 4))
    letters = ""
    while len(letters) < n:
        c = "xyz"[rng.integers(3)]
        if c in letters:       # distinct axes: a repeated one ("xzx") is degenerate at zero middle angle
            continue
        if root and not letters and c == "y":      # a vertical first root axis is unobservable
            continue
        letters += c
    return letters


def _random_rotation(rng, max_deg: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    v = rng.standard_normal(3)
    v /= np.linalg.norm(v)
    return Rotation.from_rotvec(v * np.radians(rng.uniform(0, max_deg))).as_matrix()


def make_case(seed: int, index: int, duration_s: float = 10.0, rate_hz: float = 100.0) -> TrustCase:
    """Case ``index`` of the family of ``seed`` (deterministic)."""
    rng = np.random.default_rng([int(seed), int(index)])
    cls = CLASSES[index % len(CLASSES)]
    n_seg = int(rng.integers(1, 5))
    joints, units, dof = [], [], 0
    parent, length = "world", 0.0
    for s in range(n_seg):
        axes = _axes(rng, root=(s == 0))
        if dof + len(axes) > MAX_DOF:
            break
        dof += len(axes)
        seg = f"s{s + 1}"
        # every DOF limited to +-95 deg: the motions stay within +-90, and the limits pick the branch of
        # a multi-DOF joint that gravity alone cannot tell from its twin (docs/conventions.md)
        joints.append({"name": f"j{s + 1}", "parent": parent, "segment": seg, "axes": axes,
                       "origin": [0.0, -length, 0.0], "limits": [[-LIMIT_DEG, LIMIT_DEG]] * len(axes)})
        length = float(rng.uniform(0.2, 0.4))
        for u in range(int(rng.integers(1, 4))):
            off = rng.uniform(-0.03, 0.03, 3)
            pos = [off[0], -rng.uniform(0.05, length), off[2]]
            R = _random_rotation(rng, 180.0) if rng.random() < 1 / 3 else np.eye(3)
            units.append({"name": f"{seg}u{u + 1}", "segment": seg, "position": pos, "rotation": R.tolist()})
        parent = seg
    model = BodyModel.build(f"trust{index}", joints, units, source="accmocap.experiments.trust")
    d = model.ndof
    first = np.array([j.dof_offset for j in model.joints])
    # a 3-DOF joint's DOF that one reference vector cannot fix (held at zero by the closed-form methods,
    # docs/conventions.md: the first if its axis is vertical, else the last) does not move here, so
    # every method's other angles describe the same rotation as the truth's
    still = np.zeros(d, bool)
    for j in model.joints:
        if j.ndof == 3:
            still[j.dof_offset + (0 if j.axes[0] == "y" else 2)] = True
    if cls == "static-jumps":
        hold = float(rng.uniform(1.5, 3.0))
        poses = np.radians(rng.uniform(-60, 60, (int(np.ceil(duration_s / hold)) + 1, d)))
        poses[:, still] = 0.0
        motion = PiecewiseStaticMotion(poses, hold)
    else:
        if cls == "slow":
            amp, freq, mean = rng.uniform(10, 40, d), rng.uniform(0.05, 0.3, d), rng.uniform(-20, 20, d)
        elif cls == "fast":
            amp, freq, mean = rng.uniform(20, 60, d), rng.uniform(0.5, 2.0, d), rng.uniform(-20, 20, d)
        else:   # singular: the first DOF of each joint reaches 80-90 deg (a 2-DOF joint's singular pose)
            amp, freq, mean = rng.uniform(10, 30, d), rng.uniform(0.1, 0.5, d), rng.uniform(-20, 20, d)
            sign = rng.choice([-1.0, 1.0], len(first))
            mean[first] = sign * rng.uniform(50, 60, len(first))
            amp[first] = rng.uniform(30, 35, len(first))
        amp = np.minimum(amp, 90.0 - np.abs(mean))     # within +-90 deg
        amp[still], mean[still] = 0.0, 0.0
        motion = SinusoidMotion(np.radians(mean), np.radians(amp), freq, rng.uniform(0, 2 * np.pi, d),
                                default_duration_s=duration_s)
    noise_mg = float(rng.uniform(1, 10))
    em = ErrorModel(noise_mg=noise_mg, bias_mg=5.0, scale_pct=0.5, misalign_deg=0.3, attach_deg=2.0,
                    position_error_mm=5.0, range_g=16.0, adc_bits=0, time_offset_ms=2.0)
    sim = simulate(model, motion, duration_s=duration_s, rate_hz=rate_hz, errors=em,
                   seed=int(rng.integers(2 ** 31)))
    f, t = sim.recording.f_g, sim.recording.time_s
    info = {"index": index, "class": cls, "segments": len(model.joints), "dof": d, "units": len(model.units),
            "axes": "-".join(j.axes for j in model.joints), "noise_mg": noise_mg, "faults": []}
    if rng.random() < 0.5:
        a = float(rng.uniform(5, 20))
        f = faults.soft_tissue_wobble(f, rate_hz, a, rng)
        info["faults"].append(f"wobble {a:.0f} mg")
    if rng.random() < 0.5:
        j = float(rng.uniform(0.2, 1.0))
        f = faults.timing_jitter(t, f, j, rng)
        info["faults"].append(f"jitter {j:.1f} ms")
    if rng.random() < 0.5:
        h = int(rng.integers(2, 5))
        f = faults.sample_and_hold(f, h)
        info["faults"].append(f"hold {h}")
    if rng.random() < 0.5:
        c, size = int(rng.integers(1, 4)), float(rng.uniform(2, 8))
        f, _ = faults.spikes(f, c, size, rng)
        info["faults"].append(f"{c} spikes {size:.0f} g")
    if rng.random() < 0.5:
        c = int(rng.integers(1, 4))
        f, _ = faults.dropouts(f, c, 10, rng)
        info["faults"].append(f"{c} dropouts")
    return TrustCase(index, cls, model, Recording(t, f, model.unit_names), sim.truth.q_rad, info)


def methods_for(model: BodyModel) -> list[str]:
    """``auto`` (the default) and every registered method that applies to the model."""
    # the family's recordings are accelerometer-only: methods that need gyroscopes (imu) are left out
    return ["auto"] + [n for n, (f, _, applies, _) in METHODS.items()
                       if applies(model) and not getattr(f, "needs_gyro", False)]


def score(q_rad, sd_rad, flags, truth_q_rad) -> dict:
    """Per-DOF arrays of one method's run: ``err_deg`` (N, D) wrapped errors (NaN where not
    estimated), ``inside`` (N, D) |err| <= 1.96 sd (NaN where no sd), ``resets`` count."""
    err = np.degrees(np.angle(np.exp(1j * (q_rad - truth_q_rad))))
    with np.errstate(invalid="ignore"):
        inside = np.where(np.isfinite(err) & np.isfinite(sd_rad if sd_rad is not None else np.nan),
                          (np.abs(err) <= 1.96 * np.degrees(sd_rad if sd_rad is not None else np.nan)), np.nan)
    resets = 0
    if FLAG_RESET is not None and flags is not None:
        resets = int(((flags & FLAG_RESET) > 0).any(axis=1).sum())
    return {"err_deg": err, "inside": inside, "resets": resets}


def _summarise(scores: dict, dof_names: list[str]) -> tuple[list[int], dict]:
    """Common DOFs (finite in >= half the samples for every method) and per-method numbers."""
    n = next(iter(scores.values()))["err_deg"].shape[0]
    common = [k for k in range(len(dof_names))
              if all(np.isfinite(s["err_deg"][:, k]).sum() >= n / 2 for s in scores.values())]
    out = {}
    for m, s in scores.items():
        e = s["err_deg"][:, common]
        rmse = [float(np.sqrt(np.nanmean(e[:, i] ** 2))) for i in range(e.shape[1])]
        ins = s["inside"][:, common]
        out[m] = {"rmse_deg": dict(zip([dof_names[k] for k in common], rmse)),
                  "worst_rmse_deg": max(rmse) if rmse else float("nan"),
                  "coverage": float(np.nanmean(ins)) if np.isfinite(ins).any() else float("nan"),
                  "coverage_n": int(np.isfinite(ins).sum()), "coverage_in": int(np.nansum(ins)),
                  "resets": s["resets"]}
    return common, out


def run_case(case: TrustCase) -> dict:
    """Every method on one case: the case's info and per-method numbers (see :func:`score`)."""
    scores = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        errors = {}
        for m in methods_for(case.model):
            try:
                res = CapturePipeline(case.model, method=m).run(case.recording)
            except Exception as exc:   # a method that crashes is a result here (counted, never hidden)
                errors[m] = f"{type(exc).__name__}: {exc}"
                continue
            flags = np.stack([res.angles.extra[f"{j.name}_flags"] for j in case.model.joints], 1)
            scores[m] = score(res.angles.q_rad, res.angles.sd_rad, flags, case.truth_q_rad)
    common, per = _summarise(scores, case.model.dof_names)
    for m, msg in errors.items():
        per[m] = {"rmse_deg": {}, "worst_rmse_deg": float("inf"), "coverage": 0.0, "coverage_n": 0,
                  "coverage_in": 0, "resets": 0, "error": msg}
    auto = default_method(case.model)
    return dict(case.info, default=auto, common_dofs=[case.model.dof_names[k] for k in common], methods=per)


def _case_worker(args):
    seed, index, duration, rate = args
    return run_case(make_case(seed, index, duration, rate))


def run_family(n_cases: int, seed: int, duration_s: float = 10.0, rate_hz: float = 100.0, workers: int = 1,
               progress=None) -> list[dict]:
    jobs = [(seed, i, duration_s, rate_hz) for i in range(n_cases)]
    if workers <= 1:
        out = []
        for j in jobs:
            out.append(_case_worker(j))
            if progress:
                progress()
        return out
    import multiprocessing as mp
    with mp.get_context("fork").Pool(workers) as pool:
        out = []
        for r in pool.imap(_case_worker, jobs):
            out.append(r)
            if progress:
                progress()
    return out


def _closed_best(r: dict) -> tuple[str, float]:
    c = [(v["worst_rmse_deg"], m) for m, v in r["methods"].items() if m in CLOSED_FORM and np.isfinite(v["worst_rmse_deg"])]
    if not c:
        return "", float("nan")
    w, m = min(c)
    return m, w


def class_table(results: list[dict]) -> list[dict]:
    """Per class and method: median and max worst-DOF RMSE, pooled coverage (samples inside / samples
    with an sd), the smallest case coverage, resets, and cases where the default met the accuracy rule."""
    rows = []
    for cls in CLASSES + ("all",):
        rs = [r for r in results if cls == "all" or r["class"] == cls]
        if not rs:
            continue
        names = sorted({m for r in rs for m in r["methods"]}, key=lambda m: (m != "auto", m))
        for m in names:
            v = [r["methods"][m] for r in rs if m in r["methods"]]
            w = np.array([x["worst_rmse_deg"] for x in v])
            n_in = sum(x["coverage_in"] for x in v)
            n_all = sum(x["coverage_n"] for x in v)
            cov_case = [x["coverage"] for x in v if np.isfinite(x["coverage"])]
            row = {"class": cls, "method": m, "cases": len(v),
                   "median_worst_rmse_deg": float(np.nanmedian(w)) if len(w) else float("nan"),
                   "max_worst_rmse_deg": float(np.nanmax(w)) if np.isfinite(w).any() else float("nan"),
                   "pooled_coverage": n_in / n_all if n_all else float("nan"),
                   "min_case_coverage": min(cov_case) if cov_case else float("nan"),
                   "resets": int(sum(x["resets"] for x in v))}
            if m == "auto":
                ok = [_accuracy_ok(r) for r in rs]
                row["accuracy_rule_met"] = f"{sum(ok)}/{len(ok)}"
            rows.append(row)
    return rows


def _accuracy_ok(r: dict) -> bool:
    _, best = _closed_best(r)
    d = r["methods"]["auto"]["worst_rmse_deg"]
    if not np.isfinite(best):
        return bool(np.isfinite(d))
    return bool(d <= 1.25 * best + 0.1)


def verdicts(results: list[dict], real_rows: list[dict] | None = None) -> list[tuple[str, bool, str]]:
    """(what, met, measured) for each done-when rule of issue 11 that this benchmark measures."""
    out = []
    ok = [_accuracy_ok(r) for r in results]
    bad = [r["index"] for r, o in zip(results, ok) if not o]
    out.append(("family: default worst-DOF RMSE <= 1.25 x best closed-form + 0.1 deg in every case",
                all(ok), f"{sum(ok)}/{len(ok)} cases; failing: {bad[:12]}{' ...' if len(bad) > 12 else ''}"))
    tab = [r for r in class_table(results) if r["method"] == "auto" and r["class"] != "all"]
    for row in tab:
        c = row["pooled_coverage"]
        out.append((f"family {row['class']}: pooled coverage of +-1.96 sd in 93-97 %",
                    bool(0.93 <= c <= 0.97), f"{100 * c:.1f} %"))
    cov = [(r["methods"]["auto"]["coverage"], r["index"]) for r in results]
    low = [i for c, i in cov if not (c >= 0.85)]
    out.append(("family: no case below 85 % coverage", not low,
                f"{len(low)} cases below; lowest {100 * min(c for c, _ in cov):.1f} %"))
    if real_rows is not None:
        for rec in sorted({r["recording"] for r in real_rows}):
            rr = [r for r in real_rows if r["recording"] == rec and r["hinge"]] \
                or [r for r in real_rows if r["recording"] == rec]      # BROAD: no hinge, its tilt DOFs
            good = all(r["auto_rmse_deg"] <= r["gravity_rmse_deg"] and r["auto_coverage"] >= 0.85 for r in rr)
            txt = "; ".join(f"{r['dof']}: {r['auto_rmse_deg']:.2f} vs {r['gravity_rmse_deg']:.2f} deg, "
                            f"{100 * r['auto_coverage']:.0f} %" for r in rr)
            what = "hinge" if any(r["hinge"] for r in rr) else "scored (tilt)"
            out.append((f"real {rec}: every {what} DOF RMSE <= gravity's with >= 85 % coverage", good, txt))
    return out


# --------------------------------------------------------------------------- real recordings
def _raw_model(model: BodyModel) -> BodyModel:
    """The model with only the first unit of each segment: the raw accelerometer of one unit taken as
    gravity (the 'raw accelerometer' baseline)."""
    seen, units = set(), []
    for u in model.units:
        if u.segment not in seen:
            seen.add(u.segment)
            units.append(u)
    return model.replace_units([{"name": u.name, "segment": u.segment, "position": u.position_m.tolist(),
                                 "rotation": u.R_segment_unit.tolist()} for u in units]), [u.index for u in units]


def real_table(root=None, names=None, method_options: dict | None = None, progress=None) -> list[dict]:
    """Per real recording and scored DOF: RMSE (deg) and coverage on the scored part (after the fit)
    of the default, gravity and the raw accelerometer; NaN truth samples left out and counted."""
    from .realchains import REAL_CHAINS, load_real_chain
    rows = []
    for name in names or REAL_CHAINS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            c = load_real_chain(name, root)
            runs = {}
            for label, m in (("auto", "auto"), ("gravity", "gravity")):
                opts = dict(method_options or {}) if label == "auto" else {}
                res = CapturePipeline(c.model, method=m, **opts).run(c.recording)
                runs[label] = (res.angles.q_rad, res.angles.sd_rad, default_method(c.model) if m == "auto" else m)
            rm, idx = _raw_model(c.model)
            rec = Recording(c.recording.time_s, c.recording.f_g[:, idx], rm.unit_names)
            res = CapturePipeline(rm, method="gravity").run(rec)
            runs["raw"] = (res.angles.q_rad, res.angles.sd_rad, "gravity, one unit per segment")
        mask = c.score_mask
        for d in c.scored_dofs:
            k = c.model.dof_names.index(d)
            tr = c.truth.q_rad[:, k]
            row = {"recording": name, "dof": d, "hinge": d in c.hinge_dofs, "default_method": runs["auto"][2],
                   "scored_samples": int((mask & np.isfinite(tr)).sum()),
                   "no_truth_samples": int((mask & ~np.isfinite(tr)).sum())}
            for label, (q, sd, _) in runs.items():
                e = np.degrees(np.angle(np.exp(1j * (q[:, k] - tr))))
                ok = mask & np.isfinite(e)
                row[f"{label}_rmse_deg"] = float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else float("nan")
                with np.errstate(invalid="ignore"):
                    okc = ok & np.isfinite(sd[:, k]) if sd is not None else ok & False
                row[f"{label}_coverage"] = float(np.mean(np.abs(e[okc]) <= 1.96 * np.degrees(sd[okc, k]))) \
                    if okc.any() else float("nan")
                row[f"{label}_not_estimated"] = int((mask & np.isfinite(tr) & ~np.isfinite(e)).sum())
            rows.append(row)
        if progress:
            progress(name)
    return rows


# --------------------------------------------------------------------------- the command
def _fmt_table(rows: list[dict], cols: list[str]) -> str:
    def f(v):
        if isinstance(v, float):
            return "nan" if not np.isfinite(v) else (f"{100 * v:.1f} %" if 0 <= v <= 1.0 and False else f"{v:.3g}")
        return str(v)
    lines = ["| " + " | ".join(cols) + " |", "| " + " | ".join("---" for _ in cols) + " |"]
    lines += ["| " + " | ".join(f(r.get(c, "")) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def run_trust(out_dir: Path | None, cases: int = 300, seed: int = 0, duration_s: float = 10.0,
              rate_hz: float = 100.0, workers: int = 1, real: bool = True, data_root=None,
              echo=print, progress=None) -> dict:
    results = run_family(cases, seed, duration_s, rate_hz, workers, progress)
    table = class_table(results)
    echo(f"trust family: {len(results)} cases, seed {seed}, {duration_s:g} s at {rate_hz:g} Hz "
         f"(worst-DOF RMSE in deg over the DOFs every method reports; coverage of +-1.96 sd)")
    echo(_fmt_table(table, ["class", "method", "cases", "median_worst_rmse_deg", "max_worst_rmse_deg",
                            "pooled_coverage", "min_case_coverage", "resets", "accuracy_rule_met"]))
    real_rows = None
    if real:
        try:
            real_rows = real_table(data_root)
        except Exception as exc:        # the real data are absent on a user's machine: say so, go on
            from ..errors import AccmocapError
            if not isinstance(exc, AccmocapError):
                raise
            echo(f"real recordings skipped: {exc}")
            real_rows = None
        if real_rows is not None:
            echo("real recordings (scored after the fitting part; RMSE deg, coverage of +-1.96 sd):")
            echo(_fmt_table(real_rows, ["recording", "dof", "hinge", "default_method", "auto_rmse_deg",
                                        "auto_coverage", "gravity_rmse_deg", "gravity_coverage",
                                        "raw_rmse_deg", "scored_samples", "no_truth_samples"]))
    v = verdicts(results, real_rows)
    echo("verdicts (issue 11, done when):")
    for what, met, measured in v:
        echo(f"  [{'MET' if met else 'NOT MET'}] {what}: {measured}")
    out = {"cases": results, "table": table, "real": real_rows,
           "verdicts": [{"rule": w, "met": m, "measured": s} for w, m, s in v],
           "options": {"cases": cases, "seed": seed, "duration_s": duration_s, "rate_hz": rate_hz}}
    if out_dir is not None:
        d = Path(out_dir)
        d.mkdir(parents=True, exist_ok=True)
        (d / "trust.json").write_text(json.dumps(out, indent=1, default=float))
        with open(d / "trust_cases.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["index", "class", "segments", "dof", "units", "axes", "noise_mg", "faults", "default",
                        "method", "worst_rmse_deg", "coverage", "resets"])
            for r in results:
                for m, x in r["methods"].items():
                    w.writerow([r["index"], r["class"], r["segments"], r["dof"], r["units"], r["axes"],
                                f"{r['noise_mg']:.2f}", "; ".join(r["faults"]), r["default"], m,
                                f"{x['worst_rmse_deg']:.6g}", f"{x['coverage']:.6g}", x["resets"]])
        if real_rows is not None:
            with open(d / "trust_real.csv", "w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(real_rows[0]))
                w.writeheader()
                w.writerows(real_rows)
        echo(f"wrote {d / 'trust.json'}, {d / 'trust_cases.csv'}" + (", trust_real.csv" if real_rows else ""))
    return out
