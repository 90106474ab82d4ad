"""What a batch run is made of: one :class:`Job` per recording, found in a folder or a manifest CSV.

A folder holds recordings as ``*.csv`` files (named after the file) and/or as subfolders with a
``recording.csv`` and an optional ``truth.csv`` (as ``accmocap simulate`` writes them; named after
the subfolder).  A manifest CSV (``docs/formats.md``) lists one recording per row, with optional
per-row ``name``, ``model``, ``calibration``, ``truth`` and ``method``; other columns are carried
into the batch summary table unchanged.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputFileError, RecordingFormatError
from ..model.load import PRESETS

__all__ = ["Job", "discover_jobs", "jobs_from_folder", "jobs_from_manifest", "MANIFEST_COLUMNS"]

MANIFEST_COLUMNS = ("recording", "name", "model", "calibration", "truth", "method")
"""Columns a manifest may have (``recording`` is required); any others are carried as metadata."""


@dataclass(frozen=True)
class Job:
    """One recording to capture.  Paths are absolute strings (workers may run elsewhere).

    name : the output subfolder ``OUT/<name>/``; model : preset name or TOML path;
    calibrations : calibration files, combined in order; truth : true-angles CSV or None;
    method : capture method name; meta : extra manifest columns (carried into the summary);
    source : where the job came from (``manifest.csv row 3``) for messages.
    """

    name: str
    recording: str
    model: str
    calibrations: tuple[str, ...] = ()
    truth: str | None = None
    method: str = "auto"
    meta: dict = field(default_factory=dict, hash=False, compare=False)
    source: str = ""
    settings: object = None
    """The command line's method options (``accmocap.capture.options.MethodSettings``) or None."""


def _model_spec(spec: str, base: Path) -> str:
    s = str(spec).strip()
    return s if s in PRESETS else str((base / s).resolve())


def _check_name(name: str, where: str) -> str:
    if not name or name in (".", "..") or name.startswith(".") or "/" in name or "\\" in name \
            or any(ord(c) < 32 for c in name):
        raise RecordingFormatError(
            f"recording name '{name}' cannot be used as an output folder name (no '/', '\\', control "
            f"characters, or leading '.'); give the row a plain 'name'", path=where)
    return name


def _name_for(path: Path) -> str:
    return path.parent.name if path.name == "recording.csv" else path.stem


def _is_manifest(path: Path) -> bool:
    try:
        with open(path, newline="") as fh:
            first = next(csv.reader(fh), [])
    except (OSError, UnicodeDecodeError):
        return False
    return bool(first) and first[0].strip() == "recording"


def jobs_from_folder(folder: str | Path, *, model: str, calibrations=(), method: str = "auto",
                     exclude: str | Path | None = None) -> tuple[list[Job], list[str]]:
    """Jobs for every recording in ``folder``; returns ``(jobs, notes)``.

    ``notes`` names every entry that was looked at and skipped, and why (nothing is dropped
    silently).  ``exclude``: a folder to ignore (the output folder, when it lies inside).
    """
    root = Path(folder).resolve()
    skip = Path(exclude).resolve() if exclude is not None else None
    jobs, notes, seen = [], [], {}
    for entry in sorted(root.iterdir()):
        if entry.name.startswith(".") or (skip is not None and entry.resolve() == skip):
            continue
        if entry.is_file() and entry.suffix.lower() == ".csv":
            if _is_manifest(entry):
                notes.append(f"skipped {entry.name}: it is a manifest (pass it as INPUT to use it)")
                continue
            job = Job(entry.stem, str(entry), model, tuple(calibrations), None, method, {}, str(entry))
        elif entry.is_dir():
            rec = entry / "recording.csv"
            if not rec.is_file():
                notes.append(f"skipped {entry.name}/: no recording.csv in it")
                continue
            truth = entry / "truth.csv"
            job = Job(entry.name, str(rec), model, tuple(calibrations), str(truth) if truth.is_file() else None,
                      method, {}, str(rec))
        else:
            if entry.is_file():
                notes.append(f"skipped {entry.name}: not a .csv file")
            continue
        _check_name(job.name, job.source)
        if job.name in seen:
            raise RecordingFormatError(
                f"two recordings would both write to '{job.name}/': {seen[job.name]} and {job.source}; "
                "rename one, or list them in a manifest with a 'name' column", path=str(root))
        seen[job.name] = job.source
        jobs.append(job)
    return jobs, notes


def jobs_from_manifest(path: str | Path, *, model: str | None, calibrations=(), method: str = "auto"
                       ) -> list[Job]:
    """Jobs for the rows of a manifest CSV.  Paths in it are relative to the manifest's folder.

    Empty cells take the command's defaults (``model``, ``calibrations``, ``method``).
    ``calibration`` cells may list several files separated by ``;``.
    """
    p = Path(path).resolve()
    base = p.parent
    try:
        with open(p, newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"cannot read manifest '{p}': {exc}") from None
    if not rows or not any(c.strip() for c in rows[0]):
        raise RecordingFormatError("manifest is empty; expected a header row with a 'recording' column", path=str(p))
    header = [c.strip() for c in rows[0]]
    if "recording" not in header:
        raise RecordingFormatError(
            f"manifest has no 'recording' column (columns: {', '.join(header)}); the header needs "
            f"'recording' and optionally {', '.join(MANIFEST_COLUMNS[1:])}", path=str(p), row=1)
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise RecordingFormatError(f"manifest repeats column(s) {', '.join(dup)}", path=str(p), row=1)
    jobs, seen = [], {}
    for i, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        if len(row) != len(header):
            raise RecordingFormatError(f"has {len(row)} cells, the header has {len(header)}", path=str(p), row=i)
        cells = {h: c.strip() for h, c in zip(header, row)}
        where = f"{p.name} row {i}"
        if not cells["recording"]:
            raise RecordingFormatError("is empty; every row needs a recording path", path=str(p), row=i,
                                       column="recording")
        rec = (base / cells["recording"]).resolve()
        row_model = cells.get("model") or model
        if not row_model:
            raise RecordingFormatError("has no model and none was given for all rows; fill the 'model' cell "
                                       "or pass model", path=str(p), row=i, column="model", option="model")
        cals = tuple(str((base / c.strip()).resolve()) for c in cells.get("calibration", "").split(";") if c.strip())
        name = cells.get("name") or _name_for(rec)
        try:
            _check_name(name, str(p))
        except RecordingFormatError as exc:
            raise RecordingFormatError(str(exc), path=str(p), row=i, column="name") from None
        if name in seen:
            raise RecordingFormatError(
                f"recording name '{name}' is also used by row {seen[name]}; each row needs its own output "
                "folder: add or fix the 'name' column", path=str(p), row=i, column="name")
        seen[name] = i
        meta = {h: c for h, c in cells.items() if h not in MANIFEST_COLUMNS}
        jobs.append(Job(name, str(rec), _model_spec(row_model, base) if cells.get("model") else row_model,
                        cals if cals else tuple(calibrations),
                        str((base / cells["truth"]).resolve()) if cells.get("truth") else None,
                        cells.get("method") or method, meta, where))
    if not jobs:
        raise RecordingFormatError("manifest has a header but no rows", path=str(p))
    return jobs


def discover_jobs(input_path: str | Path, *, model: str | None, calibrations=(), method: str = "auto",
                  exclude: str | Path | None = None) -> tuple[list[Job], list[str]]:
    """Jobs from a folder or a manifest CSV; returns ``(jobs, notes)``.

    ``model`` (preset name or TOML path, relative paths taken from the working folder) is the
    default for rows without their own; ``calibrations`` likewise.
    """
    p = Path(input_path)
    if not p.exists():
        raise InputFileError(f"batch input '{p}' does not exist; give a folder of recordings or a manifest CSV")
    if model is not None:
        model = model if model in PRESETS else str(Path(model).resolve())
    cals = tuple(str(Path(c).resolve()) for c in calibrations)
    if p.is_dir():
        if model is None:
            raise InputFileError("a folder of recordings needs a model (only a manifest can name a model per row)",
                                 option="model")
        jobs, notes = jobs_from_folder(p, model=model, calibrations=cals, method=method, exclude=exclude)
        if not jobs:
            raise InputFileError(f"no recordings in folder '{p}': expected *.csv files or subfolders with a "
                                 "recording.csv" + (f" ({'; '.join(notes)})" if notes else ""))
        return jobs, notes
    return jobs_from_manifest(p, model=model, calibrations=cals, method=method), []
