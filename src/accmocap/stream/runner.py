"""The streaming runner: source -> checks -> :class:`CapturePipeline` step -> angles.csv (+ live view).

Per chunk from the source, before the pipeline sees it:

* a frame whose time is not after the last accepted one is dropped and counted
  (``repeated_time`` if equal, ``out_of_order`` if earlier): the pipeline needs increasing time;
* a gap (sequence numbers skipping, or without them a time step over 1.5 nominal periods) is
  counted as ``missed`` frames (lost before they reached us) and the next frame is flagged;
* malformed lines (counted by the source's parser) flag the next frame that is written;
* a unit with missing values (NaN) is marked missing by the pipeline (``<unit>_status``).

Each written row carries ``stream_flags`` (``STREAM_*`` bits) and ``stream_missed`` (frames lost
just before it).  The summary balances: ``frames_in = frames_out + dropped + unprocessed``.
"""

from __future__ import annotations

import collections
import gc
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..capture.pipeline import CapturePipeline
from ..io.tables import AnglesTable, Recording
from .sources import Frames, Source

__all__ = ["StreamRunner", "StreamSummary", "AnglesCsvWriter", "STREAM_GAP", "STREAM_REJECTED_BEFORE",
           "STREAM_UNIT_MISSING", "STREAM_FLAG_NAMES"]

STREAM_GAP = 1              # frames were lost just before this one (see stream_missed)
STREAM_REJECTED_BEFORE = 2  # input was rejected (malformed, repeated or out of order) since the previous row
STREAM_UNIT_MISSING = 4     # at least one unit sent no (or NaN) values for this frame
STREAM_FLAG_NAMES = {STREAM_GAP: "gap", STREAM_REJECTED_BEFORE: "rejected_before", STREAM_UNIT_MISSING: "unit_missing"}


class AnglesCsvWriter:
    """Appends angle tables to a CSV (the format of ``write_angles_csv``), flushing after each chunk."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fh = open(self.path, "w", newline="")
        self._row = None
        self._cols = None
        self.rows = 0

    def write(self, table: AnglesTable) -> None:
        if self._cols is None:
            self._cols = table.column_names()
            fmts = ["%.6f"] * (1 + table.q_rad.shape[1])
            if table.sd_rad is not None:
                fmts += ["%.6g"] * table.sd_rad.shape[1]
            for v in table.extra.values():
                v = np.asarray(v)
                fmts.append("%d" if np.issubdtype(v.dtype, np.integer) or v.dtype == bool else "%.6g")
            self._row = ",".join(fmts) + "\n"
            self.fh.write(",".join(self._cols) + "\n")
        elif table.column_names() != self._cols:
            raise ValueError("angles columns changed during the stream")
        n = len(table)
        if n:
            parts = [table.time_s[:, None], np.degrees(table.q_rad)]
            if table.sd_rad is not None:
                parts.append(np.degrees(table.sd_rad))
            parts.extend(np.asarray(v, float)[:, None] for v in table.extra.values())
            data = np.hstack(parts).tolist()
            row = self._row
            self.fh.write("".join([row % tuple(r) for r in data]))
            self.rows += n
        self.fh.flush()

    def close(self) -> None:
        if not self.fh.closed:
            self.fh.close()


@dataclass
class StreamSummary:
    """What came in and what went out.  ``frames_in``: frames parsed from the source;
    ``frames_out``: rows written; ``dropped``: reason -> frames not written; ``missed``: frames the
    sender's sequence or timing says never arrived; ``unprocessed``: received but not processed
    because the run stopped (``--frames``)."""

    source: str
    frames_in: int = 0
    frames_out: int = 0
    dropped: dict = field(default_factory=lambda: {"repeated_time": 0, "out_of_order": 0})
    missed: int = 0
    gaps: int = 0
    unprocessed: int = 0
    source_counts: dict = field(default_factory=dict)
    capture: dict = field(default_factory=dict)
    stop_reason: str = ""
    wall_s: float = 0.0
    latency_ms: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("source", "frames_in", "frames_out", "dropped", "missed", "gaps",
                                              "unprocessed", "source_counts", "capture", "stop_reason", "wall_s",
                                              "latency_ms")}

    def format(self) -> str:
        d = self.dropped
        mal = self.source_counts.get("malformed", 0)
        lines = [f"stream from {self.source}: {self.frames_in} frames in, {self.frames_out} out "
                 f"({self.stop_reason})",
                 f"  dropped {sum(d.values())} (repeated time {d['repeated_time']}, out of order {d['out_of_order']})"
                 f"; not processed at stop {self.unprocessed}",
                 f"  lost before arrival {self.missed} in {self.gaps} gap(s); malformed lines {mal}"]
        for ex in self.source_counts.get("malformed_examples", []):
            lines.append(f"    {ex}")
        miss = {u: c["missing"] for u, c in self.capture.get("units_excluded", {}).items() if c["missing"]}
        if miss:
            lines.append("  unit samples missing: " + ", ".join(f"{u} {n}" for u, n in miss.items()))
        if self.latency_ms:
            lat = self.latency_ms
            lines.append(f"  latency arrival->written p50 {lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms, "
                         f"max {lat['max']:.3f} ms; {self.frames_out / max(self.wall_s, 1e-9):.0f} frames/s over "
                         f"{self.wall_s:.2f} s")
        return "\n".join(lines)


class StreamRunner:
    """Runs a source through a pipeline.

    Parameters
    ----------
    pipeline : the :class:`CapturePipeline`.
    source : a :class:`~accmocap.stream.sources.Source`.
    writer : optional :class:`AnglesCsvWriter` (or anything with ``write(table)``).
    listeners : callables ``f(table)`` called with every written chunk (the live view).
    state : a pipeline state to resume from (``load_state``); default ``pipeline.init_state()``.
    nominal_rate_hz : the sender's frame rate for gap detection without sequence numbers
        (default: estimated from the first frames).
    max_chunk : the most frames processed in one pipeline step (frames that arrived together are
        processed together: same results, less overhead per frame).
    """

    def __init__(self, pipeline: CapturePipeline, source: Source, writer=None, listeners=(), state=None,
                 nominal_rate_hz: float | None = None, max_chunk: int = 512, on_progress=None):
        self.pipeline = pipeline
        self.source = source
        self.writer = writer
        self.listeners = list(listeners)
        self.state = pipeline.init_state() if state is None else state
        self.nominal_dt = None if not nominal_rate_hz else 1.0 / float(nominal_rate_hz)
        self.max_chunk = int(max_chunk)
        self.on_progress = on_progress
        self.summary = StreamSummary(source=source.name)
        self._last_seq = None
        self._last_t = self.state.get("last_time", -np.inf)
        self._dt_samples: list[float] = []
        self._pending_flag = 0
        self._lat: list[np.ndarray] = []
        self._stop = False
        self._stop_reason = "stopped"
        from ..angles.solve import FLAG_NAMES
        from ..capture.pipeline import STATUS_FLAGGED, STATUS_MISSING, STATUS_SATURATED
        model = pipeline.model
        self._status_cols = [f"{u}_status" for u in model.unit_names]
        self._flag_cols = [f"{j.name}_flags" for j in model.joints]
        self._status_bits = np.array([STATUS_SATURATED, STATUS_MISSING, STATUS_FLAGGED])
        self._flag_bits = np.array(list(FLAG_NAMES))
        self._status_counts = np.zeros((len(self._status_cols), 3), np.int64)
        self._flag_counts = np.zeros((len(self._flag_cols), len(self._flag_bits)), np.int64)
        self._progress = collections.deque(maxlen=256)   # (perf_counter, frames_out) for the recent rate
        self.t_first = None

    def stop(self, reason: str = "stopped") -> None:
        """Ask the run to stop after the current chunk (thread-safe; also from a signal handler)."""
        self._stop_reason = reason
        self._stop = True

    @property
    def stopping(self) -> bool:
        return self._stop

    # ------------------------------------------------------------------ checks before the pipeline
    def _screen(self, fr: Frames):
        """Drop repeated/out-of-order frames; return (kept Frames, stream_flags (M,), missed (M,))."""
        t = fr.time_s
        n = len(t)
        prev_max = np.maximum.accumulate(np.concatenate([[self._last_t], t]))[:-1]
        keep = t > prev_max
        s = self.summary
        if not keep.all():
            s.dropped["repeated_time"] += int((t == prev_max).sum())
            s.dropped["out_of_order"] += int((t < prev_max).sum())
        # rejected input before a kept frame: malformed lines and dropped frames since the previous kept one
        dropped_before = np.concatenate([[0], np.cumsum(~keep)])[:-1]
        idx = np.nonzero(keep)[0]
        kept = Frames(t[idx], fr.f_g[idx], fr.bad[idx], fr.seq[idx], fr.arrival_s[idx])
        fl = np.where(fr.rejected[idx] > 0, STREAM_REJECTED_BEFORE, 0).astype(np.int64)
        if len(idx):
            # rejection since the previous kept frame
            prev_kept_drops = np.concatenate([[0], dropped_before[idx][:-1]])
            fl |= np.where(dropped_before[idx] > prev_kept_drops, STREAM_REJECTED_BEFORE, 0)
            fl[0] |= self._pending_flag
            self._pending_flag = 0
            if (~keep[idx[-1] + 1:]).any():
                self._pending_flag |= STREAM_REJECTED_BEFORE
        elif not keep.all():
            self._pending_flag |= STREAM_REJECTED_BEFORE
        missed = np.zeros(len(idx), np.int64)
        if len(idx):
            seq = kept.seq
            has_seq = seq >= 0
            prev_seq = np.concatenate([[-1 if self._last_seq is None else self._last_seq], seq[:-1]])
            gap_seq = np.where(has_seq & (prev_seq >= 0), seq - prev_seq - 1, 0)
            tt = kept.time_s
            prev_t = np.concatenate([[self._last_t], tt[:-1]])
            dt = tt - prev_t
            if self.nominal_dt is None:
                self._dt_samples.extend(dt[np.isfinite(dt)][:64].tolist())
                if len(self._dt_samples) >= 8:
                    self.nominal_dt = float(np.median(self._dt_samples))
            gap_t = np.zeros(len(idx), np.int64)
            if self.nominal_dt:
                dtf = np.where(np.isfinite(dt), dt, 0.0)
                gap_t = np.where(dtf > 1.5 * self.nominal_dt, np.rint(dtf / self.nominal_dt).astype(np.int64) - 1, 0)
            missed = np.where(has_seq & (prev_seq >= 0), np.maximum(gap_seq, 0), gap_t)
            fl |= np.where(missed > 0, STREAM_GAP, 0)
            self._last_seq = int(seq[-1]) if seq[-1] >= 0 else self._last_seq
            self._last_t = float(tt[-1])
            nan_unit = np.isnan(kept.f_g).any(axis=2).any(axis=1)
            fl |= np.where(nan_unit, STREAM_UNIT_MISSING, 0)
        return kept, fl, missed

    # ------------------------------------------------------------------ the loop
    def process(self, fr: Frames) -> AnglesTable | None:
        """Screen one chunk, run the pipeline on it, write it; return the written table."""
        self.summary.frames_in += len(fr)
        return self._process(fr)

    def _process(self, fr: Frames) -> AnglesTable | None:
        s = self.summary
        kept, fl, missed = self._screen(fr)
        if not len(kept):
            return None
        s.missed += int(missed.sum())
        s.gaps += int((missed > 0).sum())
        if self.t_first is None:
            self.t_first = float(kept.time_s[0])
        rec = Recording(kept.time_s, kept.f_g, self.pipeline.model.unit_names)
        table, self.state = self.pipeline.step(self.state, rec, kept.bad)
        table.extra["stream_flags"] = fl
        table.extra["stream_missed"] = missed
        if self.writer is not None:
            self.writer.write(table)
        done = time.perf_counter()
        self._lat.append(done - kept.arrival_s)
        s.frames_out += len(table)
        self._count(table)
        self._progress.append((done, s.frames_out))
        for f in self.listeners:
            f(table)
        return table

    def run(self, max_frames: int | None = None, duration_s: float | None = None) -> StreamSummary:
        """Until the source ends, ``stop()``, Ctrl-C, ``max_frames`` rows or ``duration_s`` seconds of
        data time; returns the summary (also on Ctrl-C, which is re-raised after)."""
        s = self.summary
        # objects alive now (the model, the pipeline, imported modules) need no more garbage-collector
        # scans: fewer millisecond pauses in the per-frame loop
        gc.freeze()
        t0 = time.perf_counter()
        reason = "end of source"
        interrupted = None
        try:
            for fr in self.source:
                s.frames_in += len(fr)
                if not len(fr):
                    if self.on_progress is not None:
                        self.on_progress(self)
                    if self._stop:
                        reason = self._stop_reason
                        break
                    continue
                if max_frames is not None and s.frames_out + len(fr) > max_frames:
                    room = max(max_frames - s.frames_out, 0)
                    fr = _slice(fr, 0, room)
                if self.t_first is None:
                    self.t_first = float(fr.time_s[0])
                if duration_s is not None:
                    within = fr.time_s - self.t_first < duration_s
                    if not within.all():
                        fr = _slice(fr, 0, int(np.argmin(within)))
                        self._process(fr)
                        reason = f"--duration {duration_s:g} s"
                        break
                for a in range(0, len(fr), self.max_chunk):
                    self._process(_slice(fr, a, a + self.max_chunk) if len(fr) > self.max_chunk else fr)
                if self.on_progress is not None:
                    self.on_progress(self)
                if max_frames is not None and s.frames_out >= max_frames:
                    reason = f"--frames {max_frames}"
                    break
                if self._stop:
                    reason = self._stop_reason
                    break
        except KeyboardInterrupt as exc:
            reason = "interrupted (Ctrl-C)"
            interrupted = exc
        finally:
            s.wall_s = time.perf_counter() - t0
            s.stop_reason = reason
            self.finish()
        if interrupted is not None:
            raise interrupted
        return s

    def _count(self, table: AnglesTable) -> None:
        """Accumulate unit-status and joint-flag counts (vectorised; summarised at the end)."""
        ex = table.extra
        st = np.column_stack([ex[c] for c in self._status_cols]) if self._status_cols else None
        fl = np.column_stack([ex[c] for c in self._flag_cols])
        if st is not None:
            self._status_counts += ((st[:, :, None] & self._status_bits) > 0).sum(axis=0)
        self._flag_counts += ((fl[:, :, None] & self._flag_bits) > 0).sum(axis=0)

    def _capture_summary(self) -> dict:
        from ..angles.solve import FLAG_NAMES
        model = self.pipeline.model
        sc, fc = self._status_counts, self._flag_counts
        units = {u: {"saturated": int(sc[k, 0]), "missing": int(sc[k, 1]), "flagged": int(sc[k, 2])}
                 for k, u in enumerate(model.unit_names)}
        joints = {j.name: {name: int(fc[i, b]) for b, name in enumerate(FLAG_NAMES.values())}
                  for i, j in enumerate(model.joints)}
        return {"frames_in": self.summary.frames_out, "frames_out": self.summary.frames_out,
                "units_excluded": units, "joint_flags": joints}

    def finish(self) -> None:
        s = self.summary
        # frames received but neither written nor dropped (stopped by --frames/--duration, or an
        # interrupt in the middle of a chunk): by construction, so the counts always balance
        s.unprocessed = s.frames_in - s.frames_out - sum(s.dropped.values())
        s.capture = self._capture_summary()
        s.source_counts = self.source.counts()
        # malformed lines counted after the last written row still count (in source_counts)
        if self._lat:
            lat = np.concatenate(self._lat) * 1e3
            s.latency_ms = {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                            "max": float(lat.max()), "frames": int(len(lat))}
        if self.writer is not None and hasattr(self.writer, "fh"):
            self.writer.fh.flush()

    def latencies_ms(self) -> np.ndarray:
        return np.concatenate(self._lat) * 1e3 if self._lat else np.zeros(0)

    def recent_rate_hz(self) -> float:
        """Frames written per second over the recent chunks."""
        p = self._progress
        if len(p) < 2 or p[-1][0] <= p[0][0]:
            return 0.0
        return (p[-1][1] - p[0][1]) / (p[-1][0] - p[0][0])

    def status_line(self) -> str:
        """One line for a terminal: rate, latest latency, drops."""
        s = self.summary
        lat = 1e3 * float(np.max(self._lat[-1])) if self._lat else 0.0
        return (f"{s.frames_out} frames  {self.recent_rate_hz():7.1f} frames/s  latency {lat:6.2f} ms  "
                f"dropped {sum(s.dropped.values())}  lost {s.missed}  malformed {self.source.counts().get('malformed', 0)}")


def _slice(fr: Frames, a: int, b: int) -> Frames:
    return Frames(fr.time_s[a:b], fr.f_g[a:b], fr.bad[a:b], fr.seq[a:b], fr.arrival_s[a:b])
