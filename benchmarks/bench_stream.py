"""Streaming latency and throughput (a benchmark, not a test).

Latency: from a frame's arrival (its protocol line is available to the program) to its angles
computed and queued for angles.csv (the runner writes and flushes its buffer at most every
``flush_interval_s``, 50 ms by default; the file latency, arrival -> written and flushed, is printed
too), for the ``arm`` preset and the 15-segment ``fullbody`` preset (two units per segment), frames
processed one at a time as they come.  Throughput: frames per second sustained (a) one frame at a
time and (b) when frames queue up faster than they are processed, so that the runner takes the
queued frames as one chunk (``--chunk`` frames).

Where the time goes: the method's own ``step`` is timed apart (its mean per frame), and the same
stream is run once more with a stub method that returns fixed arrays of the right shapes at no
cost, which measures everything around the method (source parsing, runner, pipeline, writing).

The baseline, measured in the same run on the same lines, is a bare loop that parses each line
and writes (and flushes) one CSV row of the same width: what any streaming tool must pay.

    PYTHONPATH=src python benchmarks/bench_stream.py [--frames 1500] [--chunk 32]

Targets (issue 17): p99 < 0.5 ms (arm), p99 < 2 ms (fullbody), >= 1000 frames/s sustained (fullbody),
one frame per read.
"""

from __future__ import annotations

import argparse
import gc
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import accmocap as am
from accmocap.capture import CapturePipeline
from accmocap.stream import AnglesCsvWriter, LineParser, Source, StreamRunner, format_line
from accmocap.stream.runner import FLUSH_INTERVAL_S
from accmocap.stream.sources import LineSource


class _ArrivingLines(Source):
    """Protocol lines that 'arrive' back to back: each frame's arrival time is taken just before its
    line is parsed; ``chunk`` > 1 hands over that many queued lines at once."""

    def __init__(self, model, lines, chunk=1):
        super().__init__(model)
        self.name = "bench"
        self.lines = lines
        self.chunk = chunk
        self.parser = LineParser(model, "bench")
        self._mk = LineSource(model, [], name="bench")
        self.cpu_arrival: list[float] = []   # thread CPU time at each chunk's arrival
        self.arrival: list[float] = []       # perf_counter at each frame's arrival

    def __iter__(self):
        parse = self.parser.parse
        for a in range(0, len(self.lines), self.chunk):
            self.cpu_arrival.append(time.thread_time())
            arrival = [time.perf_counter()] * len(self.lines[a:a + self.chunk])
            self.arrival += arrival
            parsed = [parse(ln) for ln in self.lines[a:a + self.chunk]]
            yield self._mk._frames(parsed, arrival)

    def counts(self):
        return self.parser.counts()


def _lines(model, motion, n, rate_hz=100.0):
    sim = am.simulate(model, am.make_motion(motion, model), duration_s=n / rate_hz, rate_hz=rate_hz,
                      errors=am.REALISTIC, seed=0)
    rec = sim.recording
    return [format_line(t, f.ravel(), seq=i) for i, (t, f) in enumerate(zip(rec.time_s, rec.f_g))]


def _baseline(model, lines, path, width):
    """Parse each line, write one row of ``width`` numbers, flush; per-frame times (ms)."""
    parser = LineParser(model, "baseline")
    row = ",".join(["%.6f"] * width) + "\n"
    lat = np.empty(len(lines))
    with open(path, "w") as fh:
        t0 = time.perf_counter()
        for i, ln in enumerate(lines):
            a = time.perf_counter()
            p = parser.parse(ln)
            vals = (p.time_s, *p.values_g)
            fh.write(row % (vals * (width // len(vals) + 1))[:width])
            fh.flush()
            lat[i] = time.perf_counter() - a
        wall = time.perf_counter() - t0
    return lat * 1e3, len(lines) / wall


class _StubMethod:
    """Returns fixed arrays of the gravity method's shapes at no cost: a stream with it measures
    everything around the method."""

    name = "stub"
    state_read_only = True

    def __init__(self, model):
        self.model = model
        self._out = {}

    def init_state(self):
        return {}

    def step(self, state, time_s, f_g, valid):
        from accmocap.methods import MethodOutput
        n = len(time_s)
        out = self._out.get(n)
        if out is None:
            d, j = self.model.ndof, len(self.model.joints)
            out = self._out[n] = MethodOutput(np.full((n, d), 0.1), np.full((n, d), 0.01), np.zeros((n, j), np.int64))
        return out, state


def _stream(model, method, lines, path, chunk, stub=False):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipe = CapturePipeline(model, method=method)
    if stub:
        pipe.method = _StubMethod(model)
    w = AnglesCsvWriter(path)
    written: list[tuple[float, int]] = []      # (perf_counter after each write + flush, rows)
    write = w.write

    def timed_write(table):
        write(table)
        written.append((time.perf_counter(), len(table)))
    w.write = timed_write
    method_s = [0.0]
    mstep = pipe.method.step

    def timed_step(*a, **k):
        t = time.thread_time()       # CPU time, as the per-frame CPU figures it is compared with
        try:
            return mstep(*a, **k)
        finally:
            method_s[0] += time.thread_time() - t
    pipe.method.step = timed_step
    src = _ArrivingLines(model, lines, chunk)
    cpu_done: list[float] = []
    runner = StreamRunner(pipe, src, writer=w, record_latencies=True)
    # thread CPU time from arrival to the chunk's rows computed and queued, which leaves out the time the
    # operating system gave to other processes (the machine is shared); no listener (the live view's
    # path costs one table per chunk)
    process = runner._process

    def timed_process(fr, *a, **k):
        r = process(fr, *a, **k)
        cpu_done.append(time.thread_time())
        return r
    runner._process = timed_process
    t0, c0 = time.perf_counter(), time.process_time()
    s = runner.run()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    w.close()
    assert s.frames_out == len(lines), s.format()
    cpu_lat = (np.array(cpu_done) - np.array(src.cpu_arrival[:len(cpu_done)])) * 1e3
    t_written = np.repeat([t for t, _ in written], [n for _, n in written])
    file_lat = (t_written - np.array(src.arrival[:len(t_written)])) * 1e3
    return {"lat": runner.latencies_ms(), "fps": len(lines) / wall, "method": pipe.method.name,
            "cpu_ms": cpu / len(lines) * 1e3, "share": cpu / wall, "cpu_lat": cpu_lat, "file_lat": file_lat,
            "method_ms": method_s[0] / len(lines) * 1e3}


_SENDER = r"""
import socket, sys, time
port, rate, path = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
lines = open(path, "rb").read().splitlines()
tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
t0 = time.perf_counter() + 0.2
for i, ln in enumerate(lines):
    while time.perf_counter() < t0 + i / rate:
        pass
    tx.sendto(ln, ("127.0.0.1", port))
"""


def _udp_paced(model, method, lines, rate_hz, tmp):
    """A sender process paces datagrams (one frame each) at ``rate_hz`` to a UDPSource on 127.0.0.1;
    the runner takes what has queued as one chunk.  Returns (latencies ms, frames/s, summary)."""
    import subprocess
    import sys
    from accmocap.stream import UDPSource
    path = Path(tmp) / "lines.txt"
    path.write_text("\n".join(lines) + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipe = CapturePipeline(model, method=method)
    src = UDPSource(model, "127.0.0.1", 0)
    src.sock.setsockopt(__import__("socket").SOL_SOCKET, __import__("socket").SO_RCVBUF, 1 << 22)
    w = AnglesCsvWriter(Path(tmp) / "udp.csv")
    written: list[tuple[float, int]] = []
    runner = StreamRunner(pipe, src, writer=w, record_latencies=True)
    process = runner._process

    def timed_process(fr, *a, **k):
        n0 = runner.summary.frames_out
        r = process(fr, *a, **k)
        if runner.summary.frames_out > n0:
            written.append((time.perf_counter(), runner.summary.frames_out - n0))
        return r
    runner._process = timed_process
    sender = subprocess.Popen([sys.executable, "-c", _SENDER, str(src.address[1]), str(rate_hz), str(path)])
    try:
        # the last frames may be lost in transit (UDP): stop when the sender is done and the queue is empty
        done = {"t": None}

        def stop_when_idle(r):
            if sender.poll() is not None:
                done["t"] = done["t"] or time.perf_counter()
                if time.perf_counter() - done["t"] > 0.3:
                    r.stop("sender finished")
        runner.on_progress = stop_when_idle
        s = runner.run(max_frames=len(lines))
    finally:
        sender.wait(30)
        src.close()
        w.close()
    lat = runner.latencies_ms()
    # frames/s from the first written chunk to the last (the sender's start-up and the idle tail left out)
    (t_a, n_a), (t_b, _) = written[0], written[-1]
    return lat, (s.frames_out - n_a) / (t_b - t_a), s


def step_cpu_ms(name, motion, frames=400):
    """CPU time (ms) of one ``CapturePipeline.step`` on one frame, the mean over ``frames`` frames, and of
    the method's own ``step`` within it."""
    m = am.load_model(name)
    sim = am.simulate(m, am.make_motion(motion, m), duration_s=frames / 100.0, errors=am.REALISTIC, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipe = CapturePipeline(m, method="gravity")
    chunks = [sim.recording.slice(i, i + 1) for i in range(frames)]
    mstep = pipe.method.step
    inner = [0.0]

    def timed(*a, **k):
        c = time.thread_time()
        try:
            return mstep(*a, **k)
        finally:
            inner[0] += time.thread_time() - c
    pipe.method.step = timed
    state = pipe.init_state()
    c0 = time.thread_time()
    for c in chunks:
        _, state = pipe.step(state, c)
    return (time.thread_time() - c0) / frames * 1e3, inner[0] / frames * 1e3


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1500, help="frames per case")
    ap.add_argument("--chunk", type=int, default=32, help="frames per chunk when frames queue up")
    ap.add_argument("--method", default="gravity", help="capture method (gravity: the only one that needs no "
                                                        "gyroscope or model fit; see docs/streaming.md)")
    ap.add_argument("--udp-rate", type=float, default=1000.0, help="frames/s the UDP sender paces (fullbody)")
    ap.add_argument("--udp-seconds", type=float, default=2.0, help="seconds the UDP sender runs")
    ap.add_argument("--json", default=None, help="also write the figures here")
    ap.add_argument("--step-only", action="store_true",
                    help="only the CPU time of CapturePipeline.step per single frame (to compare code versions)")
    args = ap.parse_args(argv)
    if args.step_only:
        for name, motion in (("arm", "arm-swing"), ("fullbody", "swing")):
            total, method = step_cpu_ms(name, motion)
            print(f"{name}: CapturePipeline.step on one frame: {total:.3f} ms CPU, of which the method's own "
                  f"step {method:.3f} ms, the pipeline around it {total - method:.3f} ms")
        return
    results = {}
    targets = {"arm": 0.5, "fullbody": 2.0}
    with tempfile.TemporaryDirectory() as tmp:
        for name, motion in (("arm", "arm-swing"), ("fullbody", "swing")):
            m = am.load_model(name)
            lines = _lines(m, motion, args.frames)
            width = 1 + m.ndof + 2 * len(m.joints) + len(m.units)
            gc.collect()
            base_lat, base_fps = _baseline(m, lines, Path(tmp) / "base.csv", width)
            _stream(m, args.method, lines[:100], Path(tmp) / "warm.csv", 1)        # warm-up
            one = _stream(m, args.method, lines, Path(tmp) / "a1.csv", 1)
            ch = _stream(m, args.method, lines, Path(tmp) / "ac.csv", args.chunk)
            stub = _stream(m, args.method, lines, Path(tmp) / "as.csv", 1, stub=True)
            lat, cpu_lat = one["lat"], one["cpu_lat"]
            pct = lambda x, q: float(np.percentile(x, q))   # noqa: E731
            r = {"model": name, "segments": len(m.segments), "units": len(m.units), "dof": m.ndof,
                 "method": one["method"], "frames": len(lines), "flush_interval_s": FLUSH_INTERVAL_S,
                 "latency_p50_ms": pct(lat, 50), "latency_p99_ms": pct(lat, 99), "latency_max_ms": float(lat.max()),
                 "cpu_latency_p50_ms": pct(cpu_lat, 50), "cpu_latency_p99_ms": pct(cpu_lat, 99),
                 "file_latency_p50_ms": pct(one["file_lat"], 50), "file_latency_p99_ms": pct(one["file_lat"], 99),
                 "cpu_ms_per_frame_one_at_a_time": one["cpu_ms"], "method_ms_per_frame": one["method_ms"],
                 "around_method_ms_per_frame": one["cpu_ms"] - one["method_ms"],
                 f"cpu_ms_per_frame_chunks_of_{args.chunk}": ch["cpu_ms"], "cpu_share": one["share"],
                 "fps_one_at_a_time": one["fps"], f"fps_chunks_of_{args.chunk}": ch["fps"],
                 "stub_latency_p50_ms": pct(stub["lat"], 50), "stub_latency_p99_ms": pct(stub["lat"], 99),
                 "stub_cpu_latency_p99_ms": pct(stub["cpu_lat"], 99), "stub_cpu_ms_per_frame": stub["cpu_ms"],
                 "stub_fps_one_at_a_time": stub["fps"],
                 "baseline_p50_ms": pct(base_lat, 50), "baseline_p99_ms": pct(base_lat, 99), "baseline_fps": base_fps}
            results[name] = r
            ok_lat = "meets" if r["latency_p99_ms"] < targets[name] else "MISSES"
            print(f"{name}: {len(m.segments)} segments, {len(m.units)} units, {m.ndof} DOF, method '{one['method']}', "
                  f"{len(lines)} frames")
            print(f"  latency arrival->computed p50 {r['latency_p50_ms']:.3f} ms  p99 {r['latency_p99_ms']:.3f} ms  "
                  f"max {r['latency_max_ms']:.3f} ms  ({ok_lat} the p99 < {targets[name]:g} ms target)")
            print(f"  the same in CPU time      p50 {r['cpu_latency_p50_ms']:.3f} ms  "
                  f"p99 {r['cpu_latency_p99_ms']:.3f} ms"
                  f"  (without the time other processes had the core)")
            print(f"  arrival->in angles.csv    p50 {r['file_latency_p50_ms']:.3f} ms  "
                  f"p99 {r['file_latency_p99_ms']:.3f} ms  (rows written and flushed at most every "
                  f"{1e3 * FLUSH_INTERVAL_S:g} ms)")
            print(f"  baseline parse+write      p50 {r['baseline_p50_ms']:.3f} ms  p99 {r['baseline_p99_ms']:.3f} ms"
                  f"  -> stream/baseline p50 x{r['latency_p50_ms'] / r['baseline_p50_ms']:.1f}, "
                  f"p99 x{r['latency_p99_ms'] / r['baseline_p99_ms']:.1f}")
            print(f"  CPU time per frame {one['cpu_ms']:.3f} ms one at a time (the method's own step "
                  f"{one['method_ms']:.3f} ms, everything around it {r['around_method_ms_per_frame']:.3f} ms), "
                  f"{ch['cpu_ms']:.3f} ms in chunks of {args.chunk}; this process got {100 * one['share']:.0f} % "
                  f"of a core while streaming (the rest: other load)")
            print(f"  sustained: {one['fps']:.0f} frames/s one at a time, {ch['fps']:.0f} frames/s in chunks of "
                  f"{args.chunk}; baseline {base_fps:.0f} frames/s (ratios {one['fps'] / base_fps:.3f}, "
                  f"{ch['fps'] / base_fps:.3f})")
            print(f"  with a stub method (fixed output, no cost): latency p50 {r['stub_latency_p50_ms']:.3f} ms  "
                  f"p99 {r['stub_latency_p99_ms']:.3f} ms (CPU p99 {r['stub_cpu_latency_p99_ms']:.3f} ms), "
                  f"{stub['cpu_ms']:.3f} ms CPU per frame, {stub['fps']:.0f} frames/s one at a time")
        m = am.load_model("fullbody")
        rate = args.udp_rate
        lines = _lines(m, "swing", int(rate * args.udp_seconds), rate_hz=rate)
        lat, fps, s = _udp_paced(m, args.method, lines, rate, tmp)
        results["fullbody_udp"] = {"rate_hz": rate, "frames_sent": len(lines), "frames_out": s.frames_out,
                                   "lost": s.missed, "latency_p50_ms": float(np.percentile(lat, 50)),
                                   "latency_p99_ms": float(np.percentile(lat, 99)), "fps": fps}
        print(f"fullbody over UDP, a sender process pacing {rate:g} frames/s for {args.udp_seconds:g} s: "
              f"{s.frames_out} of {len(lines)} frames written ({s.missed} lost in transit), {fps:.0f} frames/s "
              f"sustained; latency datagram received->computed p50 {np.percentile(lat, 50):.2f} ms, "
              f"p99 {np.percentile(lat, 99):.2f} ms")
    if "fullbody" in results:
        fb = results["fullbody"]
        one = fb["fps_one_at_a_time"]
        verdict = "meets" if one >= 1000 else "MISSES"
        print(f"fullbody sustained {one:.0f} frames/s one frame per read: {verdict} the >= 1000 frames/s target "
              f"({fb[f'fps_chunks_of_{args.chunk}']:.0f} frames/s when {args.chunk} frames queue up)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
