"""The lean streaming path (issue 17): rows go into a preallocated buffer (``CapturePipeline.step_into``)
and reach the file in batches; it must give what the per-chunk path gives, to the last bit and byte,
count what ``FlagCounter`` counts, lose no computed row when the run ends in any way, and hand every
chunk to the listeners.  Timing is the benchmark's business (``benchmarks/bench_stream.py``), not a test's."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import accmocap as am
from accmocap.capture import CapturePipeline
from accmocap.capture.pipeline import summary_counter
from accmocap.flags import Flag, FlagCounter, Status
from accmocap.io.tables import AnglesBuffer, AnglesCsvWriter, AnglesTable
from accmocap.methods import MethodOutput
from accmocap.stream import LineParser, LineSource, Source, StreamRunner, format_line
from accmocap.stream.runner import RowCounter
from accmocap.stream.sources import Frames


def _pipe(model, method="gravity"):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return CapturePipeline(model, method=method)


def _lines(rec):
    return [format_line(t, f.ravel(), seq=i) for i, (t, f) in enumerate(zip(rec.time_s, rec.f_g))]


def _same_table(a: AnglesTable, b: AnglesTable) -> None:
    assert a.column_names() == b.column_names()
    assert np.array_equal(a.time_s, b.time_s)
    assert np.array_equal(a.q_rad, b.q_rad, equal_nan=True)
    assert (a.sd_rad is None) == (b.sd_rad is None)
    if a.sd_rad is not None:
        assert np.array_equal(a.sd_rad, b.sd_rad, equal_nan=True)
    for c in a.extra:
        x, y = np.asarray(a.extra[c]), np.asarray(b.extra[c])
        assert x.dtype.kind == y.dtype.kind, c
        assert np.array_equal(x, y, equal_nan=True), c


class _Translating:
    """A method that reports a free root's translation and its sd (as the model-based filter does), so
    that every column group of ``step_into`` is exercised; values from the readings, so each frame differs."""

    name = "translating"
    state_read_only = True

    def __init__(self, model):
        self.model = model

    def init_state(self):
        return {}

    def step(self, state, time_s, f_g, valid):
        n, d, j = len(time_s), self.model.ndof, len(self.model.joints)
        x = np.nan_to_num(f_g.reshape(n, -1))
        q = np.resize(x, (n, d)) + time_s[:, None]
        sd = np.abs(q) * 10.0                                   # some above the cap SD_MAX_RAD
        sd[:, 0] = np.nan
        flags = (np.arange(n * j).reshape(n, j) % 7).astype(np.int64)
        f = len(self.model.translation_names)
        return MethodOutput(q, sd, flags, np.resize(x, (n, f)), np.resize(x, (n, f)) + 1.0), state


@pytest.mark.parametrize("name,method", [("arm", "gravity"), ("fullbody", "gravity"), ("fullbody", "translating")])
def test_step_into_gives_the_rows_of_step_to_the_last_bit(name, method):
    m = am.load_model(name)
    sim = am.simulate(m, am.make_motion("swing", m), duration_s=0.4, rate_hz=100.0, errors=am.REALISTIC, seed=3)
    rec = sim.recording
    f = rec.f_g.copy()
    f[5, 1] = np.nan                          # a unit that sent nothing
    rec = am.Recording(rec.time_s, f, rec.unit_names)
    bad = np.zeros((len(rec), len(m.units)), bool)
    bad[7, 0] = True
    pipe = _pipe(m)
    if method == "translating":
        pipe.method = _Translating(m)
    buf = AnglesBuffer(64)
    s1 = s2 = pipe.init_state()
    tables = []
    for a, b in ((0, 1), (1, 2), (2, 9), (9, 30)):       # uneven chunks, one frame at a time first
        chunk = rec.slice(a, b)
        tab, s1 = pipe.step(s1, chunk, bad[a:b])
        tables.append(tab)
        extra = ((("stream_flags", "stream_missed"), np.arange(2 * (b - a)).reshape(b - a, 2), np.int64),)
        s2 = pipe.step_into(s2, chunk, buf, bad[a:b], extra=extra)
        tab.extra["stream_flags"] = np.arange(0, 2 * (b - a), 2)
        tab.extra["stream_missed"] = np.arange(1, 2 * (b - a), 2)
        _same_table(tab, buf.table(buf.n - (b - a), buf.n))
    assert s1["last_time"] == s2["last_time"] and s1["frames"] == s2["frames"] == 30
    from accmocap.capture.pipeline import concat_tables
    _same_table(concat_tables(tables), buf.table(copy=True))
    # an append with other columns is refused, not written under the wrong names
    with pytest.raises(am.AccmocapError, match="columns changed"):
        pipe.step_into(s2, rec.slice(30, 31), buf)


def test_buffered_file_is_the_per_chunk_file_byte_for_byte(tmp_path):
    m = am.load_model("arm")
    sim = am.simulate(m, am.make_motion("arm-swing", m), duration_s=3.0, rate_hz=100.0, errors=am.REALISTIC, seed=0)
    lines = _lines(sim.recording)
    lines[40] = lines[40].replace(lines[40].split(",")[3], "", 1)     # a missing value
    del lines[100:103]                                                  # a gap
    texts = []
    for interval in (0.0, 1e9):                    # every chunk at once; only at the end
        w = AnglesCsvWriter(tmp_path / f"a{interval}.csv")
        s = StreamRunner(_pipe(m), LineSource(m, lines, name="t"), writer=w, flush_interval_s=interval).run()
        w.close()
        assert s.frames_out == len(lines)
        texts.append((tmp_path / f"a{interval}.csv").read_text())
    # the per-chunk way: one table per frame, each written as it comes
    pipe = _pipe(m)
    state = pipe.init_state()
    w = AnglesCsvWriter(tmp_path / "ref.csv")
    runner = StreamRunner(_pipe(m), LineSource(m, lines, name="t"))
    for fr in runner.source:
        tab = runner.process(fr)
        rec = am.Recording(fr.time_s, fr.f_g, m.unit_names)
        ref, state = pipe.step(state, rec, fr.bad)
        ref.extra["stream_flags"] = tab.extra["stream_flags"]
        ref.extra["stream_missed"] = tab.extra["stream_missed"]
        w.write(ref)
    w.close()
    assert texts[0] == texts[1] == (tmp_path / "ref.csv").read_text()


def test_row_counter_counts_what_flag_counter_counts():
    rng = np.random.default_rng(0)
    m = am.load_model("fullbody")
    columns = summary_counter(m).columns
    flags = rng.integers(0, 256, (300, len(m.joints))) * (rng.random((300, 1)) < 0.7)
    status = rng.integers(0, 16, (300, len(m.units)))
    fl_names = tuple(f"{j.name}_flags" for j in m.joints)
    st_names = tuple(f"{u}_status" for u in m.unit_names)
    rc = RowCounter(columns)
    fc = FlagCounter(columns)
    for a, b in ((0, 1), (1, 50), (50, 300)):
        rc.add_block(fl_names, flags[a:b])
        rc.add_block(st_names + ("stream_flags",), np.column_stack([status[a:b], np.ones(b - a, np.int64)]))
        rc.add_block(("pelvis_tx",), np.full((b - a, 1), np.nan))     # a column not counted
        fc.add({**{c: flags[a:b, i] for i, c in enumerate(fl_names)}, **{c: status[a:b, i] for i, c in enumerate(st_names)}})
    assert rc.counts() == fc.counts() and rc.seen == fc.seen
    # an independent count of one column
    assert rc.counts()[fl_names[2]]["motion"] == int(np.count_nonzero(flags[:, 2] & Flag.MOTION))
    assert rc.counts()[st_names[0]]["missing"] == int(np.count_nonzero(status[:, 0] & Status.MISSING))


class _Failing(Source):
    """Frames from lines, then an error (a device that fails mid-stream)."""

    def __init__(self, model, lines):
        super().__init__(model)
        self.name = "failing"
        self.inner = LineSource(model, lines, name="failing")

    def __iter__(self):
        yield from self.inner
        raise OSError("device gone")


def test_rows_computed_before_an_error_or_a_stop_are_in_the_file(tmp_path):
    m = am.load_model("arm")
    sim = am.simulate(m, am.make_motion("arm-swing", m), duration_s=0.5, rate_hz=100.0, errors=am.IDEAL, seed=0)
    lines = _lines(sim.recording)
    w = AnglesCsvWriter(tmp_path / "a.csv")
    runner = StreamRunner(_pipe(m), _Failing(m, lines), writer=w, flush_interval_s=1e9)
    with pytest.raises(OSError, match="device gone"):
        runner.run()
    w.close()
    assert len(am.read_angles_csv(tmp_path / "a.csv", m)) == len(lines) == runner.summary.frames_out
    # a stop asked from a listener after 20 frames: those 20 are written
    w = AnglesCsvWriter(tmp_path / "b.csv")
    runner = StreamRunner(_pipe(m), LineSource(m, lines, name="t"), writer=w, flush_interval_s=1e9)
    runner.listeners.append(lambda tab: runner.stop("enough") if runner.summary.frames_out >= 20 else None)
    s = runner.run()
    w.close()
    assert s.stop_reason == "enough" and s.frames_out == 20 == len(am.read_angles_csv(tmp_path / "b.csv", m))


class _Idle(Source):
    """One frame, then a heartbeat (nothing arrived), then a second frame."""

    def __init__(self, model, lines):
        super().__init__(model)
        self.name = "idle"
        self.frames = list(LineSource(model, lines[:2], name="idle"))

    def __iter__(self):
        yield self.frames[0]
        yield Frames.empty(self.k)
        yield self.frames[1]


def test_an_idle_source_flushes_what_is_waiting(tmp_path):
    m = am.load_model("arm")
    sim = am.simulate(m, am.make_motion("arm-swing", m), duration_s=0.1, rate_hz=100.0, errors=am.IDEAL, seed=0)
    w = AnglesCsvWriter(tmp_path / "a.csv")
    seen = []
    runner = StreamRunner(_pipe(m), _Idle(m, _lines(sim.recording)), writer=w, flush_interval_s=1e9,
                          on_progress=lambda r: seen.append(len((tmp_path / "a.csv").read_text().splitlines())))
    runner.run()
    w.close()
    # after the first frame nothing is written yet (the interval is long); at the heartbeat that follows,
    # the header and the first row are in the file
    assert seen[:2] == [0, 2]
    assert len((tmp_path / "a.csv").read_text().splitlines()) == 3


def test_listeners_get_every_chunk_as_its_own_table():
    m = am.load_model("arm")
    sim = am.simulate(m, am.make_motion("arm-swing", m), duration_s=1.0, rate_hz=100.0, errors=am.REALISTIC, seed=0)
    tables = []
    lines = _lines(sim.recording)
    runner = StreamRunner(_pipe(m), LineSource(m, lines, name="t", batch=3), listeners=[tables.append])
    runner.run()
    assert [len(t) for t in tables] == [3] * 33 + [1]
    got = np.concatenate([t.q_rad for t in tables])      # later frames did not overwrite earlier tables
    whole, = list(LineSource(m, lines, name="t", batch=len(lines)))   # the same lines as one chunk
    pipe = _pipe(m)
    ref, _ = pipe.step(pipe.init_state(), am.Recording(whole.time_s, whole.f_g, m.unit_names))
    assert np.array_equal(got, ref.q_rad)


def test_parser_fast_path_reads_what_the_field_by_field_path_reads():
    m = am.load_model("arm")
    p = LineParser(m, "t")
    vals = ["0.5"] * 12
    line = lambda v: "3,1.25," + ",".join(v)       # noqa: E731
    assert p.parse(line(vals)).values_g == [0.5] * 12
    miss = p.parse(line(["", " nan "] + vals[2:]))
    assert np.isnan(miss.values_g[:2]).all() and miss.values_g[2:] == [0.5] * 10
    # a value beyond 1e6 g is found wherever it is, also after a NaN that comes first
    for v in (["nan", "2e6"] + vals[2:], vals[:11] + ["-2e6"], ["", "1e7"] + vals[2:]):
        assert p.parse(line(v)) is None
    assert p.malformed == 3 and all("beyond" in e for e in p.examples)
    assert p.parse(line(["1_5"] + vals[1:])) is None and "plain decimal" in p.examples[-1]


def test_process_takes_a_chunk_larger_than_the_buffer():
    m = am.load_model("arm")
    sim = am.simulate(m, am.make_motion("arm-swing", m), duration_s=3.0, rate_hz=100.0, errors=am.IDEAL, seed=0)
    whole, = list(LineSource(m, _lines(sim.recording), name="t", batch=300))
    runner = StreamRunner(_pipe(m), LineSource(m, [], name="t"), max_chunk=64)    # a buffer of 256 rows
    tab = runner.process(whole)
    runner.finish()
    pipe = _pipe(m)
    ref, _ = pipe.step(pipe.init_state(), am.Recording(whole.time_s, whole.f_g, m.unit_names))
    assert len(tab) == 300 and np.array_equal(tab.q_rad, ref.q_rad)
    assert runner.summary.capture["frames_out"] == 300
