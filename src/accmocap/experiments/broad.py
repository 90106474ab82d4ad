"""Single-unit honesty on real data: accelerometer-only inclination on the BROAD trials.

BROAD (Laidig et al., *Data* 6(7), 2021, CC-BY-4.0; ``../shared/data/broad/``) holds one real IMU
moved by hand with optical ground truth.  A single accelerometer cannot tell gravity from motion
acceleration, so its inclination ("which way is up", in the sensor frame) is only as good as the
motion is slow.  This check runs every estimator able to work with one unit and reports the
inclination error at rest and in motion per trial:

* ``raw``: the reading taken as gravity, ``up = a/|a|`` (seed eq. 2);
* ``lowpass``: the reading through a causal 2nd-order Butterworth low-pass (``lowpass_hz``) first;
* ``gated``: the direction is updated only where ``| |a| - 1 g | < gate_g`` and held otherwise;
* every registered capture method (``accmocap.capture.METHODS``) that applies to a one-unit model
  (a 2-DOF ``zx`` joint carrying the unit at its centre): its angles give ``up = R(q)^T y``.

Truth: ``opt_quat`` maps sensor to the optical ENU frame (z up), so "up" in the sensor frame is the
third row of ``R(q)`` (the convention check of the data's README).  Samples where the optical truth
is missing (NaN) are counted and left out.  The error is the angle between estimated and true up.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
from scipy.signal import butter, lfilter, lfilter_zi

from ..errors import InputFileError
from ..io.tables import Recording
from ..kinematics.forward import G0_MPS2, joint_rotation
from ..model.body import BodyModel

__all__ = ["run_broad", "load_broad_trial", "true_up_sensor", "inclination_error_deg", "single_unit_estimators",
           "one_unit_model", "BROAD_DIR"]

BROAD_DIR = Path(__file__).resolve().parents[4] / "shared" / "data" / "broad"
"""Default location of the BROAD subset (``../shared/data/broad`` beside the repository)."""


def load_broad_trial(path: Path) -> dict:
    """One BROAD ``.npz``: ``acc_g`` (N, 3) sensor frame, g; ``up_true`` (N, 3) unit vectors (NaN
    where the markers were lost); ``movement`` (N,) bool; ``rate_hz``; ``name``."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"BROAD trial '{path}' does not exist (expected an .npz from ../shared/data/broad/)")
    try:
        z = np.load(path)
        acc = np.asarray(z["imu_acc"], float) / G0_MPS2
        quat = np.asarray(z["opt_quat"], float)
        mov = np.asarray(z["movement"], bool)
        rate = float(z["sampling_rate"])
    except KeyError as exc:
        raise InputFileError(f"BROAD trial '{path}' lacks key {exc}; expected imu_acc, opt_quat, movement, "
                             "sampling_rate (see ../shared/data/broad/README.md)") from None
    return {"name": path.stem, "acc_g": acc, "up_true": true_up_sensor(quat), "movement": mov, "rate_hz": rate}


def true_up_sensor(quat_wxyz: np.ndarray) -> np.ndarray:
    """"Up" (+z of the ENU frame) in the sensor frame: the third row of ``R(q)``, (N, 3)."""
    w, x, y, z = np.asarray(quat_wxyz, float).T
    n = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.column_stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])


def inclination_error_deg(up_est: np.ndarray, up_true: np.ndarray) -> np.ndarray:
    """Angle between two directions per sample, degrees (N,); NaN where either is missing."""
    a = up_est / np.linalg.norm(up_est, axis=1, keepdims=True)
    b = up_true / np.linalg.norm(up_true, axis=1, keepdims=True)
    c = np.clip(np.einsum("ni,ni->n", a, b), -1.0, 1.0)
    s = np.linalg.norm(np.cross(a, b), axis=1)
    return np.degrees(np.arctan2(s, c))


def _raw(acc_g, rate_hz, **_):
    return acc_g


def _lowpass(acc_g, rate_hz, lowpass_hz=1.0, **_):
    b, a = butter(2, lowpass_hz, fs=rate_hz)
    zi = lfilter_zi(b, a)[:, None] * acc_g[0]
    return lfilter(b, a, acc_g, axis=0, zi=zi)[0]


def _gated(acc_g, rate_hz, gate_g=0.05, **_):
    ok = np.abs(np.linalg.norm(acc_g, axis=1) - 1.0) < gate_g
    idx = np.where(ok, np.arange(len(acc_g)), -1)
    np.maximum.accumulate(idx, out=idx)
    return np.where((idx >= 0)[:, None], acc_g[np.maximum(idx, 0)], acc_g[0])


def single_unit_estimators() -> dict:
    """name -> (function(acc_g (N,3), rate_hz, **options) -> up estimate (N,3), description)."""
    return {"raw": (_raw, "reading as gravity, a/|a| (seed eq. 2)"),
            "lowpass": (_lowpass, "causal 2nd-order Butterworth low-pass, then a/|a|"),
            "gated": (_gated, "a/|a| updated only where ||a| - 1 g| < gate, held otherwise")}


def one_unit_model() -> BodyModel:
    """A free 2-DOF (``zx``) segment with one unit at its joint centre: what a lone unit can give."""
    return BodyModel.build("one_unit", [{"name": "tilt", "parent": "world", "segment": "box", "origin": [0, 0, 0],
                                         "axes": "zx", "limits": [[-180, 180], [-180, 180]]}],
                           [{"name": "imu", "segment": "box", "position": [0, 0, 0]}], source="broad")


def _method_up(name, model, t, acc_g):
    from ..capture.pipeline import CapturePipeline
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipe = CapturePipeline(model, method=name)
    res = pipe.run(Recording(t, acc_g[:, None, :], model.unit_names))
    q = np.nan_to_num(res.angles.q_rad)
    R = joint_rotation(model.joints[0], q)
    return np.einsum("nji,j->ni", R, model.up_world)


def _stats(err: np.ndarray) -> dict:
    ok = np.isfinite(err)
    e = err[ok]
    if not len(e):
        return {"samples": 0, "missing_truth": int((~ok).sum()), "rms_deg": None, "median_deg": None,
                "p95_deg": None, "max_deg": None}
    return {"samples": int(len(e)), "missing_truth": int((~ok).sum()), "rms_deg": float(np.sqrt(np.mean(e ** 2))),
            "median_deg": float(np.median(e)), "p95_deg": float(np.percentile(e, 95)), "max_deg": float(np.max(e))}


def run_broad(data_dir: Path | None = None, out: Path | None = None, trials: list[str] | None = None,
              stride: int = 1, methods: list[str] | None = None, lowpass_hz: float = 1.0, gate_g: float = 0.05,
              echo=print) -> dict:
    """Inclination error per trial, estimator and phase (rest / motion).

    stride : use every ``stride``-th sample (the rate drops accordingly; for speed).
    methods : registered capture methods to run (default: every one that applies to a one-unit model).
    """
    from ..capture.methods import METHODS
    d = Path(data_dir) if data_dir is not None else BROAD_DIR
    if not d.is_dir():
        raise InputFileError(f"BROAD folder '{d}' does not exist; pass data_dir (the folder with the .npz trials)",
                             option="data_dir")
    files = sorted(d.glob("*.npz"))
    if trials:
        files = [f for f in files if any(f.stem.startswith(t) or f.stem == t for t in trials)]
        if not files:
            raise InputFileError(f"no BROAD trial in '{d}' matches {', '.join(trials)}")
    if not files:
        raise InputFileError(f"no .npz trials in '{d}'")
    stride = max(int(stride), 1)
    model = one_unit_model()
    not_applicable = [n for n, (_f, _d, applies, _r) in METHODS.items() if not applies(model)]
    if methods is None:
        # this experiment is accelerometer-only (the gyroscope methods: benchmarks/bench_vqf.py)
        methods = [n for n, (f, *_r) in METHODS.items()
                   if n not in not_applicable and not getattr(f, "needs_gyro", False)]
    result = {"data": str(d), "stride": stride, "lowpass_hz": lowpass_hz, "gate_g": gate_g,
              "estimators": {k: v[1] for k, v in single_unit_estimators().items()},
              "capture_methods": methods, "not_applicable_to_one_unit": not_applicable, "trials": {}}
    for f in files:
        tr = load_broad_trial(f)
        acc, up_true, mov = tr["acc_g"][::stride], tr["up_true"][::stride], tr["movement"][::stride]
        rate = tr["rate_hz"] / stride
        t = np.arange(len(acc)) / rate
        ests = {name: fn(acc, rate, lowpass_hz=lowpass_hz, gate_g=gate_g)
                for name, (fn, _) in single_unit_estimators().items()}
        for name in methods:
            ests[f"method:{name}"] = _method_up(name, model, t, acc)
        per = {}
        for name, up in ests.items():
            err = inclination_error_deg(up, up_true)
            per[name] = {"rest": _stats(err[~mov]), "motion": _stats(err[mov])}
        result["trials"][tr["name"]] = {"samples": int(len(acc)), "rate_hz": rate, "estimators": per}
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "broad.json").write_text(json.dumps(result, indent=2))
    echo(f"BROAD single-unit inclination error [deg] (stride {stride}); truth: optical orientation")
    if not_applicable:
        echo(f"  methods that need more than one unit, not run: {', '.join(not_applicable)}")
    echo(f"  {'trial':44s} {'estimator':16s} {'rest rms':>9s} {'median':>7s} {'p95':>7s} | "
         f"{'motion rms':>10s} {'median':>7s} {'p95':>7s}")
    for name, tr in result["trials"].items():
        for est, ph in tr["estimators"].items():
            r, m = ph["rest"], ph["motion"]
            fmt = lambda v, w: f"{v:{w}.2f}" if v is not None else f"{'n/a':>{w}s}"  # noqa: E731
            echo(f"  {name:44s} {est:16s} {fmt(r['rms_deg'], 9)} {fmt(r['median_deg'], 7)} {fmt(r['p95_deg'], 7)} | "
                 f"{fmt(m['rms_deg'], 10)} {fmt(m['median_deg'], 7)} {fmt(m['p95_deg'], 7)}")
    if out is not None:
        echo(f"wrote {out / 'broad.json'}")
    return result
