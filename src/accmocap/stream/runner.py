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

Per frame the runner does only what a frame needs: the pipeline writes the frame's rows into a
preallocated :class:`~accmocap.io.tables.AnglesBuffer`, and the buffer goes to the writer (and to the
summary's counters) as one table at most every ``flush_interval_s`` (:data:`FLUSH_INTERVAL_S`), when
the source is idle, when it is nearly full, and when the run ends for any reason (end of source, stop,
Ctrl-C, an error): nothing computed is lost short of the process being killed outright (then at most
the last interval's rows).  Listeners (the live view) get every chunk as its own table, as soon as it
is computed.
"""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..capture.pipeline import CapturePipeline, counts_summary, summary_counter
from ..errors import AccmocapError
from ..flags import STREAM_FLAG_NAMES, STREAM_GAP, STREAM_REJECTED_BEFORE, STREAM_UNIT_MISSING  # noqa: F401
from ..flags import flag_names
from ..io.tables import AnglesBuffer, AnglesCsvWriter, AnglesTable, Recording  # noqa: F401 (AnglesCsvWriter re-exported)
from .sources import Frames, Source

__all__ = ["StreamRunner", "StreamSummary", "RowCounter", "FLUSH_INTERVAL_S", "AnglesCsvWriter", "STREAM_GAP", "STREAM_REJECTED_BEFORE",
           "STREAM_UNIT_MISSING", "STREAM_FLAG_NAMES"]

_MAX_MISS = 2 ** 40   # the most frames one gap counts as lost (a larger jump is a corrupt time or counter)

FLUSH_INTERVAL_S = 0.05
"""Default longest time (s) a computed row waits in the runner's buffer before it is written and flushed
to the file while frames keep coming (an idle source, a stop or an error flush at once)."""

_STREAM_COLS = ("stream_flags", "stream_missed")
_LAT_BLOCK = 1024     # latencies binned into the histogram this many at a time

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
            lines.append(f"  latency arrival->computed p50 {lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms, "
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
    record_latencies : keep every frame's latency (:meth:`latencies_ms`; benchmarks).  The summary's
        percentiles come from a fixed-size histogram, so a stream runs in constant memory.
    flush_interval_s : the longest a computed row waits before it is handed to ``writer`` (and the
        file flushed) while frames keep coming; see the module docstring.  0: every chunk at once.
        The latency measured (``latency_ms``) is from a frame's arrival to its angles computed and
        queued for the file; the file has them at most ``flush_interval_s`` later.
    """

    def __init__(self, pipeline: CapturePipeline, source: Source, writer=None, listeners=(), state=None,
                 nominal_rate_hz: float | None = None, max_chunk: int = 512, on_progress=None,
                 record_latencies: bool = False, flush_interval_s: float = FLUSH_INTERVAL_S):
        self.pipeline = pipeline
        self.source = source
        self.writer = writer
        self.listeners = list(listeners)
        self.state = pipeline.init_state() if state is None else state
        self.nominal_dt = None if not nominal_rate_hz else 1.0 / float(nominal_rate_hz)
        self.max_chunk = max(int(max_chunk), 1)
        if not float(flush_interval_s) >= 0:
            raise AccmocapError(f"flush_interval_s must be a number of seconds >= 0, got {flush_interval_s!r}",
                                option="flush_interval_s")
        self.flush_interval_s = float(flush_interval_s)
        self.on_progress = on_progress
        self.summary = StreamSummary(source=source.name)
        self._last_seq = None
        self._last_t = self.state.get("last_time", -np.inf)
        self._dt_samples: list[float] = []
        self._pending_flag = 0
        self.latency = LatencyHistogram()  # latency of the written frames (constant memory)
        self._lat_list: list[np.ndarray] | None = [] if record_latencies else None   # benchmarks only
        self._lat_buf = np.empty(_LAT_BLOCK + self.max_chunk)   # latencies not yet binned
        self._lat_n = 0
        self._last_lat_s = 0.0
        # the rows computed and not yet written: room for two of the largest chunks
        self._rows = AnglesBuffer(max(2 * self.max_chunk, 256))
        self._last_flush = time.perf_counter()
        self._door_checked = False
        self._stop = False
        self._stop_reason = "stopped"
        # the summary's counter, fed one batch of rows per flush and counting each at once (the rows are
        # views of the buffer, which is reused)
        self._counter = RowCounter(summary_counter(pipeline.model).columns)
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
        """Drop repeated/out-of-order frames; return (kept Frames, [[stream_flags, missed], ...] (M, 2),
        missed frames in all, gaps).

        A plain loop over the frames: for the usual chunk of one frame it costs a few microseconds,
        where the vectorised form costs ~30 small numpy calls."""
        n = len(fr)
        t = fr.time_s.tolist()
        seq = fr.seq.tolist()
        rej = fr.rejected.tolist()
        nan_unit = np.isnan(fr.f_g.reshape(n, -1)).any(axis=1).tolist() if n > 1 else [bool(np.isnan(fr.f_g).any())]
        dropped = self.summary.dropped
        last_t, last_seq, pending, nominal = self._last_t, self._last_seq, self._pending_flag, self.nominal_dt
        keep, cols = [], []
        n_missed = gaps = 0
        for i in range(n):
            ti = t[i]
            if not ti > last_t:                       # not after the last accepted frame: drop
                dropped["repeated_time" if ti == last_t else "out_of_order"] += 1
                pending |= STREAM_REJECTED_BEFORE
                continue
            fl = pending | (STREAM_REJECTED_BEFORE if rej[i] else 0)
            pending = 0
            dt = ti - last_t
            if nominal is None and dt != math.inf:
                self._dt_samples.append(dt)
                if len(self._dt_samples) >= 8:
                    nominal = self.nominal_dt = float(np.median(self._dt_samples))
            si = seq[i]
            if si >= 0 and last_seq is not None:
                miss = min(max(si - last_seq - 1, 0), _MAX_MISS)
            elif nominal and dt != math.inf and dt > 1.5 * nominal:
                miss = int(min(round(dt / nominal), _MAX_MISS + 1)) - 1
            else:
                miss = 0
            if miss:
                fl |= STREAM_GAP
                n_missed += miss
                gaps += 1
            if nan_unit[i]:
                fl |= STREAM_UNIT_MISSING
            if si >= 0:
                last_seq = si
            last_t = ti
            keep.append(i)
            cols.append((fl, miss))
        self._last_t, self._last_seq, self._pending_flag = last_t, last_seq, pending
        if len(keep) == n:
            kept = fr
        else:
            idx = np.array(keep, dtype=np.int64)
            kept = Frames(fr.time_s[idx], fr.f_g[idx], fr.bad[idx], fr.seq[idx], fr.arrival_s[idx], fr.rejected[idx],
                          None if fr.omega_radps is None else fr.omega_radps[idx])
        return kept, cols, n_missed, gaps

    # ------------------------------------------------------------------ the loop
    def process(self, fr: Frames) -> AnglesTable | None:
        """Screen one chunk, run the pipeline on it, queue it for the writer; return its table (rows
        reach the writer at the next flush: :meth:`flush`, or the end of :meth:`run`)."""
        self.summary.frames_in += len(fr)
        if len(fr) <= self.max_chunk:
            return self._process(fr, want_table=True)
        from ..capture.pipeline import concat_tables
        parts = [self._process(_slice(fr, a, a + self.max_chunk), want_table=True)
                 for a in range(0, len(fr), self.max_chunk)]
        parts = [t for t in parts if t is not None]
        return concat_tables(parts) if parts else None

    def _process(self, fr: Frames, want_table: bool = False) -> AnglesTable | None:
        s = self.summary
        kept, cols, n_missed, gaps = self._screen(fr)
        n = len(kept)
        if not n:
            return None
        s.missed += n_missed
        s.gaps += gaps
        rec = Recording(kept.time_s, kept.f_g, self.pipeline.model.unit_names, kept.omega_radps)
        if not self._door_checked:
            # units at the door (m/s^2, counts; a unit upside down where the first chunk spans >= 1.5 s)
            from ..calibrate.door import check_at_the_door
            span = float(kept.time_s[-1] - kept.time_s[0]) if n > 1 else 0.0
            check_at_the_door(self.pipeline.model, rec, source=getattr(self.source, "name", "stream"),
                              directions=span >= 1.5)
            self._door_checked = True
        if self.t_first is None:
            self.t_first = float(kept.time_s[0])
        buf = self._rows
        if buf.room < n:
            self.flush()
        a = buf.n
        self.state = self.pipeline.step_into(self.state, rec, buf, kept.bad,
                                             extra=((_STREAM_COLS, cols, np.int64),))
        done = time.perf_counter()
        self._add_latencies(done, kept.arrival_s)
        s.frames_out += n
        self._progress.append((done, s.frames_out))
        table = buf.table(a, a + n, copy=True) if (want_table or self.listeners) else None
        for f in self.listeners:
            f(table)
        if done - self._last_flush >= self.flush_interval_s or buf.room < self.max_chunk:
            self.flush()
        return table

    def flush(self) -> None:
        """Hand the rows computed so far to the writer (one table; the file is then flushed) and to the
        summary's counters."""
        buf = self._rows
        self._last_flush = time.perf_counter()
        if not buf.n:
            return
        table = buf.table()
        try:
            for names, block in buf.groups:
                self._counter.add_block(names, block[:buf.n])
            if self.writer is not None:
                self.writer.write(table)
        finally:
            buf.clear()

    def run(self, max_frames: int | None = None, duration_s: float | None = None) -> StreamSummary:
        """Until the source ends, ``stop()``, Ctrl-C, ``max_frames`` rows or ``duration_s`` seconds of
        data time; returns the summary (also on Ctrl-C, which is re-raised after)."""
        s = self.summary
        t0 = time.perf_counter()
        reason = "end of source"
        interrupted = None
        try:
            for fr in self.source:
                s.frames_in += len(fr)
                if not len(fr):
                    if self._rows.n:
                        self.flush()           # the source is idle: write what is waiting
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
            reason = self._stop_reason if self._stop else "interrupted (Ctrl-C)"
            interrupted = exc
        finally:
            s.wall_s = time.perf_counter() - t0
            s.stop_reason = reason
            self.finish()
        if interrupted is not None:
            raise interrupted
        return s

    def _capture_summary(self) -> dict:
        out = self.summary.frames_out
        return counts_summary(self._counter, self.pipeline.model, frames_in=out, frames_out=out)

    def finish(self) -> None:
        """Write what is still buffered, then settle the summary (``run`` calls it however it ends)."""
        s = self.summary
        try:
            self.flush()
        finally:
            # frames received but neither written nor dropped (stopped by --frames/--duration, or an
            # interrupt in the middle of a chunk): by construction, so the counts always balance
            s.unprocessed = s.frames_in - s.frames_out - sum(s.dropped.values())
            s.capture = self._capture_summary()
            s.source_counts = self.source.counts()
            # malformed lines counted after the last written row still count (in source_counts)
            self._bin_latencies()
            if self.latency.n:
                h = self.latency
                s.latency_ms = {"p50": 1e3 * h.percentile_s(50), "p99": 1e3 * h.percentile_s(99),
                                "max": 1e3 * h.max_s, "frames": int(h.n)}
            if self.writer is not None and hasattr(self.writer, "fh") and not self.writer.fh.closed:
                self.writer.fh.flush()

    def _add_latencies(self, done_s: float, arrival_s: np.ndarray) -> None:
        """Latencies ``done_s - arrival_s`` of one chunk into the preallocated block (binned when full)."""
        n = len(arrival_s)
        a = self._lat_n
        lat = self._lat_buf[a:a + n]
        np.subtract(done_s, arrival_s, out=lat)
        self._last_lat_s = float(lat[0]) if n == 1 else float(lat.max())
        self._lat_n = a + n
        if self._lat_n >= _LAT_BLOCK:
            self._bin_latencies()

    def _bin_latencies(self) -> None:
        n, self._lat_n = self._lat_n, 0
        if not n:
            return
        lat = self._lat_buf[:n]
        self.latency.add(lat)
        if self._lat_list is not None:
            self._lat_list.append(lat.copy())

    def latencies_ms(self) -> np.ndarray:
        """Latency of every frame written so far, ms; only with ``record_latencies=True`` (memory grows
        with the stream: for benchmarks; the summary uses the constant-memory :attr:`latency`)."""
        if self._lat_list is None:
            raise AccmocapError("latencies_ms() needs StreamRunner(record_latencies=True)", option="record_latencies")
        self._bin_latencies()
        return np.concatenate(self._lat_list) * 1e3 if self._lat_list else np.zeros(0)

    def recent_rate_hz(self) -> float:
        """Frames written per second over the recent chunks."""
        p = self._progress
        if len(p) < 2 or p[-1][0] <= p[0][0]:
            return 0.0
        return (p[-1][1] - p[0][1]) / (p[-1][0] - p[0][0])

    def status_line(self) -> str:
        """One line for a terminal: rate, latest latency, drops."""
        s = self.summary
        lat = 1e3 * self._last_lat_s
        return (f"{s.frames_out} frames  {self.recent_rate_hz():7.1f} frames/s  latency {lat:6.2f} ms  "
                f"dropped {sum(s.dropped.values())}  lost {s.missed}  "
                f"malformed {self.source.counts().get('malformed', 0)}")


class RowCounter:
    """The capture summary's counts of bit-field columns (as :class:`~accmocap.flags.FlagCounter`:
    ``counts()`` ``{column: {bit name: samples}}`` and ``seen``), fed whole blocks of rows: a group of
    columns of one family stored as one ``(N, W)`` array is counted with one ``count_nonzero`` per bit
    of the family, whatever W, where a per-column count costs a ``unique`` per column.  The stream
    runner counts its buffer with it at every flush."""

    def __init__(self, columns: dict):
        self.columns = dict(columns)
        self._names = {c: flag_names(f) for c, f in self.columns.items()}
        self._plans: dict[tuple, list] = {}
        self._totals: dict[tuple, np.ndarray] = {}      # (group names, family) -> (W', bits) counts
        self.seen: set[str] = set()

    def _plan(self, names: tuple) -> list:
        plan = self._plans.get(names)
        if plan is None:
            plan = []
            for fam in dict.fromkeys(self.columns[c] for c in names if c in self.columns):
                idx = [i for i, c in enumerate(names) if self.columns.get(c) is fam]
                bits = np.array(list(flag_names(fam)), np.int64)
                cols = tuple(names[i] for i in idx)
                plan.append((None if len(idx) == len(names) else idx, bits, cols))
                self._totals[(cols, fam)] = np.zeros((len(idx), len(bits)), np.int64)
            self._plans[names] = plan
        return plan

    def add_block(self, names: tuple, block: np.ndarray) -> None:
        """Count ``block`` (N, len(names)), the columns ``names`` (columns not counted are skipped)."""
        for idx, bits, cols in self._plan(tuple(names)):
            sub = block if idx is None else block[:, idx]
            if not len(sub):
                continue
            self.seen.update(cols)
            tot = self._totals[(cols, self.columns[cols[0]])]
            for b, bit in enumerate(bits.tolist()):
                tot[:, b] += np.count_nonzero(sub & bit, axis=0)

    def counts(self) -> dict[str, dict[str, int]]:
        out = {c: {name: 0 for name in self._names[c].values()} for c in self.columns}
        for (cols, fam), tot in self._totals.items():
            for c, row in zip(cols, tot.tolist()):
                out[c] = dict(zip(self._names[c].values(), row))
        return out


def _slice(fr: Frames, a: int, b: int) -> Frames:
    return Frames(fr.time_s[a:b], fr.f_g[a:b], fr.bad[a:b], fr.seq[a:b], fr.arrival_s[a:b], fr.rejected[a:b],
                  None if fr.omega_radps is None else fr.omega_radps[a:b])


class LatencyHistogram:
    """Latencies in constant memory: counts in log-spaced bins from 1 us to 1000 s (200 bins per
    decade, so a percentile is within 1.2 % of the true value), plus the exact maximum."""

    LO_S, DECADES, PER_DECADE = 1e-6, 9, 200

    def __init__(self):
        self.counts = np.zeros(self.DECADES * self.PER_DECADE + 2, np.int64)   # [under, bins..., over]
        self.n = 0
        self.max_s = 0.0

    def add(self, lat_s: np.ndarray) -> None:
        lat = np.asarray(lat_s, float)
        if not len(lat):
            return
        with np.errstate(divide="ignore", invalid="ignore"):
            pos = np.floor(np.log10(np.maximum(lat, 1e-300) / self.LO_S) * self.PER_DECADE) + 1
        idx = np.clip(np.nan_to_num(pos, nan=0.0), 0, len(self.counts) - 1).astype(np.int64)
        self.counts += np.bincount(idx, minlength=len(self.counts))
        self.n += len(lat)
        self.max_s = max(self.max_s, float(np.nanmax(lat)))

    def percentile_s(self, p: float) -> float:
        """The ``p``-th percentile (0-100), seconds: the geometric centre of the bin that holds it."""
        if not self.n:
            return float("nan")
        k = int(np.searchsorted(np.cumsum(self.counts), max(np.ceil(p / 100 * self.n), 1)))
        if k == 0:
            return self.LO_S
        if k == len(self.counts) - 1:
            return self.max_s
        return min(self.LO_S * 10 ** ((k - 0.5) / self.PER_DECADE), self.max_s)
