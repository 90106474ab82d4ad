"""Capture from files to files: what ``accmocap capture`` does, as a library function.

``accmocap capture`` and ``accmocap batch`` both call :func:`capture_files`, so one recording
gives the same ``angles.csv`` and ``summary.json`` whichever command ran it.
"""

from __future__ import annotations

import contextlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from ..io.blocks import BLOCK_ROWS
from ..io.tables import read_angles_csv, read_recording_csv, write_angles_csv
from ..io.files import make_output_dir, replacing
from ..model.body import BodyModel
from ..model.load import load_model
from .pipeline import BLOCK_FRAMES, CapturePipeline, CaptureResult

__all__ = ["CaptureFilesResult", "capture_files", "CHUNK_FRAMES"]

CHUNK_FRAMES = BLOCK_FRAMES
"""Frames per pipeline step when capturing a file: the pipeline's own block (the result does not
depend on it)."""


@dataclass
class CaptureFilesResult:
    """summary: what was written to ``summary.json``; paths: ``{"angles": ..., "summary": ...}``;
    frames: rows written; time_span_s: (first, last) time written, seconds (NaN when none).
    result: the pipeline's whole output in memory, only with ``keep_angles=True`` or a custom
    ``runner`` (else None: the angles are written block by block and not kept)."""

    result: CaptureResult | None
    summary: dict
    paths: dict[str, Path]
    frames: int = 0
    time_span_s: tuple[float, float] = (float("nan"), float("nan"))


def _run_default(pipeline: CapturePipeline, recording) -> CaptureResult:
    return pipeline.run(recording, chunk_size=CHUNK_FRAMES)


def capture_files(model: BodyModel | str, recording: str | Path, out_dir: str | Path, *, method: str = "auto",
                  calibrations: Sequence[str | Path] = (), truth: str | Path | None = None,
                  range_g: float | None = None, method_options: dict | None = None,
                  runner: Callable[[CapturePipeline, object], CaptureResult] | None = None,
                  progress: Callable[[int], None] | None = None, keep_angles: bool = False,
                  block_rows: int = BLOCK_ROWS, settings=None) -> CaptureFilesResult:
    """Read a recording CSV, capture its joint angles, write ``OUT/angles.csv`` and ``OUT/summary.json``.

    The recording is read, captured and written in blocks of ``block_rows`` rows, so memory does not
    grow with its length (``benchmarks/bench_memory.py``); the summary's counts are running sums.
    Where the units' noise is not given (by a calibration or ``method_options``), it is estimated from
    the recording's first block (all of a recording of up to ``block_rows`` rows).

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
    truth : optional true-angles CSV: ``summary["errors_deg"]`` then holds RMSE/max/mean per DOF
        (the truth table is read whole).
    progress : ``progress(frames)`` after each step (the CLI's progress bar).
    keep_angles : also keep the whole output in memory (``result``).
    runner : ``runner(pipeline, recording) -> CaptureResult``: the old whole-file path (the recording
        read whole, then ``runner`` called on it); for callers that need it.
    settings : a :class:`accmocap.capture.options.MethodSettings` (the command line's ``--noise-mg``,
        ``--noise``, ``--process-noise``, ``--moving-root``, ``--smooth``), recorded in the summary.
        ``--smooth`` reads the recording whole (the smoother needs all of it).

    Also writes ``OUT/noise.json``: the noise covariance the method used (given, from the calibration,
    or estimated from the recording's static stretches), for ``stream --noise`` to use the same.
    """
    m = load_model(model)
    cal = None
    if calibrations:
        from ..calibrate import load_calibrations
        cal = load_calibrations(list(calibrations), m)
    opts = dict(method_options or {})
    smooth = False
    if settings is not None:
        opts.update(settings.method_options(m, _auto_method(m, recording) if method == "auto" else method))
        smooth = settings.smooth
    pipeline = CapturePipeline(m, method=method, calibration=cal, range_g=range_g, smooth=smooth, **opts)
    if smooth and runner is None:
        runner = _run_default          # the offline smoother needs the whole recording
    # a reference with gaps (NaN) is allowed: those samples are left out of every score and counted
    truth_table = read_angles_csv(truth, m, allow_nan=True) if truth else None
    out = make_output_dir(out_dir)
    paths = {"angles": out / "angles.csv", "summary": out / "summary.json"}
    if runner is not None:
        rec = read_recording_csv(recording, m)
        from ..calibrate.door import check_at_the_door
        check_at_the_door(m, rec, source=str(recording))       # m/s^2, counts, a unit upside down: one line
        result = runner(pipeline, rec)
        summary = dict(result.summary)
        summary["method"] = pipeline._for_recording(rec).method.name
        if truth_table is not None:
            from ..report.metrics import angle_errors
            summary["errors_deg"] = angle_errors(result.angles, truth_table)
        write_angles_csv(paths["angles"], result.angles)
        t = result.angles.time_s
        span = (float(t[0]), float(t[-1])) if len(t) else (float("nan"), float("nan"))
        frames = len(t)
    else:
        result, summary, frames, span = _capture_blocks(pipeline, m, recording, paths["angles"], truth_table,
                                                        progress, keep_angles, block_rows)
    if settings is not None and settings != type(settings)():
        # what was set, beside the defaults (runs with every default keep the summary they had)
        summary["method_options"] = settings.to_summary()
    if summary.get("noise") is not None:
        noise = dict(summary["noise"])
        cov = noise.pop("cov_g2", None)
        if cov:
            from .options import write_noise_file
            paths["noise"] = out / "noise.json"
            with replacing(paths["noise"]) as tmp:
                write_noise_file(tmp, cov, str(noise.get("source", "?")))
            noise["file"] = "noise.json"
        summary["noise"] = noise
    with replacing(paths["summary"]) as tmp:
        tmp.write_text(json.dumps(summary, indent=2))
    return CaptureFilesResult(result, summary, paths, frames, span)


class _RunningErrors:
    """RMSE, max |error| and mean error per DOF over blocks (the statistics of
    :func:`accmocap.report.metrics.error_stats_deg`, from running sums)."""

    def __init__(self, dof_names, truth):
        import numpy as np
        self.names = list(dof_names)
        self.truth = truth
        d = len(self.names)
        self.s1, self.s2, self.mx = np.zeros(d), np.zeros(d), np.zeros(d)
        self.n, self.skipped = np.zeros(d, np.int64), np.zeros(d, np.int64)
        self.truth_missing = np.zeros(d, np.int64)

    def add(self, table) -> None:
        import numpy as np
        from ..report.metrics import angle_error_rad, resample_truth
        true = resample_truth(table, self.truth)     # NaN where the truth has a gap (counted)
        self.truth_missing += np.isnan(true).sum(axis=0)
        e = np.degrees(angle_error_rad(table.q_rad, true))
        ok = np.isfinite(e)
        z = np.where(ok, e, 0.0)
        self.s1 += z.sum(axis=0)
        self.s2 += (z ** 2).sum(axis=0)
        self.mx = np.maximum(self.mx, np.abs(z).max(axis=0, initial=0.0))
        self.n += ok.sum(axis=0)
        self.skipped += (~ok).sum(axis=0)

    def result(self) -> dict:
        import math
        out = {}
        for k, name in enumerate(self.names):
            n = int(self.n[k])
            if not n:
                out[name] = {"rmse": None, "max": None, "mean": None, "samples": 0, "skipped": int(self.skipped[k]),
                             "truth_missing": int(self.truth_missing[k])}
                continue
            out[name] = {"rmse": math.sqrt(self.s2[k] / n), "max": float(self.mx[k]), "mean": float(self.s1[k] / n),
                         "samples": n, "skipped": int(self.skipped[k]), "truth_missing": int(self.truth_missing[k])}
        return out


def _add_counts(total: dict, part: dict) -> dict:
    """Sum two summaries of :func:`accmocap.capture.pipeline.summarise` (nested counts)."""
    if not total:
        return part
    out = {}
    for k, v in total.items():
        if isinstance(v, dict):
            out[k] = _add_counts(v, part.get(k, {}))
        elif isinstance(v, int):
            out[k] = v + int(part.get(k, 0))
        else:
            out[k] = v
    return out


def _capture_blocks(pipeline, model, recording, angles_path, truth_table, progress, keep_angles, block_rows):
    """Read, capture and write the recording block by block; returns ``(result or None, summary,
    frames, (t_first, t_last))``."""
    import numpy as np
    from ..io.blocks import iter_recording_blocks
    from ..io.tables import AnglesCsvWriter
    from .pipeline import concat_tables, summarise
    errors = None
    counts: dict = {}
    kept = []
    frames = 0
    t_first = t_last = float("nan")
    run_pipeline = state = noise = None
    with replacing(angles_path) as tmp, contextlib.closing(AnglesCsvWriter(tmp)) as writer:
        for block in iter_recording_blocks(recording, model, block_rows):
            block.check_against(pipeline.nominal_model)
            if run_pipeline is None:
                # units at the door, on the first block: m/s^2, counts, a unit upside down (one line)
                from ..calibrate.door import check_at_the_door
                check_at_the_door(model, block, source=str(recording))
            status = pipeline.unit_status(block.f_g)
            if run_pipeline is None:
                # auto on a recording whose every unit has a gyroscope picks a gyroscope method
                run_pipeline, noise = pipeline._for_recording(block)._with_noise_estimate(block, status)
                state = run_pipeline.init_state()
            n = len(block)
            for a in range(0, n, CHUNK_FRAMES):
                tab, state = run_pipeline._step(state, block.slice(a, a + CHUNK_FRAMES), None,
                                                status[a:a + CHUNK_FRAMES])
                if frames == 0:
                    t_first = float(tab.time_s[0])
                writer.write(tab)
                counts = _add_counts(counts, summarise(tab, pipeline.model, frames_in=len(tab)))
                if truth_table is not None:
                    if errors is None:
                        errors = _RunningErrors(tab.dof_names, truth_table)
                    errors.add(tab)
                if keep_angles:
                    kept.append(tab)
                frames += len(tab)
                t_last = float(tab.time_s[-1])
                if progress is not None:
                    progress(len(tab))
            del block, status          # not alive while the next block is read
    summary = dict(counts)
    summary["noise"] = noise
    summary["method"] = (run_pipeline or pipeline).method.name
    if errors is not None:
        summary["errors_deg"] = errors.result()
    result = CaptureResult(concat_tables(kept), dict(summary)) if keep_angles and kept else None
    return result, summary, frames, (t_first, t_last)


def _auto_method(model, recording) -> str:
    """The method ``auto`` picks for this recording file, from its header alone: ``imu`` where every unit
    has its gyroscope columns (``<unit>_gx,_gy,_gz``), else the accelerometer-only default (so that the
    options are checked against the method that will run).  A header that cannot be read: the
    accelerometer-only default (reading the file later says what is wrong)."""
    from .methods import default_method
    try:
        with open(recording, newline="") as fh:
            header = [c.strip() for c in fh.readline().split(",")]
    except (OSError, UnicodeDecodeError):
        return default_method(model)
    has_gyro = [all(f"{u}{s}" in header for s in ("_gx", "_gy", "_gz")) for u in model.unit_names]
    return default_method(model, has_gyro)
