"""The calibration file (versioned JSON, ``docs/formats.md``) and the objects that hold calibrations.

* :class:`CalibrationResult` -- what a calibration run returns (``accmocap.calibrate``): per-unit
  calibrations and a report; ``save(path)``, ``CalibrationResult.load(path)``, ``apply(recording)``.
* :class:`CalibrationSet` -- what :class:`accmocap.capture.CapturePipeline` applies: one or more files
  (e.g. intrinsics from a bench session, mounting from a body session) merged, later files overriding
  the fields they define; ``CalibrationSet.load(paths, model)``, ``save(path)``, ``apply(recording)``,
  ``apply_mounting(model)``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..errors import CalibrationError, InputFileError
from ..io.files import replacing
from ..model.body import BodyModel
from ..model.unit_calibration import UnitCalibration, check_matrix
from .tables import Recording

__all__ = ["FORMAT", "VERSION", "CalibrationResult", "CalibrationSet", "write_calibration", "read_calibration",
           "load_calibrations", "calibration_to_dict", "read_joint_origins", "utc_now"]


def utc_now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


@dataclass
class CalibrationResult:
    """The result of a calibration run.  units: name -> :class:`UnitCalibration`; report: what was
    used and found (plain JSON); warnings: the warnings issued (also sent through :mod:`warnings`)."""

    method: str
    units: dict[str, UnitCalibration]
    report: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def save(self, path: str | Path, *, model: str | None = None, source: dict | None = None) -> Path:
        """Write the calibration file (atomically); ``model``: the model's name, recorded in the file."""
        return write_calibration(path, self, model=model, source=source)

    @classmethod
    def load(cls, path: str | Path) -> "CalibrationResult":
        """Read a calibration file back (validated as :func:`read_calibration` does)."""
        units = read_calibration(path)
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        return cls(str(data.get("method", "")), units, dict(data.get("report") or {}))

    def as_set(self) -> "CalibrationSet":
        """The :class:`CalibrationSet` the capture pipeline applies (``capture(..., calibration=...)``)."""
        joints = {j: np.asarray(r["origin_m"], float) for j, r in (self.report.get("joints") or {}).items()
                  if isinstance(r, dict) and r.get("origin_m") is not None and r.get("origin_sd_m") is not None}
        return CalibrationSet(self.units, joint_origins=joints)   # (geometry: the joint centres found)

    def apply(self, recording: Recording) -> Recording:
        """The recording with each unit's intrinsics (and gyroscope calibration) applied."""
        return self.as_set().apply(recording)

FORMAT = "accmocap-calibration"
VERSION = 1
_TOP_KEYS = {"format", "version", "method", "model", "source", "units", "report", "joints"}
_UNIT_KEYS = {"K", "bias_g", "R_attach", "noise_cov_g2", "range_g", "position_m", "method", "date_utc",
              "residuals", "std_errors", "warnings"}
# optional gyroscope and timing fields (docs/formats.md); a file without them reads as before
_GYRO_KEYS = {"gyro_K", "gyro_bias_radps", "gyro_g_sensitivity_radps_per_g", "gyro_noise_cov_radps2",
              "time_offset_s"}
_UNIT_KEYS |= _GYRO_KEYS


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def calibration_to_dict(units: dict[str, UnitCalibration], *, method: str, model: str | None = None,
                        source: dict | None = None, report: dict | None = None) -> dict:
    """The file's content as plain JSON data."""
    out = {"format": FORMAT, "version": VERSION, "method": method, "model": model, "source": source or {},
           "units": {}}
    for name, c in units.items():
        out["units"][name] = _jsonable({
            "K": c.K, "bias_g": c.bias_g, "R_attach": c.R_attach, "noise_cov_g2": c.noise_cov_g2,
            "range_g": c.range_g, "method": c.method, "date_utc": c.date_utc, "residuals": c.residuals,
            "std_errors": c.std_errors, "warnings": list(c.warnings)})
        for key in sorted(_GYRO_KEYS) + ["position_m"]:   # written only when set: an accelerometer file is unchanged
            v = getattr(c, key)
            if v is not None:
                out["units"][name][key] = _jsonable(v)
    if report:
        out["report"] = _jsonable(report)
        joints = {j: {"origin_m": r["origin_m"], "origin_sd_m": r.get("origin_sd_m")}
                  for j, r in (report.get("joints") or {}).items()
                  if isinstance(r, dict) and r.get("origin_m") is not None and r.get("origin_sd_m") is not None}
        if joints:
            out["joints"] = _jsonable(joints)
    return out


def write_calibration(path: str | Path, result: CalibrationResult | dict[str, UnitCalibration], *,
                      model: str | None = None, source: dict | None = None) -> Path:
    """Write a calibration file (atomically)."""
    if isinstance(result, CalibrationResult):
        data = calibration_to_dict(result.units, method=result.method, model=model, source=source,
                                   report=result.report)
    else:
        data = calibration_to_dict(result, method="combined", model=model, source=source)
    with replacing(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1, allow_nan=False))
    return Path(path)


def read_joint_origins(path: str | Path) -> dict[str, np.ndarray]:
    """The ``joints`` field of a calibration file (geometry calibration): joint name -> origin (3,), metres
    in the parent's frame; ``{}`` where the file has none."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError):
        return {}
    joints = data.get("joints") if isinstance(data, dict) else None
    if joints is None:
        return {}
    if not isinstance(joints, dict):
        raise CalibrationError(f"{p}: field 'joints' must be an object: joint name -> {{\"origin_m\": [x, y, z]}}")
    out = {}
    for name, j in joints.items():
        if not isinstance(j, dict) or "origin_m" not in j:
            raise CalibrationError(f"{p}, joints.{name}: needs 'origin_m' (3 numbers, metres)")
        out[name] = check_matrix(j["origin_m"], (3,), f"{p}, joints.{name}", "origin_m")
    return out


def read_calibration(path: str | Path) -> dict[str, UnitCalibration]:
    """Read and validate one calibration file; errors name the file and the field."""
    p = Path(path)
    if not p.exists():
        raise InputFileError(f"calibration file '{p}' does not exist")
    if p.is_dir():
        raise InputFileError(f"calibration file '{p}' is a folder, not a JSON file")
    try:
        data = json.loads(p.read_text(encoding="utf-8"), parse_constant=lambda name: _no_constant(p, name))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"cannot read calibration file '{p}': {exc}") from None
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{p}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CalibrationError(f"{p}: field 'format' must be '{FORMAT}', got {data.get('format') if isinstance(data, dict) else type(data).__name__!r}; "
                               "is this an accmocap calibration file (written by `accmocap calibrate`)?")
    if data.get("version") != VERSION:
        raise CalibrationError(f"{p}: field 'version' is {data.get('version')!r}; this accmocap reads version "
                               f"{VERSION}. Re-run `accmocap calibrate` or upgrade accmocap")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise CalibrationError(f"{p}: unknown top-level field(s) {', '.join(map(repr, unknown))}; "
                               f"allowed: {', '.join(sorted(_TOP_KEYS))}")
    units = data.get("units")
    if not isinstance(units, dict) or not units:
        raise CalibrationError(f"{p}: field 'units' must be an object with one entry per unit name")
    out = {}
    for name, u in units.items():
        where = f"{p}, units.{name}"
        if u is None:          # documented: null means "not calibrated by this file"
            continue
        if not isinstance(u, dict):
            raise CalibrationError(f"{where}: must be an object with fields K, bias_g, R_attach, ...")
        unknown = sorted(set(u) - _UNIT_KEYS)
        if unknown:
            raise CalibrationError(f"{where}: unknown field(s) {', '.join(unknown)}; allowed: {', '.join(sorted(_UNIT_KEYS))}")

        def mat(key, shape, **kw):
            v = u.get(key)
            if v is None:
                return None
            if not _plain_numbers(v):
                raise CalibrationError(f"{where}: field '{key}' must be numbers (not strings or booleans) of "
                                       f"shape {shape}, got {v!r}"[:300])
            return check_matrix(v, shape, where, key, **kw)

        rng = u.get("range_g")
        if rng is not None and (isinstance(rng, bool) or not isinstance(rng, (int, float)) or not rng > 0
                                or not np.isfinite(rng)):
            raise CalibrationError(f"{where}: field 'range_g' must be a positive finite number of g or null, "
                                   f"got {rng!r}")
        for key, typ, what in (("residuals", dict, "an object"), ("std_errors", dict, "an object"),
                               ("warnings", list, "a list of strings"), ("method", str, "a string"),
                               ("date_utc", str, "a string")):
            v = u.get(key)
            if v is not None and not isinstance(v, typ):
                raise CalibrationError(f"{where}: field '{key}' must be {what} or null, got {v!r}"[:300])
        if u.get("warnings") is not None and not all(isinstance(w, str) for w in u["warnings"]):
            raise CalibrationError(f"{where}: field 'warnings' must be a list of strings"[:300])
        cov = mat("noise_cov_g2", (3, 3))
        if cov is not None and (not np.allclose(cov, cov.T, atol=1e-12) or np.linalg.eigvalsh(cov).min() < -1e-15):
            raise CalibrationError(f"{where}: field 'noise_cov_g2' must be a symmetric positive semi-definite 3x3 "
                                   "matrix in g^2")
        gcov = mat("gyro_noise_cov_radps2", (3, 3))
        if gcov is not None and (not np.allclose(gcov, gcov.T, atol=1e-15) or np.linalg.eigvalsh(gcov).min() < -1e-18):
            raise CalibrationError(f"{where}: field 'gyro_noise_cov_radps2' must be a symmetric positive semi-definite "
                                   "3x3 matrix in (rad/s)^2")
        toff = u.get("time_offset_s")
        if toff is not None and (isinstance(toff, bool) or not isinstance(toff, (int, float)) or not np.isfinite(toff)):
            raise CalibrationError(f"{where}: field 'time_offset_s' must be a number of seconds or null, got {toff!r}")
        out[name] = UnitCalibration(
            gyro_K=mat("gyro_K", (3, 3), invertible=True), gyro_bias_radps=mat("gyro_bias_radps", (3,)),
            gyro_g_sensitivity_radps_per_g=mat("gyro_g_sensitivity_radps_per_g", (3, 3)),
            gyro_noise_cov_radps2=gcov, time_offset_s=None if toff is None else float(toff),
            name=name, K=mat("K", (3, 3), invertible=True), bias_g=mat("bias_g", (3,)),
            R_attach=mat("R_attach", (3, 3), rotation=True), noise_cov_g2=cov,
            range_g=None if rng is None else float(rng), position_m=mat("position_m", (3,)),
            method=str(u.get("method", "")),
            date_utc=str(u.get("date_utc", "")), residuals=dict(u.get("residuals") or {}),
            std_errors=dict(u.get("std_errors") or {}), warnings=tuple(u.get("warnings") or ()))
    return out


def _plain_numbers(v) -> bool:
    """``v`` is a JSON number or (nested) list of them, each within float range (no strings, booleans)."""
    if isinstance(v, list):
        return all(_plain_numbers(x) for x in v)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    return not isinstance(v, int) or abs(v) < 1e300


def _no_constant(path, name: str):
    """``json.loads`` takes NaN, Infinity and -Infinity by default; the format does not."""
    raise CalibrationError(f"{path}: '{name}' is not valid JSON (JSON has no NaN or Infinity); write null "
                           "for a field that is not known")


class CalibrationSet:
    """The calibration the capture pipeline applies (one object, merged from several files).

    ``apply_intrinsics(f_g (N,K,3), unit_names) -> f_g``: ``ideal = K^-1 (reading - b)`` per unit;
    ``apply_mounting(model) -> model``: unit rotations become ``R_segment_unit @ R_attach``;
    ``range_g(unit_names) -> dict | None``; ``noise_cov_g2(unit_names) -> dict | None``.
    Units without an entry are left as they are.
    """

    def __init__(self, units: dict[str, UnitCalibration], sources: list[str] | None = None,
                 joint_origins: dict[str, np.ndarray] | None = None):
        self.units = dict(units)
        self.sources = list(sources or [])
        self.joint_origins = dict(joint_origins or {})

    def __repr__(self):
        return f"CalibrationSet(units={sorted(self.units)}, sources={self.sources})"

    @classmethod
    def load(cls, paths, model: BodyModel | None = None) -> "CalibrationSet":
        """:func:`load_calibrations`: one file or several, merged, checked against ``model``."""
        return load_calibrations(paths, model)

    def save(self, path: str | Path, *, model: str | None = None, source: dict | None = None) -> Path:
        """Write the merged calibration as one file (method ``combined``)."""
        return write_calibration(path, self.units, model=model, source=source)

    def apply(self, recording: Recording) -> Recording:
        """The recording with each unit's intrinsics applied (``ideal = K^-1 (reading - b)``), and its
        gyroscope calibration where the recording has gyroscope readings.  The mounting (R_attach)
        applies to the model instead: :meth:`apply_mounting`."""
        f = self.apply_intrinsics(recording.f_g, recording.unit_names)
        om = recording.omega_radps
        if om is not None:
            om = self.apply_gyro(om, f, recording.unit_names)
        return Recording(recording.time_s, f, list(recording.unit_names), om, recording.has_gyro.copy())

    def apply_intrinsics(self, f_g: np.ndarray, unit_names) -> np.ndarray:
        f = np.array(f_g, dtype=float, copy=True)
        for k, name in enumerate(unit_names):
            c = self.units.get(name)
            if c is not None and c.has_intrinsics:
                f[:, k] = c.apply(f[:, k])
        return f

    def apply_gyro(self, omega_radps: np.ndarray, f_g: np.ndarray, unit_names) -> np.ndarray:
        """Gyroscope readings (N, K, 3) rad/s -> angular velocities: ``K_g^-1 (reading - b - G f)`` per
        unit with a gyroscope calibration (``f_g`` (N, K, 3) the calibrated specific force, g)."""
        w = np.array(omega_radps, dtype=float, copy=True)
        for k, name in enumerate(unit_names):
            c = self.units.get(name)
            if c is not None and c.has_gyro:
                w[:, k] = c.apply_gyro(w[:, k], f_g[:, k])
        return w

    def time_offsets_s(self, unit_names) -> dict | None:
        """``{unit: time_offset_s}`` for the units whose calibration gives one."""
        d = {n: self.units[n].time_offset_s for n in unit_names
             if n in self.units and self.units[n].time_offset_s is not None}
        return d or None

    def apply_mounting(self, model: BodyModel) -> BodyModel:
        """The model as the units sit: rotations ``R_segment_unit @ R_attach``; with a geometry
        calibration also the units' positions and the joints' origins."""
        geometry = bool(self.joint_origins) or any(c.position_m is not None for c in self.units.values())
        if not geometry and not any(c.R_attach is not None for c in self.units.values()):
            return model
        units = []
        for u in model.units:
            c = self.units.get(u.name)
            R = u.R_segment_unit if c is None or c.R_attach is None else u.R_segment_unit @ c.R_attach
            p = u.position_m if c is None or c.position_m is None else np.asarray(c.position_m, float)
            units.append({"name": u.name, "segment": u.segment, "position": p.tolist(),
                          "rotation": _orthonormal(R).tolist()})
        out = model.replace_units(units)
        if self.joint_origins:
            unknown = sorted(set(self.joint_origins) - {j.name for j in model.joints})
            if unknown:
                raise CalibrationError(f"calibration joints {', '.join(unknown)} are not in model '{model.name}'")
            d = out.to_dict()
            for j in d["joints"]:
                if j["name"] in self.joint_origins:
                    j["origin"] = np.asarray(self.joint_origins[j["name"]], float).tolist()
            out = BodyModel.build(out.name, d["joints"], d["units"], d["gravity"], out.source, out.description)
        return out

    def range_g(self, unit_names) -> dict | None:
        d = {n: self.units[n].range_g for n in unit_names if n in self.units and self.units[n].range_g is not None}
        return d or None

    def noise_cov_g2(self, unit_names) -> dict | None:
        d = {n: np.asarray(self.units[n].noise_cov_g2, float) for n in unit_names
             if n in self.units and self.units[n].noise_cov_g2 is not None}
        return d or None


def _orthonormal(R):
    u, _, vt = np.linalg.svd(R)
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


def load_calibrations(paths, model: BodyModel | None = None) -> CalibrationSet:
    """Read calibration files (a path or several; later files override the fields they define) and
    check their units against ``model``.  Raises CalibrationError naming the file and field."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = list(paths)
    if not paths:
        raise CalibrationError("no calibration file given")
    merged: dict[str, UnitCalibration] = {}
    origins: dict[str, np.ndarray] = {}
    for p in paths:
        units = read_calibration(p)
        origins.update(read_joint_origins(p))
        if model is not None:
            for name in units:
                if name not in model.unit_names:
                    raise CalibrationError(f"{p}: units.{name}: unit '{name}' is not in model '{model.name}' "
                                           f"(units: {', '.join(model.unit_names)}); calibrate with the same model "
                                           "or rename the entry")
        for name, c in units.items():
            merged[name] = merged[name].merged(c) if name in merged else c
    return CalibrationSet(merged, [str(p) for p in paths], origins)
