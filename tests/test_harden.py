"""Issue 14: hostile but realistic input gives a clean error (or a correct result), never a traceback
or a silently wrong output.  One test (or more) per item of the issue's lists."""

from __future__ import annotations

import http.client
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import accmocap as am
from accmocap.calibrate import load_calibrations, read_calibration
from accmocap.capture import capture_files
from accmocap.cli import main
from accmocap.errors import (AccmocapError, CalibrationError, MissingDependencyError, ModelError, OutputFileError,
                             RecordingFormatError, SourceError)
from accmocap.io.tables import write_recording_csv
from accmocap.stream import AnglesCsvWriter, LineSource, StreamRunner
from accmocap.stream.protocol import LineParser, format_line
from accmocap.stream.runner import LatencyHistogram
from accmocap.stream.sources import Frames

ROOT = Path(__file__).resolve().parents[1]
ARM_TOML = (ROOT / "src/accmocap/presets/arm.toml").read_text()


@pytest.fixture(scope="module")
def arm():
    return am.load_model("arm")


@pytest.fixture(scope="module")
def arm_sim(arm):
    return am.simulate(arm, am.make_motion("arm-swing", arm), duration_s=1.2, rate_hz=50.0, errors=am.IDEAL, seed=0)


def _lines(rec, seq=True):
    f = rec.f_g.reshape(len(rec), -1)
    return [format_line(t, v, seq=i if seq else None) for i, (t, v) in enumerate(zip(rec.time_s, f))]


def _cli(args, capsys):
    """Run the CLI in-process: (exit status, stdout, stderr)."""
    rc = main(args)
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return rc, out, err


def _pipe(model):
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return am.CapturePipeline(model, method="gravity")


# =============================================================================== crashes
def test_sequence_number_and_bad_mask_above_2_63_are_malformed_not_overflow(arm, arm_sim):
    lines = _lines(arm_sim.recording)
    vals = ",".join(lines[5].split(",")[2:])
    feed = lines[:5] + [f"{2 ** 64},{arm_sim.recording.time_s[5]:.6f},{vals}"] + lines[6:]
    s = StreamRunner(_pipe(arm), LineSource(arm, feed, name="t", batch=8)).run()
    assert s.source_counts["malformed"] == 1 and "outside 0 to 2**63 - 1" in s.source_counts["malformed_examples"][0]
    assert s.frames_out == len(lines) - 1
    p = LineParser(arm, "t", layout="seq,t,bad")
    assert p.parse(lines[0] + f",{2 ** 70}") is None and "bad mask" in p.examples[0]
    assert p.parse(lines[0] + ",16") is None and "outside 0 to 2**4 - 1" in p.examples[1]   # 4 units: bits 0-3
    assert p.parse(lines[0] + ",15").bad_mask == 15


def test_huge_time_jump_without_sequence_numbers_is_counted_not_overflow(arm):
    n = 12
    t = np.concatenate([np.arange(n - 1) * 1e-3, [1e11]])      # 1e14 nominal periods in one jump
    fr = Frames(t, np.tile([0.0, 1.0, 0.0], (n, 4, 1)), np.zeros((n, 4), bool), np.full(n, -1), np.zeros(n))
    runner = StreamRunner(_pipe(arm), LineSource(arm, []), nominal_rate_hz=1000.0)
    table = runner.process(fr)
    assert table.extra["stream_missed"][-1] == 2 ** 40          # capped: the count of one gap stays an int64
    # a time beyond 1e12 s, or a reading beyond 1e6 g, on a line is a corrupt field: malformed, counted
    # (found by the suite's fuzz test: 1e308 g overflowed the method's arithmetic)
    p = LineParser(arm, "t")
    assert p.parse("1e17," + ",".join(["0"] * 12)) is None and "at most 1e+12 s" in p.examples[0]
    assert p.parse("1," + ",".join(["1e308"] + ["0"] * 11)) is None and "beyond +-1e+06" in p.examples[1]
    assert p.parse("1," + ",".join(["", "nan"] + ["0"] * 10)) is not None     # missing values stay missing


@pytest.mark.parametrize("edit", [
    ("position = [0.0, -0.10, 0.0]", "position = [1e300, -0.10, 0.0]"),
    ("origin = [0.0, -0.30, 0.0]", "origin = [0.0, -1e308, 0.0]"),
])
def test_huge_positions_are_model_errors_and_inspect_exits_2(edit, tmp_path, capsys):
    assert edit[0] in ARM_TOML
    p = tmp_path / "big.toml"
    p.write_text(ARM_TOML.replace(edit[0], edit[1], 1))
    with pytest.raises(ModelError, match=r"within \+-1000"):
        am.load_model(p)
    rc, _, err = _cli(["inspect", str(p)], capsys)
    assert rc == 2 and err.startswith("error:")


@pytest.mark.parametrize("raw", ["name = \"caf\xe9\"\n".encode("latin-1"), b"\x00\xff\xfe binary \x80"])
def test_model_file_not_utf8_is_a_model_error(raw, tmp_path, capsys):
    p = tmp_path / "m.toml"
    p.write_bytes(raw)
    with pytest.raises(ModelError, match="not UTF-8 text"):
        am.load_model(p)
    rc, _, err = _cli(["inspect", str(p)], capsys)
    assert rc == 2 and "save the model file as UTF-8" in err


def _cal_file(tmp_path, unit_extra=None, top_extra=None, units=None):
    u = {"bias_g": [0.0, 0.0, 0.0]}
    u.update(unit_extra or {})
    data = {"format": "accmocap-calibration", "version": 1, "method": "t", "units": units or {"ua_near": u}}
    data.update(top_extra or {})
    p = tmp_path / "cal.json"
    p.write_text(json.dumps(data))
    return p


@pytest.mark.parametrize("extra, field", [
    ({"residuals": "abc"}, "residuals"), ({"warnings": 5}, "warnings"), ({"std_errors": "x"}, "std_errors"),
    ({"warnings": [1, 2]}, "warnings"), ({"bias_g": ["0", "0", "0"]}, "bias_g"), ({"bias_g": [True, 0, 0]}, "bias_g"),
    ({"K": [[10 ** 400, 0, 0], [0, 1, 0], [0, 0, 1]]}, "K"), ({"method": 3}, "method"),
])
def test_calibration_fields_of_the_wrong_type_are_calibration_errors(extra, field, tmp_path):
    p = _cal_file(tmp_path, extra)
    with pytest.raises(CalibrationError, match=f"field '{field}'"):
        read_calibration(p)


@pytest.mark.parametrize("args, match", [
    (["--frames", "-5"], "--frames"), (["--frames", "0"], "--frames"), (["--duration", "nan"], "--duration"),
    (["--duration", "-1"], "--duration"), (["--rate", "0"], "--rate"), (["--rate", "inf"], "--rate"),
    (["--view", "--port", "70000"], "--port"),
])
def test_stream_option_values_out_of_range_exit_2(args, match, capsys):
    rc, _, err = _cli(["stream", "arm", "--source", "sim:swing", "--fast", *args], capsys)
    assert rc == 2 and match in err


@pytest.mark.parametrize("spec, match", [
    ("udp:127.0.0.1:99999", "outside 0 to 65535"), ("udp:127.0.0.1:\uff19\uff10\uff10\uff10", "ASCII digits"),
    ("udp:no.such.host.invalid:9000", "cannot listen"),
])
def test_udp_source_bad_port_or_host_is_a_source_error(spec, match, arm):
    with pytest.raises(SourceError, match=match):
        am.stream.open_source(spec, arm)


def test_live_server_port_out_of_range_is_a_source_error(arm):
    from accmocap.live import LiveServer
    with pytest.raises(SourceError, match="outside 0 to 65535"):
        LiveServer(arm, port=70000)


def test_rate_zero_on_a_sim_source_is_refused(arm, capsys):
    with pytest.raises(SourceError, match="above 0"):
        am.stream.open_source("sim:swing", arm, rate_hz=0.0)
    rc, _, err = _cli(["stream", "arm", "--source", "sim:swing", "--fast", "--rate", "0", "--frames", "5"], capsys)
    assert rc == 2


# ------------------------------------------------------------------------------- export errors
@pytest.fixture(scope="module")
def captured(tmp_path_factory, arm, arm_sim):
    d = tmp_path_factory.mktemp("cap")
    write_recording_csv(d / "rec.csv", arm_sim.recording)
    capture_files(arm, d / "rec.csv", d / "cap", method="gravity")
    return d / "cap" / "angles.csv"


def test_corrupt_parquet_is_a_format_error(tmp_path, capsys):
    pytest.importorskip("pyarrow", reason="Parquet needs the optional pyarrow (pip install \"accmocap[parquet]\")")
    p = tmp_path / "a.parquet"
    p.write_bytes(b"PAR1" + os.urandom(200) + b"PAR1")
    rc, _, err = _cli(["export", str(p), "--model", "arm", "--out", str(tmp_path / "x.bvh")], capsys)
    assert rc == 2 and "not a readable Parquet file" in err


def test_parquet_with_a_column_name_that_is_not_utf8_is_a_format_error(tmp_path, arm):
    # found by benchmarks/fuzz_parsers.py: pyarrow raises UnicodeDecodeError reading such names
    pytest.importorskip("pyarrow", reason="Parquet needs the optional pyarrow (pip install \"accmocap[parquet]\")")
    from accmocap.export import read_angles, write_angles_parquet
    write_angles_parquet(tmp_path / "a.parquet", am.AnglesTable(np.arange(5) * 0.01, np.zeros((5, 3)), arm.dof_names))
    raw = (tmp_path / "a.parquet").read_bytes()
    assert raw.count(b"elbow_1") >= 2
    (tmp_path / "b.parquet").write_bytes(raw.replace(b"elbow_1", b"\xe9lbow_1"))
    with pytest.raises(RecordingFormatError, match="not a readable Parquet file"):
        read_angles(tmp_path / "b.parquet", arm)


def test_export_out_under_a_file_or_unwritable_exits_2(captured, tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    rc, _, err = _cli(["export", str(captured), "--model", "arm", "--out", str(tmp_path / "afile" / "x.bvh")], capsys)
    assert rc == 2 and "is a file, not a folder" in err
    rc, _, err = _cli(["export", str(captured), "--model", "arm", "--out", "/proc/no-such-dir/x.bvh"], capsys)
    assert rc == 2 and "cannot" in err


def test_read_only_output_folder_is_an_output_error(captured, tmp_path, monkeypatch, capsys, arm, arm_sim):
    # as root a chmod'ed folder stays writable, so the operating system's refusal is simulated where
    # the writers meet it: the rename of the finished file, the open of a streamed file, mkdir
    import accmocap.io.files as files

    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(files.os, "replace", refuse)
    rc, _, err = _cli(["export", str(captured), "--model", "arm", "--out", str(tmp_path / "x.bvh")], capsys)
    assert rc == 2 and "permission denied" in err and not list(tmp_path.glob("*.part"))
    rc, _, err = _cli(["capture", "arm", str(captured.parent.parent / "rec.csv"), "--out", str(tmp_path / "c")],
                      capsys)
    assert rc == 2 and "permission denied" in err
    monkeypatch.setattr(Path, "mkdir", refuse)
    rc, _, err = _cli(["stream", "arm", "--source", "sim:swing", "--fast", "--frames", "5", "--out",
                       str(tmp_path / "s" / "t")], capsys)
    assert rc == 2 and "permission denied" in err


def test_missing_optional_dependency_gives_one_line_with_the_install_hint(monkeypatch, capsys, tmp_path, arm):
    from accmocap._optional import require
    monkeypatch.setitem(sys.modules, "aiohttp", None)        # import aiohttp now raises ImportError
    with pytest.raises(MissingDependencyError, match=r'pip install "accmocap\[live\]"'):
        require("aiohttp", "aiohttp", "live", "the live view")
    rc, _, err = _cli(["stream", "arm", "--source", "sim:swing", "--fast", "--frames", "5", "--view", "--port", "0"],
                      capsys)
    assert rc == 2 and 'pip install "accmocap[live]"' in err and len(err.strip().splitlines()) <= 2
    monkeypatch.setitem(sys.modules, "serial", None)
    with pytest.raises(MissingDependencyError, match=r"accmocap\[live\]"):
        am.stream.open_source("serial:/dev/null", arm)
    monkeypatch.setitem(sys.modules, "dask", None)
    from accmocap.batch.engine import dask_client
    with pytest.raises(MissingDependencyError, match=r"accmocap\[batch\]"):
        with dask_client(workers=1):
            pass
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    from accmocap.export import write_angles_parquet
    with pytest.raises(MissingDependencyError, match=r"accmocap\[parquet\]"):
        write_angles_parquet(tmp_path / "a.parquet", am.AnglesTable(np.zeros(1), np.zeros((1, 1)), ["a_1"]))


def test_multi_position_calibration_does_not_need_pyarrow(monkeypatch, tmp_path, capsys):
    from _calib_helpers import bench_session
    _, sim = bench_session(3)
    write_recording_csv(tmp_path / "bench.csv", sim.recording)
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.csv", None)
    rc, out, err = _cli(["calibrate", str(tmp_path / "bench.csv"), "--multi-position", "--out",
                         str(tmp_path / "cal.json")], capsys)
    assert rc == 0, err
    cal = read_calibration(tmp_path / "cal.json")
    assert set(cal) == {"A", "B"}
    # and the reader still says where a bad cell is
    (tmp_path / "bad.csv").write_text("time,A_x,A_y,A_z\n0,0,0,1\n0.1,0,1_5,1\n")
    rc, _, err = _cli(["calibrate", str(tmp_path / "bad.csv"), "--multi-position", "--out", str(tmp_path / "c2.json")],
                      capsys)
    assert rc == 2 and "row 3" in err and "A_y" in err


def test_ctrl_c_on_batch_prints_no_worker_traceback(tmp_path):
    pytest.importorskip("distributed", reason="batch needs the optional dask (pip install \"accmocap[batch]\")")
    import threading
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), OPENBLAS_NUM_THREADS="1")
    subprocess.run([sys.executable, "-m", "accmocap", "simulate-study", "--model", "arm", "--n", "30", "--duration",
                    "60", "--out", str(tmp_path / "study")], env=env, check=True, capture_output=True)
    p = subprocess.Popen([sys.executable, "-m", "accmocap", "batch", str(tmp_path / "study" / "manifest.csv"),
                          "--model", "arm", "--out", str(tmp_path / "res"), "--workers", "2"], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    started = threading.Event()
    out_lines = []

    def read_out():
        for line in p.stdout:
            out_lines.append(line)
            if "started a local Dask cluster" in line:
                started.set()
    th = threading.Thread(target=read_out, daemon=True)
    th.start()
    assert started.wait(120), "".join(out_lines)
    time.sleep(0.5)                         # the workers are busy with the first recordings
    os.killpg(p.pid, signal.SIGINT)        # what a terminal's Ctrl-C does: the whole process group
    err = p.stderr.read()
    p.wait(60)
    th.join(10)
    p.stdout.close()
    p.stderr.close()
    assert p.returncode == 130 and err.strip().splitlines()[-1] in ("aborted", "interrupted"), err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err


# =============================================================================== silently wrong
def test_line_that_lost_a_field_is_rejected_not_read_as_another_layout(arm, arm_sim, tmp_path):
    lines = _lines(arm_sim.recording)                    # seq,t,... lines
    feed = list(lines)
    parts = feed[20].split(",")
    feed[20] = ",".join(parts[:5] + parts[6:])            # one reading lost: now the field count of a t,... line
    w = AnglesCsvWriter(tmp_path / "a.csv")
    s = StreamRunner(_pipe(arm), LineSource(arm, feed, name="t", batch=4), writer=w).run()
    w.close()
    assert s.source_counts["malformed"] == 1 and "needs 14" in s.source_counts["malformed_examples"][0]
    assert s.frames_out == len(lines) - 1 and sum(s.dropped.values()) == 0     # no phantom frame, nothing dropped
    t = np.loadtxt(tmp_path / "a.csv", delimiter=",", skiprows=1)[:, 0]
    assert t.max() < arm_sim.recording.time_s[-1] + 1e-6


def test_udp_line_split_across_two_datagrams_is_rejected(arm, arm_sim):
    import socket
    lines = _lines(arm_sim.recording)
    src = am.stream.UDPSource(arm, "127.0.0.1", 0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        half = len(lines[3]) // 2
        for ln in lines[:3] + [lines[3][:half], lines[3][half:]] + lines[4:10]:
            tx.sendto(ln.encode(), src.address)
        got = []
        for fr in src:
            got.extend(fr.seq.tolist())
            if len(got) >= 9 or (not len(fr) and got):
                break
    finally:
        tx.close()
        src.close()
    assert got == [0, 1, 2, 4, 5, 6, 7, 8, 9]       # both halves rejected, nothing mistaken for a frame
    assert src.parser.malformed == 2


def test_declared_layout_is_enforced(arm, arm_sim):
    lines = _lines(arm_sim.recording, seq=False)
    p = LineParser(arm, "t", layout="seq,t")
    assert p.parse(lines[0]) is None and "layout (seq,t,values) needs 14" in p.examples[0]
    p2 = LineParser(arm, "t", layout="t")
    assert p2.parse(lines[0]).time_s == pytest.approx(arm_sim.recording.time_s[0], abs=1e-6)
    with pytest.raises(SourceError, match="unknown line layout"):
        LineParser(arm, "t", layout="t,seq")


def test_stream_whose_unit_sends_only_empty_fields_runs_without_a_numpy_warning(arm, arm_sim):
    # found by benchmarks/fuzz_parsers.py: the units check on the first chunk took the median of an
    # all-NaN unit (numpy's RuntimeWarning "All-NaN slice", an error under the suite's filterwarnings)
    lines = []
    for ln in _lines(arm_sim.recording):
        parts = ln.split(",")
        parts[2:5] = ["", "", ""]                     # ua_near never answers
        lines.append(",".join(parts))
    s = StreamRunner(_pipe(arm), LineSource(arm, lines, name="t", batch=8)).run()
    assert s.frames_out == len(lines) and s.capture["units_excluded"]["ua_near"]["missing"] == len(lines)


def test_rejected_flag_survives_chunks_over_512_frames(arm):
    sim = am.simulate(arm, am.make_motion("swing", arm), duration_s=16.0, rate_hz=100.0, errors=am.IDEAL, seed=0)
    lines = _lines(sim.recording)
    feed = lines[:700] + ["garbage,line"] + lines[700:]
    runner = StreamRunner(_pipe(arm), LineSource(arm, feed, name="t", batch=2000))
    tables = []
    runner.listeners.append(tables.append)
    runner.run()
    fl = np.concatenate([t.extra["stream_flags"] for t in tables])
    assert len(fl) == len(lines) and max(len(t) for t in tables) == 512
    assert np.flatnonzero(fl & 2).tolist() == [700]


def test_sigterm_stops_the_stream_like_ctrl_c_with_summary_json(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), OPENBLAS_NUM_THREADS="1")
    p = subprocess.Popen([sys.executable, "-m", "accmocap", "stream", "arm", "--source", "sim:swing", "--out",
                          str(tmp_path / "o"), "--method", "gravity"], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    angles = tmp_path / "o" / "angles.csv"
    t0 = time.time()
    while time.time() - t0 < 60 and (not angles.exists() or len(angles.read_text().splitlines()) < 5):
        time.sleep(0.1)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    assert "terminated (SIGTERM)" in out and "Traceback" not in err
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["stop_reason"] == "terminated (SIGTERM)" and summary["frames_out"] >= 4


def test_live_view_refuses_foreign_host_and_origin(arm):
    pytest.importorskip("aiohttp", reason="the live view needs the optional aiohttp (pip install \"accmocap[live]\")")
    from accmocap.live import LiveServer
    with LiveServer(arm, port=0) as srv:
        def get(path, host, origin=None, upgrade=False):
            c = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=10)
            h = {"Host": host}
            if origin:
                h["Origin"] = origin
            if upgrade:
                h.update({"Upgrade": "websocket", "Connection": "Upgrade", "Sec-WebSocket-Version": "13",
                          "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="})
            c.request("GET", path, headers=h)
            status = c.getresponse().status
            c.close()
            return status
        here = f"127.0.0.1:{srv.port}"
        assert get("/model.json", here) == 200
        assert get("/model.json", f"localhost:{srv.port}") == 200
        assert get("/model.json", f"evil.example:{srv.port}") == 403          # DNS rebinding
        assert get("/model.json", "127.0.0.1:1") == 403                        # another port
        assert get("/ws", here, origin=f"http://{here}", upgrade=True) == 101
        assert get("/ws", here, origin="http://evil.example", upgrade=True) == 403
        assert get("/ws", here, origin="null", upgrade=True) == 403


@pytest.mark.parametrize("edit, match", [
    (('name = "elbow"', 'name = "stream"'), "'stream_flags'.*clash"),
    (('name = "ua_near"', 'name = "ua,near"'), "not a valid name"),
    (('name = "ua_near"', 'name = "ua\\nnear"'), "not a valid name"),
    (('name = "elbow"', 'name = 5'), "'name' must be a string"),
    (('name = "elbow"', 'name = {a = 1}'), "'name' must be a string"),
    (('limits = [[-10, 190]]', 'limits = [[nan, 190]]'), "finite"),
    (('limits = [[-10, 190]]', 'limits = [[-10, 1e9]]'), r"within \+-360"),
    (('position = [0.0, -0.10, 0.0]', 'position = ["0", "-0.1", "0"]'), "without quotes"),
    (('origin = [0.0, -0.30, 0.0]', 'origin = [0.0, true, 0.0]'), "true/false are not numbers"),
    (('name = "arm"', 'name = "arm\\nx"'), "control character"),
])
def test_bad_names_and_numbers_in_a_model_are_refused(edit, match):
    assert edit[0] in ARM_TOML, edit[0]
    with pytest.raises(ModelError, match=match):
        am.model_from_toml(ARM_TOML.replace(edit[0], edit[1], 1), source="m.toml")


def test_names_that_look_alike_but_make_distinct_columns_are_accepted():
    # the suffixes keep kinds apart (<joint>_<k>, <joint>_flags, <unit>_x, <unit>_status): a unit named
    # elbow_flags makes elbow_flags_x and elbow_flags_status, no clash; a joint named time makes time_1
    text = ARM_TOML.replace('name = "ua_near"', 'name = "elbow_flags"', 1).replace('name = "elbow"', 'name = "time"', 1)
    m = am.model_from_toml(text)
    assert "elbow_flags" in m.unit_names and "time_1" in m.dof_names


@pytest.mark.parametrize("cell", ["1_5", "\uff11", "\u0661"])         # underscore, fullwidth 1, Arabic-Indic 1
def test_recording_cells_that_python_float_accepts_but_are_not_plain_numbers(cell, arm, arm_sim, tmp_path):
    p = tmp_path / "r.csv"
    write_recording_csv(p, arm_sim.recording)
    lines = p.read_text().splitlines()
    parts = lines[3].split(",")
    parts[2] = cell
    lines[3] = ",".join(parts)
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(RecordingFormatError, match=r"row 4, column 'ua_near_y': .* is not a number"):
        am.read_recording_csv(p, arm)
    feed = _lines(arm_sim.recording)
    q = feed[3].split(",")
    q[3] = cell
    lp = LineParser(arm, "t")
    lp.parse(feed[0])
    assert lp.parse(",".join(q)) is None and lp.malformed == 1


def test_recording_reading_beyond_1e6_g_is_an_error_in_both_readers(arm, arm_sim, tmp_path):
    from accmocap.io.blocks import iter_recording_blocks
    p = tmp_path / "r.csv"
    write_recording_csv(p, arm_sim.recording)
    lines = p.read_text().splitlines()
    parts = lines[7].split(",")
    parts[5] = "1e308"
    lines[7] = ",".join(parts)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingFormatError, match=r"row 8, column 'ua_far_y': 1e\+308 is beyond"):
        am.read_recording_csv(p, arm)
    with pytest.raises(RecordingFormatError, match=r"row 8, column 'ua_far_y'"):
        list(iter_recording_blocks(p, arm, block_rows=4))


def test_calibration_unknown_top_level_field_is_an_error(tmp_path):
    with pytest.raises(CalibrationError, match="unknown top-level field.*'extra'"):
        read_calibration(_cal_file(tmp_path, top_extra={"extra": 1}))


@pytest.mark.parametrize("value", ["NaN", "Infinity", "true", "0", "-1"])
def test_calibration_range_g_must_be_a_positive_finite_number(value, tmp_path):
    p = tmp_path / "cal.json"
    p.write_text('{"format": "accmocap-calibration", "version": 1, "units": {"ua_near": {"range_g": %s}}}' % value)
    with pytest.raises(CalibrationError, match="range_g|NaN or Infinity"):
        read_calibration(p)


def test_calibration_unit_null_means_not_calibrated(tmp_path, arm):
    p = _cal_file(tmp_path, units={"ua_near": {"bias_g": [0.01, 0.0, 0.0]}, "ua_far": None})
    cal = load_calibrations([p], arm)
    assert set(cal.units) == {"ua_near"}


def _angles_text(captured):
    return captured.read_text().splitlines()


@pytest.mark.parametrize("cell, match", [("nan", "time is nan"), ("inf", "time is inf")])
def test_export_refuses_nan_or_infinite_time(cell, match, captured, tmp_path, capsys):
    lines = _angles_text(captured)
    parts = lines[5].split(",")
    parts[0] = cell
    lines[5] = ",".join(parts)
    p = tmp_path / "a.csv"
    p.write_text("\n".join(lines) + "\n")
    rc, _, err = _cli(["export", str(p), "--model", "arm", "--out", str(tmp_path / "x.bvh")], capsys)
    assert rc == 2 and match in err and "row 6" in err and not (tmp_path / "x.bvh").exists()


def test_export_refuses_an_infinite_angle(captured, tmp_path, capsys):
    lines = _angles_text(captured)
    parts = lines[5].split(",")
    parts[2] = "-inf"
    lines[5] = ",".join(parts)
    p = tmp_path / "a.csv"
    p.write_text("\n".join(lines) + "\n")
    rc, _, err = _cli(["export", str(p), "--model", "arm", "--out", str(tmp_path / "x.mot")], capsys)
    assert rc == 2 and "infinite" in err and "row 6" in err


def test_export_of_a_captures_angles_with_nan_writes_zero_with_a_warning(captured, tmp_path, capsys):
    lines = _angles_text(captured)
    for i in (3, 4):
        parts = lines[i].split(",")
        parts[1] = "nan"                   # a DOF the method could not observe in two samples
        lines[i] = ",".join(parts)
    p = tmp_path / "a.csv"
    p.write_text("\n".join(lines) + "\n")
    rc, out, err = _cli(["export", str(p), "--model", "arm", "--out", str(tmp_path / "x.bvh")], capsys)
    assert rc == 0 and "warning" in err and "NaN" in err
    motion = (tmp_path / "x.bvh").read_text().split("MOTION")[1].splitlines()
    assert "nan" not in "".join(motion).lower()


def test_export_does_not_overwrite_without_force(captured, tmp_path, capsys):
    out = tmp_path / "x.mot"
    out.write_text("keep me")
    rc, _, err = _cli(["export", str(captured), "--model", "arm", "--out", str(out)], capsys)
    assert rc == 2 and "--force" in err and out.read_text() == "keep me"
    rc, _, err = _cli(["export", str(captured), "--model", "arm", "--out", str(out), "--force"], capsys)
    assert rc == 0 and out.read_text() != "keep me"


# =============================================================================== memory
def test_capture_in_blocks_equals_capture_of_the_whole_file(arm, tmp_path):
    sim = am.simulate(arm, am.make_motion("arm-swing", arm), duration_s=30.0, rate_hz=100.0, errors=am.REALISTIC,
                      seed=1)
    write_recording_csv(tmp_path / "r.csv", sim.recording)
    truth = tmp_path / "truth.csv"
    from accmocap.io.tables import write_angles_csv
    write_angles_csv(truth, sim.truth)
    noise = {u: np.eye(3) * 25e-6 for u in arm.unit_names}       # fixed: the estimate then cannot differ
    opts = {"noise_cov_g2": noise}
    whole = capture_files(arm, tmp_path / "r.csv", tmp_path / "w", method="gravity", truth=truth,
                                     method_options=opts, runner=lambda p, r: p.run(r))
    blocks = capture_files(arm, tmp_path / "r.csv", tmp_path / "b", method="gravity", truth=truth,
                                      method_options=opts, block_rows=997)       # 4 blocks, not a chunk multiple
    assert (tmp_path / "w/angles.csv").read_text() == (tmp_path / "b/angles.csv").read_text()
    sw, sb = whole.summary, blocks.summary
    assert {k: sw[k] for k in ("frames_in", "frames_out", "units_excluded", "joint_flags")} == \
        {k: sb[k] for k in ("frames_in", "frames_out", "units_excluded", "joint_flags")}
    for d, e in sw["errors_deg"].items():      # running sums: equal up to the order of summation
        assert sb["errors_deg"][d]["samples"] == e["samples"]
        assert sb["errors_deg"][d]["rmse"] == pytest.approx(e["rmse"], rel=1e-9)
        assert sb["errors_deg"][d]["max"] == e["max"]
    assert blocks.frames == len(sim.recording) and blocks.result is None
    # with the noise estimated, a recording of one block gives what it gave before (the whole file)
    one = capture_files(arm, tmp_path / "r.csv", tmp_path / "o", method="gravity")
    ref = capture_files(arm, tmp_path / "r.csv", tmp_path / "ref", method="gravity",
                                   runner=lambda p, r: p.run(r))
    assert (tmp_path / "o/angles.csv").read_text() == (tmp_path / "ref/angles.csv").read_text()
    assert one.summary["noise"] == ref.summary["noise"]


def test_block_reader_names_the_right_row_across_blocks(arm, arm_sim, tmp_path):
    from accmocap.io.blocks import iter_recording_blocks
    p = tmp_path / "r.csv"
    write_recording_csv(p, arm_sim.recording)
    lines = p.read_text().splitlines()
    lines[11], lines[12] = lines[12], lines[11]          # rows 12 and 13 swapped: 13 has the earlier time
    p.write_text("\n".join(lines) + "\n")
    for block_rows in (5, 11, 1000):                      # the swap at a block boundary and inside a block
        with pytest.raises(RecordingFormatError, match="row 13, column 'time'"):
            list(iter_recording_blocks(p, arm, block_rows))
    lines[11], lines[12] = lines[12], lines[11]
    p.write_text("\n".join(lines[:20]) + "\n\n" + "\n".join(lines[20:]) + "\n\n\n")    # a blank line inside
    for block_rows in (5, 19, 20, 1000):
        with pytest.raises(RecordingFormatError, match="row 21: has 0 values"):
            list(iter_recording_blocks(p, arm, block_rows))
    p.write_text("\n".join(lines) + "\n\n\n")                                           # blank lines at the end
    for block_rows in (5, len(lines) - 1, 1000):
        got = list(iter_recording_blocks(p, arm, block_rows))
        assert sum(len(b) for b in got) == len(arm_sim.recording)


def test_latency_histogram_is_fixed_size_and_close_to_the_exact_percentiles():
    rng = np.random.default_rng(0)
    lat = rng.lognormal(np.log(2e-4), 1.0, 200_000)
    h = LatencyHistogram()
    size = h.counts.nbytes
    for a in range(0, len(lat), 1000):
        h.add(lat[a:a + 1000])
    assert h.counts.nbytes == size and h.n == len(lat) and h.max_s == lat.max()
    for p in (50, 99):
        # 200 bins per decade: a bin spans a factor 10**(1/200) = 1.0116, its centre is within 0.6 %
        assert h.percentile_s(p) == pytest.approx(np.percentile(lat, p), rel=0.012)


def test_stream_keeps_no_per_frame_list(arm):
    sim = am.simulate(arm, am.make_motion("swing", arm), duration_s=20.0, rate_hz=100.0, errors=am.IDEAL, seed=0)
    runner = StreamRunner(_pipe(arm), LineSource(arm, _lines(sim.recording), name="t", batch=64))
    s = runner.run()
    assert s.latency_ms["frames"] == 2000 and runner._lat_list is None
    with pytest.raises(AccmocapError, match="record_latencies"):
        runner.latencies_ms()
