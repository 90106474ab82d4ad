"""The work done for one recording (on a Dask worker, or in-process): skip, or capture and mark.

Outputs of ``OUT/<name>/`` are written by :func:`accmocap.capture.capture_files` (each file under a
temporary name, then renamed); the completion marker ``.accmocap-complete.json`` is written last,
the same way.  It holds a fingerprint of the inputs (file contents, model, method, calibration,
accmocap version), the SHA-256 of every output file, and the summary-table row.  Before a
recording is (re)done, what an earlier run left in its folder is removed; a failed recording leaves
only ``error.txt`` (its message, and the traceback of an internal error).  A recording counts
as done only if its marker parses, its fingerprint matches the job and every output still has its
checksum; anything else (no marker, a half-written or edited output, changed inputs) is redone.
"""

from __future__ import annotations

import functools
import hashlib
import json
import time
import traceback
import warnings
from pathlib import Path

from .._version import __version__
from ..errors import AccmocapError, InputFileError
from ..io.files import replacing
from .jobs import Job

__all__ = ["MARKER_NAME", "process_job", "process_jobs", "job_fingerprint", "is_complete", "failed_row"]

MARKER_NAME = ".accmocap-complete.json"
OUTPUT_FILES = ("angles.csv", "summary.json")
ERROR_NAME = "error.txt"   # a failed recording's message (and traceback, for an internal error)


def _sha256(path: Path) -> str:
    # hashlib.file_digest reads into one reused buffer: 0.8 ms for a 1 MB recording where reading it in
    # fresh 1 MiB blocks took 1.3 ms (each block a new allocation and its page faults)
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def job_fingerprint(job: Job) -> str:
    """SHA-256 over everything that decides the outputs: input file contents, the model (as data),
    method, calibration files, truth file, and the accmocap version."""
    parts = {"version": __version__, "method": job.method, "model": _model_data(job.model, _file_key(job.model)),
             "recording": _sha256(Path(job.recording)),
             "calibrations": [_sha256(Path(c)) for c in job.calibrations],
             "truth": _sha256(Path(job.truth)) if job.truth else None}
    from ..capture.options import MethodSettings
    if job.settings is not None and job.settings != MethodSettings():   # defaults: the fingerprint stays as before
        from dataclasses import asdict
        parts["settings"] = asdict(job.settings)
        if job.settings.noise_file:
            parts["noise_file"] = _sha256(Path(job.settings.noise_file))
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def _file_key(spec: str):
    """What says a model file changed (size, modification time); None for a preset name."""
    from ..model.load import PRESETS
    if spec in PRESETS:
        return None
    try:
        st = Path(spec).stat()
    except OSError:
        return "unreadable"      # load_model then raises with its own message
    return (st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=64)
def _model_data(spec: str, file_key) -> dict:
    """The model as data (``BodyModel.to_dict``), once per model file version in a worker process: a
    batch's recordings usually share one model, and loading it cost about a third of the per-recording
    overhead (``benchmarks/bench_batch.py``).  ``file_key`` (:func:`_file_key`) makes an edited file a
    new entry.  Callers must not change the dict."""
    from ..model.load import load_model
    return load_model(spec).to_dict()


def is_complete(out_dir: Path, fingerprint: str) -> dict | None:
    """The stored summary row if ``out_dir`` holds complete, valid outputs for ``fingerprint``."""
    marker = out_dir / MARKER_NAME
    try:
        data = json.loads(marker.read_text())
        if data.get("fingerprint") != fingerprint:
            return None
        for name, digest in data["outputs"].items():
            if _sha256(out_dir / name) != digest:
                return None
        return dict(data["row"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def base_row(job: Job) -> dict:
    return {"name": job.name, "status": "failed", "reused": False, "recording": job.recording, "model": job.model,
            "method": job.method, "calibration": ";".join(job.calibrations), "truth": job.truth or "",
            "error_type": "", "error": "", "warnings": "", "meta": dict(job.meta)}


def failed_row(job: Job, exc: BaseException | str, elapsed_s: float = float("nan")) -> dict:
    row = base_row(job)
    if isinstance(exc, BaseException):
        row["error_type"] = type(exc).__name__
        row["error"] = str(exc) if isinstance(exc, AccmocapError) else \
            f"internal error (please report): {type(exc).__name__}: {exc}"
        if not isinstance(exc, AccmocapError):
            row["traceback"] = "".join(traceback.format_exception(exc))[-2000:]
    else:
        row["error_type"], row["error"] = "WorkerError", str(exc)
    row["time_s"] = elapsed_s
    return row


def _row_from_summary(job: Job, summary: dict, frames: int, span_s: tuple[float, float], method: str,
                      elapsed_s: float) -> dict:
    """The summary row of one captured recording: ``frames`` rows written from ``span_s[0]`` to ``span_s[1]`` s."""
    row = base_row(job)
    t0, t1 = span_s
    row.update(status="ok", method=method, frames_in=summary["frames_in"], frames_out=summary["frames_out"],
               frames_dropped=summary["frames_in"] - summary["frames_out"],
               duration_s=float(t1 - t0) if frames > 1 else 0.0,
               rate_hz=float((frames - 1) / (t1 - t0)) if frames > 1 and t1 > t0 else float("nan"))
    flags: dict[str, int] = {}
    for counts in summary.get("joint_flags", {}).values():
        for kind, v in counts.items():
            flags[kind] = flags.get(kind, 0) + int(v)
    row["flags"] = flags
    drops: dict[str, int] = {}
    for counts in summary.get("units_excluded", {}).values():
        for kind, v in counts.items():
            drops[kind] = drops.get(kind, 0) + int(v)
    row["drops"] = drops
    row["rmse_deg"] = {d: e["rmse"] for d, e in summary.get("errors_deg", {}).items()}
    row["time_s"] = elapsed_s
    return row


def _write_marker(out_dir: Path, fingerprint: str, row: dict) -> None:
    data = {"format": "accmocap-batch-complete", "version": 1, "fingerprint": fingerprint,
            "outputs": {n: _sha256(out_dir / n) for n in OUTPUT_FILES}, "row": row}
    with replacing(out_dir / MARKER_NAME) as tmp:
        tmp.write_text(json.dumps(data, indent=2))


def process_job(job: Job, out_root: str) -> dict:
    """Capture one recording into ``out_root/<job.name>/`` unless valid outputs are there already.

    Never raises for a bad recording: returns the summary row, ``status`` ``ok`` or ``failed``
    (with the error's type and message), ``reused`` True when the outputs were already complete.
    """
    from ..capture.files import capture_files
    out = Path(out_root) / job.name
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        fingerprint = job_fingerprint(job)
    except AccmocapError as exc:
        return failed_row(job, exc, time.perf_counter() - t0)
    except OSError as exc:
        err = InputFileError(f"cannot read '{exc.filename}' ({job.source}): {exc.strerror or exc}; check the path")
        return failed_row(job, err, time.perf_counter() - t0)
    done = is_complete(out, fingerprint)
    if done is not None:
        done["reused"] = True
        return done
    _clear(out)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            res = capture_files(job.model, job.recording, out, method=job.method, calibrations=job.calibrations,
                                truth=job.truth, settings=job.settings)
        except Exception as exc:  # noqa: BLE001 - one bad recording must not stop the others
            row = failed_row(job, exc, time.perf_counter() - t0)
            row["warnings"] = _warning_text(caught)
            _clear(out)
            out.mkdir(parents=True, exist_ok=True)
            (out / ERROR_NAME).write_text(f"{row['error_type']}: {row['error']}\n" + row.pop("traceback", ""))
            return row
    row = _row_from_summary(job, res.summary, res.frames, res.time_span_s, res.summary["method"],
                            time.perf_counter() - t0)
    row["cpu_s"] = time.process_time() - c0
    row["warnings"] = _warning_text(caught)
    _write_marker(out, fingerprint, row)
    return row


def process_jobs(jobs: list[Job], out_root: str) -> list[dict]:
    """:func:`process_job` for each job in turn (one Dask task for a group of recordings: the engine's
    cost per task is paid once per group); the rows in job order."""
    return [process_job(job, out_root) for job in jobs]


def _clear(out: Path) -> None:
    """Remove what an earlier, unfinished or failed run left: marker, outputs, temporaries, error note."""
    if not out.is_dir():
        return
    for name in (MARKER_NAME, ERROR_NAME, *OUTPUT_FILES):
        (out / name).unlink(missing_ok=True)
    for p in out.glob("*.part"):
        p.unlink(missing_ok=True)


def _warning_text(caught) -> str:
    msgs = []
    for w in caught:
        m = f"{w.category.__name__}: {w.message}"
        if m not in msgs:
            msgs.append(m)
    return " | ".join(msgs)
