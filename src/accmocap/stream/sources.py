"""Live sources, one interface: an iterator of :class:`Frames` chunks.

Every source yields chunks of N >= 0 frames (an empty chunk is a heartbeat: nothing arrived within
the source's poll interval, so the runner can check its stop conditions).  A chunk carries

* ``time_s`` (N,) the sender's timestamps, seconds;
* ``f_g`` (N, K, 3) readings in g in each unit's frame (NaN = missing, e.g. a unit that stopped);
* ``bad`` (N, K) bool, samples the sender flagged bad;
* ``seq`` (N,) int frame counters from the sender, -1 where it sends none;
* ``arrival_s`` (N,) ``time.perf_counter()`` when each frame arrived (for latency);
* ``rejected`` (N,) int, malformed lines the source skipped just before each frame;
* ``omega_radps`` (N, K, 3) or None: gyroscope readings in rad/s in each unit's frame (NaN for a
  unit without a gyroscope or a missing value); None when the source sends none.

Text sources (serial, UDP, stdin, files) parse the line protocol of
:mod:`accmocap.stream.protocol`; their ``counts()`` say how many lines were malformed and why.
Ordering, gaps and repeats are the runner's job (:mod:`accmocap.stream.runner`), the same for all.
"""

from __future__ import annotations

import collections
import math
import os
import select
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputFileError, SourceError
from ..model.body import BodyModel
from .protocol import LineParser

_MAX_LINE = 1 << 16   # bytes without a newline before the input is called malformed

__all__ = ["Frames", "Source", "LineSource", "PipeSource", "SerialSource", "UDPSource", "FileSource", "SimSource",
           "open_source"]


@dataclass
class Frames:
    """A chunk of frames from a source (see the module docstring for shapes and units)."""

    time_s: np.ndarray
    f_g: np.ndarray
    bad: np.ndarray
    seq: np.ndarray
    arrival_s: np.ndarray
    rejected: np.ndarray | None = None
    omega_radps: np.ndarray | None = None

    def __post_init__(self):
        if self.rejected is None:
            self.rejected = np.zeros(len(self.time_s), np.int64)

    def __len__(self):
        return len(self.time_s)

    @classmethod
    def empty(cls, k: int) -> "Frames":
        return cls(np.zeros(0), np.zeros((0, k, 3)), np.zeros((0, k), bool), np.zeros(0, np.int64), np.zeros(0))


class Source:
    """Base class: iterate to get :class:`Frames`; ``close()`` releases the device; ``counts()``."""

    name = "source"
    realtime = True    # frames arrive at the sender's pace (False: replayed as fast as possible)

    def __init__(self, model: BodyModel):
        self.model = model
        self.k = len(model.units)

    def __iter__(self):  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:
        pass

    def counts(self) -> dict:
        return {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _LineMixin:
    """Turns parsed lines into Frames."""

    max_line = _MAX_LINE   # bytes without a newline before the input is called malformed

    def _split(self, buf: bytes):
        """Complete lines of ``buf`` and the incomplete rest; over-long lines are rejected (counted)."""
        *lines, rest = buf.split(b"\n")
        long = [ln for ln in lines if len(ln) > self.max_line]
        if len(rest) > self.max_line:
            long.append(rest)
            rest = b""
        for ln in long:
            self.parser.lines += 1
            self.parser.reject(f"no end of line in {len(ln)} bytes (wrong baud rate, or not the line protocol?)")
        if long:
            lines = [ln for ln in lines if len(ln) <= self.max_line]
        return lines, rest

    def counts(self) -> dict:
        return self.parser.counts()

    def _batches(self, lines, batch: int, pace=None):
        """Frames of up to ``batch`` parsed lines each (the rest at the end); a line the parser
        rejects is skipped (the parser counts it).  ``pace(p)``, if given, runs before each parsed
        line is taken (real-time replay waits there)."""
        parsed, arrival = [], []
        parse = self.parser.parse
        for line in lines:
            p = parse(line)
            if p is None:
                continue
            if pace is not None:
                pace(p)
            parsed.append(p)
            arrival.append(time.perf_counter())
            if len(parsed) >= batch:
                yield self._frames(parsed, arrival)
                parsed, arrival = [], []
        if parsed:
            yield self._frames(parsed, arrival)

    def _frames(self, parsed: list, arrival: list) -> Frames:
        n, k = len(parsed), self.k
        if n == 1 and parsed[0].gyro_radps is None:
            # one frame, the usual live case: a handful of small arrays, no generator per field
            p = parsed[0]
            mask = p.bad_mask
            bad = np.zeros((1, k), bool)
            if mask:
                bad[0] = (mask >> np.arange(k)) & 1 > 0
            return Frames(np.array([p.time_s], float), np.array(p.values_g, float).reshape(1, k, 3), bad,
                          np.array([-1 if p.seq is None else p.seq], np.int64), np.array(arrival, float),
                          np.array([p.rejected], np.int64))
        t = np.fromiter((p.time_s for p in parsed), float, n)
        f = np.array([p.values_g for p in parsed], float).reshape(n, k, 3)
        seq = np.fromiter((-1 if p.seq is None else p.seq for p in parsed), np.int64, n)
        masks = np.fromiter((p.bad_mask for p in parsed), np.int64, n)
        bad = (masks[:, None] >> np.arange(k)[None, :]) & 1 > 0
        rej = np.fromiter((p.rejected for p in parsed), np.int64, n)
        om = None
        if any(p.gyro_radps is not None for p in parsed):
            nan3k = [float("nan")] * (3 * k)
            om = np.array([nan3k if p.gyro_radps is None else p.gyro_radps for p in parsed], float).reshape(n, k, 3)
        return Frames(t, f, bad, seq, np.asarray(arrival, float), rej, om)


class LineSource(_LineMixin, Source):
    """Protocol lines from any iterable of str/bytes lines (a file object, ``sys.stdin``, a list).

    ``batch``: the most lines parsed into one chunk (1 for live input: no waiting for more).
    """

    def __init__(self, model: BodyModel, lines, name: str = "lines", batch: int = 1, realtime: bool = True,
                 layout: str | None = None):
        super().__init__(model)
        self.lines = lines
        self.name = name
        self.batch = max(int(batch), 1)
        self.realtime = realtime
        self.parser = LineParser(model, name, layout)

    def __iter__(self):
        yield from self._batches(self.lines, self.batch)


class PipeSource(_LineMixin, Source):
    """Protocol lines from a pipe or terminal file descriptor (stdin): reads what is waiting, so a
    backlog becomes one chunk, and yields a heartbeat every ``poll_s`` when nothing comes."""

    def __init__(self, model: BodyModel, fd: int, name: str = "stdin", poll_s: float = 0.1,
                 layout: str | None = None):
        super().__init__(model)
        self.fd = fd
        self.name = name
        self.poll_s = poll_s
        self.parser = LineParser(model, name, layout)

    def __iter__(self):
        parse = self.parser.parse
        buf = b""
        while True:
            ready, _, _ = select.select([self.fd], [], [], self.poll_s)
            if not ready:
                yield Frames.empty(self.k)
                continue
            data = os.read(self.fd, 1 << 16)
            now = time.perf_counter()
            if not data:        # end of input
                if buf.strip():
                    p = parse(buf)
                    if p is not None:
                        yield self._frames([p], [now])
                return
            buf += data
            lines, buf = self._split(buf)
            parsed = [p for p in map(parse, lines) if p is not None]
            if parsed:
                yield self._frames(parsed, [now] * len(parsed))


class SerialSource(_LineMixin, Source):
    """A serial port (pyserial) sending protocol lines.  ``port`` is a device (``/dev/ttyACM0``,
    ``COM3``) or any pyserial URL (``loop://``, ``socket://host:port``, ``rfc2217://...``)."""

    def __init__(self, model: BodyModel, port: str, baud: int = 115200, poll_s: float = 0.1, serial_port=None,
                 layout: str | None = None):
        super().__init__(model)
        self.name = f"serial:{port}"
        self.parser = LineParser(model, self.name, layout)
        if serial_port is not None:
            self.port = serial_port
        else:
            from .._optional import require
            serial = require("serial", "pyserial", "live", "a serial source")
            if not 1 <= int(baud) <= 10_000_000:
                raise SourceError(f"serial baud rate {baud} is outside 1 to 10000000; e.g. serial:{port}:115200")
            try:
                self.port = serial.serial_for_url(port, baudrate=int(baud), timeout=poll_s)
            except (serial.SerialException, ValueError) as exc:
                raise SourceError(f"cannot open serial port '{port}' at {baud} baud: {exc}. Check the device "
                                  "name (ls /dev/tty*), that nothing else holds it, and your permissions "
                                  "(the 'dialout' group)") from None

    def __iter__(self):
        parse = self.parser.parse
        buf = b""
        while True:
            try:
                data = self.port.read(max(1, self.port.in_waiting))
            except Exception as exc:  # pyserial raises SerialException / OSError when unplugged
                raise SourceError(f"{self.name}: read failed ({exc}); was the device unplugged?") from None
            if not data:
                yield Frames.empty(self.k)
                continue
            now = time.perf_counter()
            buf += data
            lines, buf = self._split(buf)
            parsed = [p for p in map(parse, lines) if p is not None]
            if parsed:
                yield self._frames(parsed, [now] * len(parsed))

    def close(self) -> None:
        self.port.close()


class UDPSource(_LineMixin, Source):
    """UDP datagrams, each holding one or more protocol lines.  ``port`` 0 picks a free port
    (see :attr:`address`)."""

    def __init__(self, model: BodyModel, host: str = "127.0.0.1", port: int = 0, poll_s: float = 0.1,
                 layout: str | None = None):
        super().__init__(model)
        if not 0 <= int(port) <= 65535:
            raise SourceError(f"UDP port {port} is outside 0 to 65535; e.g. udp:127.0.0.1:9000")
        self.parser = LineParser(model, f"udp:{host}:{port}", layout)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, int(port)))
        except (OSError, OverflowError, UnicodeError) as exc:
            self.sock.close()
            raise SourceError(f"cannot listen on UDP {host}:{port}: {getattr(exc, 'strerror', None) or exc}; "
                              "pick another port or check the address") from None
        self.sock.settimeout(poll_s)
        self.address = self.sock.getsockname()
        self.name = f"udp:{self.address[0]}:{self.address[1]}"
        self.parser.source = self.name
        self.datagrams = 0

    def __iter__(self):
        parse = self.parser.parse
        while True:
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                yield Frames.empty(self.k)
                continue
            except OSError:
                return  # closed
            now = time.perf_counter()
            self.datagrams += 1
            datagrams = [data]
            # take what else is queued now as the same chunk (less overhead per frame when frames pile up)
            while len(datagrams) < 256 and select.select([self.sock], [], [], 0)[0]:
                try:
                    datagrams.append(self.sock.recv(65536))
                except OSError:
                    break
                self.datagrams += 1
            parsed = [p for d in datagrams for p in map(parse, d.split(b"\n")) if p is not None]
            if parsed:
                yield self._frames(parsed, [now] * len(parsed))

    def close(self) -> None:
        self.sock.close()

    def counts(self) -> dict:
        return dict(self.parser.counts(), datagrams=self.datagrams)


class FileSource(_LineMixin, Source):
    """A recording file (recording CSV or protocol lines), replayed as fast as possible (chunks of
    ``batch`` frames) or, with ``realtime``, one frame at a time at the pace of its timestamps."""

    def __init__(self, model: BodyModel, path: str | Path, realtime: bool = False, batch: int = 256,
                 speed: float = 1.0, layout: str | None = None):
        super().__init__(model)
        self.path = Path(path)
        if not self.path.exists():
            raise InputFileError(f"recording '{self.path}' does not exist")
        if self.path.is_dir():
            raise InputFileError(f"recording '{self.path}' is a folder, not a file")
        self.name = str(self.path)
        self.parser = LineParser(model, self.name, layout)
        self.realtime = bool(realtime)
        self.batch = 1 if realtime else max(int(batch), 1)
        self.speed = float(speed)

    def __iter__(self):
        start = []          # (wall clock, data time) of the first line, when replaying in real time

        def pace(p):
            if not start:
                start.append((time.perf_counter(), p.time_s))
            (t_wall0, t_data0), = start
            wait = t_wall0 + (p.time_s - t_data0) / self.speed - time.perf_counter()
            if wait > 0:
                time.sleep(wait)

        try:
            fh = open(self.path, "rb")
        except OSError as exc:
            raise InputFileError(f"cannot read recording '{self.path}': {exc.strerror}") from None
        with fh:
            yield from self._batches(fh, self.batch, pace if self.realtime else None)


class SimSource(Source):
    """The simulator as a live source: ``motion`` on ``model`` with sensor errors, generated in blocks
    of ``block_s`` seconds, one frame at a time at ``rate_hz`` (real time unless ``realtime=False``).

    Unit errors (bias, scale, misalignment) are drawn once from ``seed``; noise continues from block
    to block.  ``start_s``: time of the first frame (to continue a resumed stream).  ``duration_s``
    None: endless.  The true angles of the last ``keep_truth`` chunks sent are kept in
    :attr:`truth` ((t, q_rad) pairs) for checks.
    """

    def __init__(self, model: BodyModel, motion: str = "swing", rate_hz: float = 100.0, realtime: bool = True,
                 duration_s: float | None = None, errors=None, seed: int = 0, block_s: float = 1.0,
                 batch: int = 1, start_s: float = 0.0, keep_truth: int = 1000):
        super().__init__(model)
        from ..simulate import REALISTIC
        from ..motions import make_motion
        self.motion_name = motion
        self.motion = make_motion(motion, model)
        if not (math.isfinite(rate_hz) and 0 < rate_hz <= 1e6):
            raise SourceError(f"simulator rate must be a number of Hz above 0 and at most 1e6, got {rate_hz}")
        if duration_s is not None and not (math.isfinite(duration_s) and duration_s >= 0):
            raise SourceError(f"simulator duration must be a finite number of seconds >= 0, got {duration_s}")
        self.rate_hz = float(rate_hz)
        self.realtime = bool(realtime)
        self.duration_s = duration_s
        self.rng = np.random.default_rng(seed)
        em = REALISTIC if errors is None else errors
        self.unit_errors = em.draw(self.k, self.rng) if hasattr(em, "draw") else list(em)
        self.block = max(int(round(block_s * self.rate_hz)), 1)
        self.batch = 1 if realtime else max(int(batch), 1)
        self.name = f"sim:{motion}"
        self.truth: collections.deque = collections.deque(maxlen=keep_truth)
        self.sent = 0
        self.first = int(np.ceil(start_s * self.rate_hz - 1e-9))   # frame index of the first frame (resume)

    def _block(self, start: int, n: int):
        from ..simulate import simulate
        from ..simulate.motions import Motion

        base, t0 = self.motion, start / self.rate_hz

        class _Shifted(Motion):
            ndof = base.ndof

            def evaluate(self, t_s):
                return base.evaluate(np.asarray(t_s, float) + t0)

            def root(self, t_s):
                r = base.root(np.asarray(t_s, float) + t0)
                return r

        sim = simulate(self.model, _Shifted(), duration_s=n / self.rate_hz, rate_hz=self.rate_hz,
                       errors=self.unit_errors, seed=int(self.rng.integers(2 ** 63)))
        # times as start + i over the rate, the same as a recording of the whole run
        t = (start + np.arange(len(sim.recording))) / self.rate_hz
        return t, sim.recording.f_g, sim.truth.q_rad

    def __iter__(self):
        total = None if self.duration_s is None else max(int(round(self.duration_s * self.rate_hz)), 0)
        if total is not None:
            total += self.first
        start = self.first
        t_wall0 = None
        while total is None or start < total:
            n = self.block if total is None else min(self.block, total - start)
            t, f, q = self._block(start, n)
            for i in range(0, n, self.batch):
                j = min(i + self.batch, n)
                if self.realtime:
                    if t_wall0 is None:
                        t_wall0 = time.perf_counter() - t[i]
                    wait = t_wall0 + t[i] - time.perf_counter()
                    if wait > 0:
                        time.sleep(wait)
                now = time.perf_counter()
                self.truth.append((t[i:j], q[i:j]))
                self.sent += j - i
                yield Frames(t[i:j], f[i:j], np.zeros((j - i, self.k), bool), np.arange(start + i, start + j),
                             np.full(j - i, now))
            start += n

    def counts(self) -> dict:
        return {"simulated": self.sent}


def open_source(spec: str, model: BodyModel, *, realtime: bool | None = None, rate_hz: float = 100.0,
                seed: int = 0, stdin=None, after_s: float | None = None, layout: str | None = None) -> Source:
    """A source from its command-line spelling.

    ``PATH`` (a recording CSV or a file of protocol lines), ``serial:PORT[:BAUD]``,
    ``udp:HOST:PORT``, ``-`` (stdin), ``sim:MOTION`` (e.g. ``sim:arm-swing``).  ``realtime`` None:
    files replay as fast as possible, the simulator runs in real time.  ``after_s``: the last time
    already processed (a resumed stream); the simulator continues after it.  ``layout``: the line
    layout of a text source (``t``, ``seq,t``, ``seq,t,bad``; default: a header line or the first
    data line fixes it, see :mod:`accmocap.stream.protocol`).
    """
    s = str(spec)
    if s == "-":
        stream = stdin if stdin is not None else getattr(sys.stdin, "buffer", sys.stdin)
        try:
            fd = stream.fileno()
            select.select([fd], [], [], 0)
        except (AttributeError, OSError, ValueError, __import__("io").UnsupportedOperation):
            return LineSource(model, stream, name="stdin", batch=1, layout=layout)   # not a real file (tests)
        return PipeSource(model, fd, name="stdin", layout=layout)
    kind, sep, rest = s.partition(":")
    if sep and kind == "sim":
        if not rest:
            raise SourceError("source 'sim:' needs a motion, e.g. sim:arm-swing or sim:swing")
        start = 0.0 if after_s is None or not np.isfinite(after_s) else after_s + 1.0 / rate_hz
        return SimSource(model, rest, rate_hz=rate_hz, realtime=True if realtime is None else realtime, seed=seed,
                         start_s=start)
    if sep and kind == "serial":
        if not rest:
            raise SourceError("source 'serial:' needs a port, e.g. serial:/dev/ttyACM0:115200")
        port, baud = rest, 115200
        head, sep2, tail = rest.rpartition(":")
        if sep2 and tail.isascii() and tail.isdigit() and head:
            port, baud = head, int(tail)
        return SerialSource(model, port, baud, layout=layout)
    if sep and kind == "udp":
        host, sep2, port = rest.rpartition(":")
        if not sep2 or not port.isdigit() or not host:
            raise SourceError(f"source '{s}': expected udp:HOST:PORT, e.g. udp:127.0.0.1:9000")
        if not port.isascii():
            raise SourceError(f"source '{s}': the port must be ASCII digits, e.g. udp:127.0.0.1:9000")
        return UDPSource(model, host, int(port), layout=layout)
    p = Path(s)
    if not p.exists():
        raise SourceError(f"source '{s}' is not an existing recording file and not one of: -, serial:PORT[:BAUD], "
                          "udp:HOST:PORT, sim:MOTION")
    return FileSource(model, p, realtime=bool(realtime), layout=layout)
