"""Sources and the runner: the line protocol, irregular input (counted, flagged, never a crash), serial
(loop:// and a pty), UDP on 127.0.0.1, stdin, files, the simulator, and the ``stream`` command."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path
import warnings

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings, strategies as st

import accmocap as am
from accmocap.capture import STATUS_MISSING, CapturePipeline
from accmocap.cli import cli, main
from accmocap.stream import (STREAM_GAP, STREAM_REJECTED_BEFORE, STREAM_UNIT_MISSING, AnglesCsvWriter, FileSource,
                             LineParser, LineSource, SerialSource, SimSource, StreamRunner, UDPSource, format_line,
                             open_source)


@pytest.fixture(scope="module")
def arm():
    return am.load_model("arm")


@pytest.fixture(scope="module")
def arm_sim(arm):
    return am.simulate(arm, am.make_motion("arm-swing", arm), duration_s=0.6, rate_hz=100.0, errors=am.REALISTIC,
                       seed=1)


def _pipe(model):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return CapturePipeline(model, method="gravity")


def _lines(rec, seq=True):
    return [format_line(t, f.ravel(), seq=i if seq else None) for i, (t, f) in enumerate(zip(rec.time_s, rec.f_g))]


def _parsed_recording(lines, model):
    """What the protocol lines hold, parsed independently of the source code (plain float())."""
    t, f = [], []
    for ln in lines:
        parts = ln.split(",")
        t.append(float(parts[1]))
        f.append([float(x) if x else np.nan for x in parts[2:]])
    return am.Recording(np.array(t), np.array(f).reshape(len(t), -1, 3), model.unit_names)


# ---------------------------------------------------------------------------------------------- protocol
def test_parser_layouts_header_and_errors(arm):
    vals = [0.1 * i for i in range(12)]
    # each layout read by a parser of its own: the first data line fixes a stream's layout
    a = LineParser(arm, "test").parse(format_line(1.5, vals))
    b = LineParser(arm, "test").parse(format_line(1.5, vals, seq=7))
    c = LineParser(arm, "test").parse(format_line(1.5, vals, seq=7, bad_mask=0b0101))
    assert a.time_s == b.time_s == c.time_s == 1.5 and a.seq is None and b.seq == 7
    assert np.allclose(a.values_g, vals) and c.bad_mask == 5
    p = LineParser(arm, "test")
    assert p.parse("# a comment") is None and p.parse("") is None
    assert p.parse("1.0,2.0,3.0") is None                   # wrong field count
    assert p.parse("1.0," + ",".join(["x"] + ["0"] * 11)) is None   # not a number
    assert p.malformed == 2 and "has 3 fields" in p.examples[0] and "column ua_near_x" in p.examples[1]
    # a header switches to milliseconds
    p.parse("seq,time_ms," + ",".join(arm.recording_columns[1:]))
    d = p.parse("3,1500," + ",".join(["0.5"] * 12))
    assert d.time_s == pytest.approx(1.5) and d.seq == 3 and p.headers == 1
    p.parse("time,a_x,a_y,a_z")                            # a header for another model is rejected
    assert p.malformed == 3 and "do not match model 'arm'" in p.examples[2]
    e = p.parse(b"4,1510," + b",".join([b""] * 3 + [b"0.5"] * 9))   # bytes; empty fields are missing
    assert np.isnan(e.values_g[:3]).all() and e.values_g[3] == 0.5


@settings(max_examples=60, deadline=None)
@given(t=st.floats(0, 1e6), seq=st.one_of(st.none(), st.integers(0, 2 ** 40)),
       vals=st.lists(st.one_of(st.floats(-16, 16), st.just(float("nan"))), min_size=12, max_size=12),
       bad=st.one_of(st.none(), st.integers(0, 15)))
def test_protocol_round_trip(t, seq, vals, bad):
    arm = am.load_model("arm")
    if bad is not None and seq is None:
        seq = 0                                   # a bad mask needs the seq column (3K + 3 fields)
    p = LineParser(arm).parse(format_line(t, vals, seq=seq, bad_mask=bad))
    assert p.time_s == pytest.approx(t, abs=1e-6) and p.seq == seq and p.bad_mask == (bad or 0)
    got, exp = np.array(p.values_g), np.array(vals)
    assert np.array_equal(np.isnan(got), np.isnan(exp))
    assert np.allclose(got[~np.isnan(exp)], exp[~np.isnan(exp)], atol=5e-6, rtol=0)


# ---------------------------------------------------------------------------------------------- irregular input
def test_irregular_input_is_counted_and_flagged(arm, arm_sim, tmp_path):
    lines = _lines(arm_sim.recording)                 # 60 frames, seq 0..59
    clean = [ln for i, ln in enumerate(lines) if i not in (10, 11, 12)]     # 3 frames lost in transit
    feed = list(clean)
    i20 = feed.index(lines[20])
    feed.insert(i20 + 1, lines[20])                   # repeated frame
    i30 = feed.index(lines[30])
    feed.insert(i30 + 1, lines[5])                    # a late frame (out of order)
    i35 = feed.index(lines[35])
    feed.insert(i35 + 1, "1.0,garbage")               # malformed lines
    feed.insert(i35 + 2, "")                           # blank: ignored, not an error
    parts = lines[40].split(",")
    parts[2 + 9:2 + 12] = ["", "nan", ""]              # fa_far sends nothing for frame 40
    feed[feed.index(lines[40])] = ",".join(parts)
    clean[clean.index(lines[40])] = ",".join(parts)

    src = LineSource(arm, feed, name="test", batch=4)
    w = AnglesCsvWriter(tmp_path / "angles.csv")
    runner = StreamRunner(_pipe(arm), src, writer=w)
    s = runner.run()
    w.close()
    assert s.frames_in == 59 and s.frames_out == 57
    assert s.dropped == {"repeated_time": 1, "out_of_order": 1}
    assert s.frames_in == s.frames_out + sum(s.dropped.values()) + s.unprocessed
    assert s.missed == 3 and s.gaps == 1
    assert s.source_counts["malformed"] == 1 and "has 2 fields" in s.source_counts["malformed_examples"][0]
    assert s.capture["units_excluded"]["fa_far"]["missing"] == 1

    out = am.read_angles_csv(tmp_path / "angles.csv", arm)
    seq_of = {round(float(ln.split(",")[1]), 6): int(ln.split(",")[0]) for ln in lines}
    seqs = [seq_of[round(t, 6)] for t in out.time_s]
    assert seqs == [i for i in range(60) if i not in (10, 11, 12)]
    fl = dict(zip(seqs, out.extra["stream_flags"].astype(int)))
    missed = dict(zip(seqs, out.extra["stream_missed"].astype(int)))
    assert fl[13] & STREAM_GAP and missed[13] == 3 and sum(missed.values()) == 3
    assert fl[21] & STREAM_REJECTED_BEFORE and fl[31] & STREAM_REJECTED_BEFORE
    assert fl[36] & STREAM_REJECTED_BEFORE                    # the frame after the malformed line
    assert fl[40] & STREAM_UNIT_MISSING
    assert int(dict(zip(seqs, out.extra["fa_far_status"].astype(int)))[40]) & STATUS_MISSING
    untouched = [q for q in seqs if q not in (13, 21, 31, 36, 40)]
    assert all(fl[q] == 0 for q in untouched)

    # the angles are those of a batch capture of the frames that arrived, in order
    ref = am.capture(arm, _parsed_recording(clean, arm), method="gravity").angles
    assert np.max(np.abs(out.q_rad - ref.q_rad)) < 1e-6 * np.pi / 180 * 2   # file rounding: 1e-6 deg


def test_status_line_reports_rate_and_drops(arm, arm_sim):
    lines = _lines(arm_sim.recording)
    runner = StreamRunner(_pipe(arm), LineSource(arm, lines[:10] + lines[9:10] + lines[10:30] + ["x"]))
    seen = []
    runner.on_progress = lambda r: seen.append(r.status_line())
    runner.run()
    assert seen and seen[-1].startswith("30 frames") and "frames/s" in seen[-1]
    assert "dropped 1" in seen[-1] and "latency" in seen[-1]


def test_time_gaps_without_sequence_numbers(arm, arm_sim):
    lines = _lines(arm_sim.recording, seq=False)
    feed = lines[:20] + lines[25:]                    # 5 frames missing; no seq: found from the time step
    s = StreamRunner(_pipe(arm), LineSource(arm, feed)).run()
    assert s.missed == 5 and s.gaps == 1 and s.frames_out == 55


def test_frames_and_duration_stop_and_count_the_rest(arm, arm_sim):
    lines = _lines(arm_sim.recording)
    s = StreamRunner(_pipe(arm), LineSource(arm, lines, batch=8)).run(max_frames=21)
    assert s.frames_out == 21 and s.frames_in == s.frames_out + s.unprocessed and "--frames 21" in s.stop_reason
    s = StreamRunner(_pipe(arm), LineSource(arm, lines, batch=8)).run(duration_s=0.25)
    assert s.frames_out == 25 and s.frames_in == s.frames_out + s.unprocessed


# ---------------------------------------------------------------------------------------------- transports
def test_serial_loopback(arm, arm_sim):
    serial = pytest.importorskip("serial", reason="serial sources need the optional pyserial (pip install \"accmocap[live]\")")
    port = serial.serial_for_url("loop://", timeout=0.05)
    lines = _lines(arm_sim.recording)
    port.write(("seq,time," + ",".join(arm.recording_columns[1:]) + "\n").encode())
    port.write(("\n".join(lines[:30]) + "\n").encode())
    src = SerialSource(arm, "loop://", serial_port=port)
    s = StreamRunner(_pipe(arm), src).run(max_frames=30)
    src.close()
    assert s.frames_out == 30 and s.source_counts["headers"] == 1 and s.source_counts["malformed"] == 0


def test_serial_garbage_is_counted_not_fatal(arm, arm_sim):
    serial = pytest.importorskip("serial", reason="serial sources need the optional pyserial (pip install \"accmocap[live]\")")
    port = serial.serial_for_url("loop://", timeout=0.05)
    lines = _lines(arm_sim.recording)
    port.write(b"\xff\xfe binary noise\n" + b"x" * 1500 + b"\n" + ("\n".join(lines[:10]) + "\n").encode())
    src = SerialSource(arm, "loop://", serial_port=port)
    src.max_line = 1000          # (64 KiB by default; loop:// holds only 4 KiB)
    s = StreamRunner(_pipe(arm), src).run(max_frames=10)
    port.close()
    assert s.frames_out == 10
    reasons = " ".join(s.source_counts["malformed_examples"])
    assert "not ASCII" in reasons and "no end of line" in reasons


def test_serial_pty_device(arm, arm_sim, tmp_path):
    pytest.importorskip("serial", reason="serial sources need the optional pyserial (pip install \"accmocap[live]\")")
    master, slave = os.openpty()
    try:
        src = SerialSource(arm, os.ttyname(slave), baud=115200)
        lines = _lines(arm_sim.recording)[:25]
        os.write(master, ("\n".join(lines) + "\n").encode())
        w = AnglesCsvWriter(tmp_path / "a.csv")
        s = StreamRunner(_pipe(arm), src, writer=w).run(max_frames=25)
        src.close()
        w.close()
    finally:
        os.close(master)
        os.close(slave)
    assert s.frames_out == 25
    ref = am.capture(arm, _parsed_recording(lines, arm), method="gravity").angles
    got = am.read_angles_csv(tmp_path / "a.csv", arm)
    assert np.max(np.abs(got.q_rad - ref.q_rad)) < 1e-7


def test_udp_datagrams_on_localhost(arm, arm_sim):
    src = UDPSource(arm, "127.0.0.1", 0)
    lines = _lines(arm_sim.recording)[:40]
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k in range(0, 40, 4):                    # four lines per datagram
            tx.sendto(("\n".join(lines[k:k + 4]) + "\n").encode(), src.address)
        tx.sendto(b"not,a,frame\n", src.address)
        s = StreamRunner(_pipe(arm), src).run(max_frames=40)
    finally:
        tx.close()
        src.close()
    # everything was queued before the run: read as one chunk, the malformed datagram with it
    assert s.frames_out == 40 and s.source_counts["datagrams"] == 11 and s.source_counts["malformed"] == 1


def test_simulator_source_matches_its_truth(arm):
    src = SimSource(arm, "static:30,10,60", realtime=False, duration_s=0.5, errors=am.IDEAL, batch=10)
    tables = []
    s = StreamRunner(_pipe(arm), src, listeners=[tables.append]).run()
    assert s.frames_out == 50 and src.sent == 50
    q = np.concatenate([t.q_rad for t in tables])
    assert np.allclose(np.degrees(q), [30, 10, 60], atol=1e-9)   # ideal units at rest: gravity is exact


def test_resumed_simulator_stream_continues_where_it_stopped(arm, tmp_path):
    r1 = CliRunner().invoke(cli, ["stream", "arm", "--source", "sim:arm-swing", "--fast", "--frames", "30", "--out",
                                  str(tmp_path / "a"), "--save-state", str(tmp_path / "s.npz")])
    assert r1.exit_code == 0, r1.output
    r2 = CliRunner().invoke(cli, ["stream", "arm", "--source", "sim:arm-swing", "--fast", "--frames", "20", "--out",
                                  str(tmp_path / "b"), "--resume", str(tmp_path / "s.npz")])
    assert r2.exit_code == 0, r2.output
    assert "20 frames in, 20 out" in r2.output
    t1 = am.read_angles_csv(tmp_path / "a" / "angles.csv", arm).time_s
    t2 = am.read_angles_csv(tmp_path / "b" / "angles.csv", arm).time_s
    assert np.allclose(np.concatenate([t1, t2]), np.arange(50) / 100.0)


def test_file_source_realtime_replays_every_frame(arm, arm_sim, tmp_path):
    am.write_recording_csv(tmp_path / "rec.csv", arm_sim.recording.slice(0, 5))
    src = FileSource(arm, tmp_path / "rec.csv", realtime=True, speed=50.0)
    s = StreamRunner(_pipe(arm), src).run()
    assert s.frames_out == 5 and s.source_counts["headers"] == 1


def test_open_source_rejects_bad_specs(arm, tmp_path):
    pytest.importorskip("serial", reason="serial sources need the optional pyserial (pip install \"accmocap[live]\")")
    with pytest.raises(am.AccmocapError, match="expected udp:HOST:PORT"):
        open_source("udp:nonsense", arm)
    with pytest.raises(am.AccmocapError, match="needs a motion"):
        open_source("sim:", arm)
    with pytest.raises(am.AccmocapError, match="not an existing recording file"):
        open_source(str(tmp_path / "nothing.csv"), arm)
    with pytest.raises(am.AccmocapError, match="cannot open serial port"):
        open_source(f"serial:{tmp_path}/no-such-tty:9600", arm)


# ---------------------------------------------------------------------------------------------- the command
def test_stream_command_on_a_recording_matches_capture(arm, arm_sim, tmp_path):
    am.write_recording_csv(tmp_path / "rec.csv", arm_sim.recording)
    r = CliRunner().invoke(cli, ["stream", "arm", "--source", str(tmp_path / "rec.csv"), "--out", str(tmp_path / "s"),
                                 "--save-state", str(tmp_path / "state.npz")])
    assert r.exit_code == 0, r.output
    assert "60 frames in, 60 out" in r.output
    r2 = CliRunner().invoke(cli, ["capture", "arm", str(tmp_path / "rec.csv"), "--out", str(tmp_path / "c")])
    assert r2.exit_code == 0, r2.output
    s_lines = (tmp_path / "s" / "angles.csv").read_text().splitlines()
    c_lines = (tmp_path / "c" / "angles.csv").read_text().splitlines()
    # the same columns and digits as `capture`, plus the two stream columns at the end
    assert [ln.rsplit(",", 2)[0] for ln in s_lines] == c_lines
    assert (tmp_path / "state.npz").exists()


def test_stream_command_from_stdin(arm, arm_sim, tmp_path):
    lines = _lines(arm_sim.recording)
    text = "\n".join(lines[:10] + ["oops"] + lines[10:20]) + "\n"
    r = CliRunner().invoke(cli, ["stream", "arm", "--source", "-", "--out", str(tmp_path)], input=text)
    assert r.exit_code == 0, r.output
    assert "20 frames in, 20 out" in r.output and "malformed lines 1" in r.output
    assert len((tmp_path / "angles.csv").read_text().splitlines()) == 21


def test_stream_command_from_a_real_pipe(arm, arm_sim, tmp_path):
    lines = _lines(arm_sim.recording)
    env = dict(os.environ, PYTHONPATH=str(Path(am.__file__).parents[1]))
    text = "\n".join(lines[:25] + ["1,2,3"] + lines[25:40])      # no newline after the last line
    r = subprocess.run([sys.executable, "-m", "accmocap", "stream", "arm", "--source", "-", "--out", str(tmp_path)],
                       input=text, capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "40 frames in, 40 out" in r.stdout and "malformed lines 1" in r.stdout


def test_stream_command_errors_exit_2(tmp_path, capsys):
    assert main(["stream", "arm", "--source", "udp:1.2.3"]) == 2
    assert "expected udp:HOST:PORT" in capsys.readouterr().err
    rec = tmp_path / "r.csv"
    rec.write_text("time,a\n0,1\n")
    fb = am.load_model("fullbody")
    pipe = _pipe(fb)
    from accmocap.stream import save_state
    save_state(pipe, pipe.init_state(), tmp_path / "fb.npz")
    assert main(["stream", "arm", "--source", "sim:arm-swing", "--resume", str(tmp_path / "fb.npz")]) == 2
    assert "saved for model 'fullbody'" in capsys.readouterr().err
