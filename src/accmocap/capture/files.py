"""Capture from files to files: what ``accmocap capture`` does, as a library function.

``accmocap capture`` and ``accmocap batch`` both call :func:`capture_files`, so one recording
gives the same ``angles.csv`` and ``summary.json`` whichever command ran it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from ..io.tables import read_angles_csv, read_recording_csv, write_angles_csv
from ..io.files import replacing
from ..model.body import BodyModel
from ..model.load import load_model
from .pipeline import BLOCK_FRAMES, CapturePipeline, CaptureResult

__all__ = ["CaptureFilesResult", "capture_files", "CHUNK_FRAMES"]

CHUNK_FRAMES = BLOCK_FRAMES
"""Frames per pipeline step when capturing a file: the pipeline's own block (the result does not
depend on it)."""


@dataclass
class CaptureFilesResult:
    """result: the pipeline's output; summary: what was written to ``summary.json``;
    paths: ``{"angles": ..., "summary": ...}``."""

    result: CaptureResult
    summary: dict
    paths: dict[str, Path]


def _run_default(pipeline: CapturePipeline, recording) -> CaptureResult:
    return pipeline.run(recording, chunk_size=CHUNK_FRAMES)


def capture_files(model: BodyModel | str, recording: str | Path, out_dir: str | Path, *, method: str = "auto",
                  calibrations: Sequence[str | Path] = (), truth: str | Path | None = None,
                  range_g: float | None = None, method_options: dict | None = None, runner: Callable[[CapturePipeline, object], CaptureResult] | None = None) -> CaptureFilesResult:
    """Read a recording CSV, capture its joint angles, write ``OUT/angles.csv`` and ``OUT/summary.json``.

    Parameters
    ----------
    model : a :class:`BodyModel`, preset name or TOML path.
    recording : recording CSV (``docs/formats.md``); its units must match the model.
    out_dir : output folder (created).  Each file is written under a temporary name and then
        renamed, so a file with the final name is always complete.
    method : capture method name (``auto`` picks the best the units allow).
    calibrations : calibration files, combined in order (see ``accmocap.calibrate``).
    method_options : extra keyword options for the method (e.g. ``{"fusion": "information"}``).
    range_g : the units' range, +-g (readings at it count as saturated); default from the calibration.
    truth : optional true-angles CSV: ``summary["errors_deg"]`` then holds RMSE/max/mean per DOF.
    runner : ``runner(pipeline, recording) -> CaptureResult``; default ``pipeline.run`` in chunks of
        :data:`CHUNK_FRAMES` (the CLI passes one that shows a progress bar; the result is the same).
    """
    m = load_model(model)
    rec = read_recording_csv(recording, m)
    from ..calibrate.door import check_at_the_door
    check_at_the_door(m, rec, source=str(recording))       # m/s^2, counts, a unit upside down: one line
    cal = None
    if calibrations:
        from ..calibrate import load_calibrations
        cal = load_calibrations(list(calibrations), m)
    pipeline = CapturePipeline(m, method=method, calibration=cal, range_g=range_g, **(method_options or {}))
    result = (runner or _run_default)(pipeline, rec)
    summary = dict(result.summary)
    summary["method"] = pipeline.method.name
    if truth:
        from ..report.metrics import angle_errors
        # a reference with gaps (NaN) is allowed: those samples are left out of every score and counted
        summary["errors_deg"] = angle_errors(result.angles, read_angles_csv(truth, m, allow_nan=True))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"angles": out / "angles.csv", "summary": out / "summary.json"}
    write_angles_csv(paths["angles"], result.angles)
    with replacing(paths["summary"]) as tmp:
        tmp.write_text(json.dumps(summary, indent=2))
    return CaptureFilesResult(result, summary, paths)
