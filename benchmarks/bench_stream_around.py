"""Everything around the capture method in a stream (a benchmark, not a test): one-frame chunks of protocol
lines through ``StreamRunner`` with a stub method that returns fixed arrays of the gravity method's shapes at
no cost, so that what is measured is the parsing, screening, pipeline bookkeeping, writing and counting.

Uses only the API that older versions have too, so the same script measures an older checkout:

    PYTHONPATH=src python benchmarks/bench_stream_around.py
    PYTHONPATH=/path/to/old/checkout/src python benchmarks/bench_stream_around.py

Prints, per model, CPU ms per frame (thread time, best of 3), latency arrival -> computed p50 / p99 and frames/s.
"""
import sys, time, tempfile, warnings
import numpy as np
import accmocap as am
from pathlib import Path
from accmocap.capture import CapturePipeline
from accmocap.methods import MethodOutput
from accmocap.stream import AnglesCsvWriter, LineParser, Source, StreamRunner, format_line
from accmocap.stream.sources import LineSource

class Stub:
    name = "stub"; state_read_only = True
    def __init__(self, m): self.m = m; self.o = {}
    def init_state(self): return {}
    def step(self, state, t, f, v):
        n = len(t); o = self.o.get(n)
        if o is None:
            o = self.o[n] = MethodOutput(np.full((n, self.m.ndof), .1), np.full((n, self.m.ndof), .01), np.zeros((n, len(self.m.joints)), np.int64))
        return o, state

class Arriving(Source):
    def __init__(self, m, lines):
        super().__init__(m); self.name = "b"; self.lines = lines; self.p = LineParser(m, "b"); self.mk = LineSource(m, [], name="b")
    def __iter__(self):
        for ln in self.lines:
            yield self.mk._frames([self.p.parse(ln)], [time.perf_counter()])
    def counts(self): return self.p.counts()

for name, motion in (("arm", "arm-swing"), ("fullbody", "swing")):
    m = am.load_model(name)
    sim = am.simulate(m, am.make_motion(motion, m), duration_s=30.0, rate_hz=100.0, errors=am.REALISTIC, seed=0)
    lines = [format_line(t, f.ravel(), seq=i) for i, (t, f) in enumerate(zip(sim.recording.time_s, sim.recording.f_g))]
    res = []
    for rep in range(3):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pipe = CapturePipeline(m, method="gravity")
        pipe.method = Stub(m)
        tmp = tempfile.mkdtemp()
        w = AnglesCsvWriter(Path(tmp) / "a.csv")
        r = StreamRunner(pipe, Arriving(m, lines), writer=w, record_latencies=True)
        c0 = time.thread_time(); t0 = time.perf_counter()
        s = r.run(); w.close()
        cpu = (time.thread_time() - c0) / len(lines) * 1e3
        lat = r.latencies_ms()
        res.append((cpu, np.percentile(lat, 50), np.percentile(lat, 99), len(lines) / (time.perf_counter() - t0)))
    best = min(res)
    print(f"{name}: stub stream, {len(lines)} one-frame chunks, best of 3 by CPU: {best[0]:.3f} ms CPU/frame, "
          f"latency p50 {best[1]:.3f} ms p99 {best[2]:.3f} ms, {best[3]:.0f} frames/s")
