"""Logger formats (issue 13, item 3) through a maintained reader, each on a small file made here from the
format's public description and read back to the values written:

* ActiGraph .gt3x via pygt3x: a zip of info.txt and log.bin events (8-byte header: separator 0x1E, type,
  Unix second, payload size; the payload; a checksum);
* Axivity .cwa via scikit-digital-health (Open Movement's layout, cwa.h): a 1024-byte 'MD' metadata
  block, then 512-byte 'AX' data blocks (a 30-byte header with the packed RTC time, the rate code and the
  sample-format byte; 80 samples of 3 int16 (unpacked), 120 32-bit words of 3 x 10 bits and a 2-bit
  exponent (packed) or 40 samples of 6 int16 (AX6: gyroscope then accelerometer); a 16-bit checksum
  that makes the block's word sum zero);
* GENEActiv .bin via scikit-digital-health: a 59-line text header (the rate on line 20, the calibration
  gain and offset per axis on lines 48-53, the number of pages on line 58), then pages of 10 lines
  ("Recorded Data", ..., "Page Time:...", ..., and 300 samples as 12 hex digits each: x, y, z as 12-bit
  two's complement, then light and button); g = (raw * 100 - offset) / gain.
"""

import datetime as dt
import io
import math
import os
import platform
import struct
import sys
import zipfile

import numpy as np
import pytest

from accmocap.cli import main
from accmocap.errors import AccmocapWarning, InputFileError, MissingDependencyError
from accmocap.io.importer import import_recording, load_import_spec, parse_import_spec


@pytest.fixture
def pygt3x():
    try:
        import pygt3x
    except ImportError:
        if os.environ.get("CI") == "true" and not os.environ.get("ACCMOCAP_CORE_ONLY"):
            pytest.fail("CI=true but pygt3x (test extra) is not installed")
        pytest.skip("pygt3x (the .gt3x reader) is not installed: pip install 'accmocap[loggers]'")
    return pygt3x


def _event(kind: int, t: int, payload: bytes) -> bytes:
    head = struct.pack("<BBLH", 0x1E, kind, t, len(payload))
    c = 0x1E ^ kind
    for b in t.to_bytes(4, "little") + len(payload).to_bytes(4, "little") + payload:
        c ^= b
    return head + payload + bytes([~c & 0xFF])


def write_gt3x(path, counts: np.ndarray, rate: int, scale: float, t0: int = 1_700_000_000):
    """counts (N, 3) int16, N a multiple of rate: one Activity2 event (type 26) per second."""
    log = io.BytesIO()
    for s in range(len(counts) // rate):
        log.write(_event(26, t0 + s, counts[s * rate:(s + 1) * rate].astype("<i2").tobytes()))
    info = (f"Serial Number: TEST0001\nDevice Type: wGT3XBT\nFirmware: 1.9.2\nSample Rate: {rate}\n"
            f"Start Date: 0\nStop Date: 0\nLast Sample Time: 0\nAcceleration Scale: {scale}\n"
            "Acceleration Min: -8.0\nAcceleration Max: 8.0\n")
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("info.txt", info)
        z.writestr("log.bin", log.getvalue())


def test_gt3x_reads_to_the_values_written(pygt3x, tmp_path):
    rng = np.random.default_rng(0)
    rate, scale = 30, 256.0
    g = rng.normal(size=(90, 3)) * 0.3 + [0, 1, 0]
    counts = np.round(g * scale).astype(np.int16)
    write_gt3x(tmp_path / "a.gt3x", counts, rate, scale)
    res = import_recording(load_import_spec("actigraph-gt3x"), [tmp_path / "a.gt3x"])
    # pygt3x divides the counts by the file's Acceleration Scale: exactly counts / 256 (float32 in pandas)
    np.testing.assert_allclose(res.recording.f_g[:, 0], counts / scale, atol=1e-6)
    np.testing.assert_allclose(np.diff(res.recording.time_s), 1.0 / rate, atol=1e-6)
    assert res.recording.time_s[0] == pytest.approx(1_700_000_000.0)


def test_gt3x_imports_and_captures_with_the_shipped_model(pygt3x, tmp_path):
    rate, scale = 30, 256.0
    t = np.arange(300) / rate
    q = np.radians(20) * np.sin(2 * np.pi * 0.2 * t)          # a slow tilt about z
    g = np.column_stack([np.sin(q), np.cos(q), 0 * q])
    write_gt3x(tmp_path / "b.gt3x", np.round(g * scale).astype(np.int16), rate, scale)
    assert main(["import", "actigraph-gt3x", str(tmp_path / "b.gt3x"), "--out", str(tmp_path / "r.csv"),
                 "--model-out", str(tmp_path / "m.toml")]) == 0
    assert main(["capture", str(tmp_path / "m.toml"), str(tmp_path / "r.csv"), "--out", str(tmp_path / "cap"),
                 "--method", "gravity"]) == 0
    data = np.loadtxt(tmp_path / "cap" / "angles.csv", delimiter=",", skiprows=1)
    # the tilt about z is the second angle of "yzx" (the heading, about y, is NaN); 0.5 deg: the
    # counts' quantisation (1/256 g is 0.22 deg)
    np.testing.assert_allclose(data[:, 2], np.degrees(q), atol=0.5)


# ---------------------------------------------------------------------------- Axivity .cwa, GENEActiv .bin
# scikit-digital-health publishes wheels for x86-64 Linux and Windows only (pyproject.toml's marker)
_SKDH_WHEELS = (sys.platform == "linux" and platform.machine() == "x86_64") or \
    (sys.platform == "win32" and platform.machine() == "AMD64")


@pytest.fixture
def skdh():
    try:
        import skdh.io
    except ImportError:
        if os.environ.get("CI") == "true" and not os.environ.get("ACCMOCAP_CORE_ONLY") and _SKDH_WHEELS:
            pytest.fail("CI=true but scikit-digital-health (test extra) is not installed")
    return pytest.importorskip("skdh.io", reason="scikit-digital-health (the .cwa and .bin reader) is not "
                                                 "installed: pip install 'accmocap[loggers]'")


T0 = 1_700_000_000      # 2023-11-14 22:13:20


def _cwa_time(t: int) -> int:
    """The packed RTC value: (year - 2000) << 26 | month << 22 | day << 17 | hour << 12 | minute << 6 | second."""
    d = dt.datetime.fromtimestamp(t, dt.timezone.utc)
    return (d.year - 2000) << 26 | d.month << 22 | d.day << 17 | d.hour << 12 | d.minute << 6 | d.second


def write_cwa(path, counts: np.ndarray, packing: str = "unpacked", rate_code: int = 10, t0: int = T0,
              gyro: np.ndarray | None = None, gyro_code: int = 3):
    """counts (N, 3) in 1/256 g (N a multiple of the samples per block); rate 3200 / 2^(15 - code) Hz
    (10: 100 Hz), range +-8 g. packing "unpacked" (80 x 3 int16), "packed" (120 x 3 x 10 bits with an
    exponent; counts must be multiples of 2^e where |c| > 511) or "ax6" (40 x 6 int16, ``gyro`` (N, 3) in
    units of range / 32768, range 8000 / 2^gyro_code deg/s). Each block's whole-second timestamp is
    valid at sample ``timestampOffset`` (the first whole second in or after the block)."""
    freq = 3200 / (1 << (15 - rate_code))
    per = {"unpacked": 80, "packed": 120, "ax6": 40}[packing]
    hdr = bytearray(b"\xff" * 1024)
    struct.pack_into("<2sHBHIH", hdr, 0, b"MD", 1020, 0x64 if packing == "ax6" else 0x17, 7, 1, 0)
    hdr[35] = gyro_code if packing == "ax6" else 0          # sensorConfig: accelerometer only, or gyro range
    hdr[36] = rate_code | 1 << 6                            # rate code, range 16 >> 1 = 8 g
    out = bytearray(hdr)
    for k in range(len(counts) // per):
        c = counts[k * per:(k + 1) * per]
        start = t0 + k * per / freq
        sec = math.ceil(start - 1e-9)
        head = struct.pack("<2sHHIIIHHBBBBhH", b"AX", 508, 0, 1, k, _cwa_time(sec),
                           (gyro_code << 10) if packing == "ax6" else 0, 0, 0, 0, rate_code | 1 << 6,
                           {"unpacked": 0x32, "packed": 0x30, "ax6": 0x62}[packing], round((sec - start) * freq), per)
        if packing == "packed":
            words = []
            for v in c.astype(int):
                e = next(e for e in range(4) if np.all(np.abs(v) >> e <= 511))
                assert np.all(v % (1 << e) == 0)
                x, y, z = ((int(a) >> e) & 0x3FF for a in v)
                words.append(e << 30 | z << 20 | y << 10 | x)
            data = struct.pack("<120I", *words)
        elif packing == "ax6":
            data = np.hstack([gyro[k * per:(k + 1) * per], c]).astype("<i2").tobytes()
        else:
            data = c.astype("<i2").tobytes()
        block = head + data
        out += block + struct.pack("<H", -sum(struct.unpack("<255H", block)) & 0xFFFF)
    with open(path, "wb") as f:
        f.write(out)


GAIN, OFFSET = (25600, 25500, 25700), (0, 300, -500)


def write_bin(path, raw: np.ndarray, rate: int = 50, pages: int | None = None):
    """raw (N, 3) 12-bit readings (N a multiple of 300), GENEActiv's layout with CRLF line ends;
    ``pages``: the header's page count (default: the pages written)."""
    n = len(raw) // 300
    start = dt.datetime.fromtimestamp(T0, dt.timezone.utc)
    head = ["Device Identity", "Device Unique Serial Code:012345", "Device Type:GENEActiv", "Device Model:1.1",
            "Device Firmware:GENEActiv 2.2", "Calibration Date:2023-01-01 00:00:00:000", "",
            "Device Capabilities", "Accelerometer Range:-8 to 8", "Accelerometer Resolution:0.0039",
            "Accelerometer Units:g", "Light Meter Range:0 to 3000", "Light Meter Resolution:5",
            "Light Meter Units:lux", "Temperature Sensor Range:0 to 60", "Temperature Sensor Resolution:0.25",
            "Temperature Sensor Units:deg. C", "", "Configuration Info", f"Measurement Frequency:{rate} Hz",
            "Measurement Period:168 Hours", f"Start Time:{start:%Y-%m-%d %H:%M:%S}:000", "Time Zone:GMT +00:00",
            "", "Trial Info", "Study Centre:", "Study Code:", "Investigator ID:", "Exercise Type:",
            "Config Operator ID:", "Config Time:2023-11-14 22:00:00:000", "Config Notes:",
            "Extract Operator ID:", "Extract Time:2023-11-15 10:00:00:000", "Extract Notes:", "",
            "Subject Info", "Device Location Code:left wrist", "Subject Code:", "Date of Birth:", "Sex:",
            "Height:", "Weight:", "Handedness Code:", "Subject Notes:", "", "Calibration Data",
            f"x gain:{GAIN[0]}", f"x offset:{OFFSET[0]}", f"y gain:{GAIN[1]}", f"y offset:{OFFSET[1]}",
            f"z gain:{GAIN[2]}", f"z offset:{OFFSET[2]}", "Volts:300", "Lux:800", "", "Memory Status",
            f"Number of Pages:{n if pages is None else pages}", ""]
    assert len(head) == 59
    lines = head
    for p in range(n):
        t = start + dt.timedelta(seconds=p * 300 / rate)
        hexs = "".join("".join(f"{int(v) & 0xFFF:03X}" for v in s) + "000" for s in raw[p * 300:(p + 1) * 300])
        lines += ["Recorded Data", "Device Unique Serial Code:012345", f"Sequence Number:{p}",
                  f"Page Time:{t:%Y-%m-%d %H:%M:%S}:{t.microsecond // 1000:03d}", "Unassigned:",
                  "Temperature:25.0", "Battery voltage:4.1", "Device Status:Recording",
                  f"Measurement Frequency:{float(rate)}", hexs]
    with open(path, "w", newline="") as f:
        f.write("\r\n".join(lines) + "\r\n")


def _counts(n, seed=0, step=1):
    g = np.random.default_rng(seed).normal(size=(n, 3)) * 0.3 + [0, 1, 0]
    return (np.round(g * 256 / step) * step).astype(int)


@pytest.mark.parametrize("packing", ["unpacked", "packed"])
def test_cwa_reads_to_the_values_written(skdh, tmp_path, packing):
    counts = _counts(240)
    if packing == "packed":          # a few samples beyond 10 bits: the exponent (multiples of 4, 8)
        counts[::7] = [1200, -2040, 600]
    write_cwa(tmp_path / "a.cwa", counts, packing)
    res = import_recording(load_import_spec("axivity-cwa"), [tmp_path / "a.cwa"])
    np.testing.assert_array_equal(res.recording.f_g[:, 0], counts / 256)       # 1/256 g, exactly
    # 100 Hz from the rate code; the time of a sample is T0 + i / 100 (float64 near 1.7e9: 2.4e-7 s)
    np.testing.assert_allclose(res.recording.time_s - T0, np.arange(240) / 100, atol=1e-6)


def test_cwa_ax6_gyroscope_through_a_spec(skdh, tmp_path):
    counts, gyro = _counts(120, 1), np.random.default_rng(2).integers(-3000, 3000, size=(120, 3))
    write_cwa(tmp_path / "CWA-DATA.CWA", counts, "ax6", gyro=gyro)     # the logger's own name, upper case
    spec = parse_import_spec('[read]\nformat = "cwa"\n[time]\ncolumn = "time"\n[gyro]\nunit = "deg/s"\n'
                             '[[units]]\nname = "logger"\nx = "X"\ny = "Y"\nz = "Z"\n'
                             'gx = "GX"\ngy = "GY"\ngz = "GZ"\n')
    res = import_recording(spec, [tmp_path])
    np.testing.assert_array_equal(res.recording.f_g[:, 0], counts / 256)
    # range 8000 / 2^3 = 1000 deg/s over 32768, in rad/s
    np.testing.assert_allclose(res.gyro_radps[:, 0], np.radians(gyro * 1000 / 32768), rtol=1e-12)
    np.testing.assert_allclose(res.recording.time_s - T0, np.arange(120) / 100, atol=1e-6)


def test_bin_reads_to_the_values_written(skdh, tmp_path):
    raw = np.random.default_rng(3).integers(-2048, 2048, size=(600, 3))
    write_bin(tmp_path / "a.bin", raw)
    res = import_recording(load_import_spec("geneactiv-bin"), [tmp_path / "a.bin"])
    g = (raw * 100.0 - OFFSET) / GAIN                        # the header's calibration, per axis
    np.testing.assert_allclose(res.recording.f_g[:, 0], g, rtol=0, atol=1e-12)
    # two pages of 300 samples at 50 Hz: the second page's time is 6 s after the first
    np.testing.assert_allclose(res.recording.time_s - T0, np.arange(600) / 50, atol=1e-6)


@pytest.mark.parametrize("spec,name", [("axivity-cwa", "s.cwa"), ("geneactiv-bin", "s.bin")])
def test_the_documented_command_imports_a_logger_file(skdh, tmp_path, spec, name):
    counts = _counts(300)
    if spec == "axivity-cwa":
        write_cwa(tmp_path / name, counts[:240])
        want = counts[:240] / 256
    else:
        write_bin(tmp_path / name, counts)
        want = (counts * 100.0 - OFFSET) / GAIN
    assert main(["import", spec, str(tmp_path / name), "--out", str(tmp_path / "r.csv"),
                 "--model-out", str(tmp_path / "m.toml")]) == 0
    data = np.loadtxt(tmp_path / "r.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(data[:, 1:4], want, atol=1e-5)
    assert (tmp_path / "m.toml").exists()


def _bad_files(tmp_path):
    ok = tmp_path / "ok.cwa"
    write_cwa(ok, _counts(160))
    good = ok.read_bytes()
    corrupt = bytearray(good)
    corrupt[1024 + 100] ^= 0xFF                      # a sample byte: the block's checksum fails
    write_bin(tmp_path / "ok.bin", _counts(300))
    text = (tmp_path / "ok.bin").read_bytes()
    return {
        "cwa": {"junk.cwa": b"hello, world\n" * 200,
                "header-only.cwa": good[:1024],      # skdh's Fortran reader would end the process here
                "text.cwa": text,
                "corrupt.cwa": bytes(corrupt)},
        "bin": {"junk.bin": b"hello, world\n" * 200,   # skdh's C reader would crash on these two
                "cwa.bin": good,
                "no-pages.bin": b"\r\n".join(text.split(b"\r\n")[:59]) + b"\r\n",
                "no-calibration.bin": text.replace(b"Calibration Data", b"Calibration"),   # skdh: never returns
                "no-rate.bin": text.replace(b"Measurement Frequency:50 Hz", b"Measurement Frequency"),
                "long-line-19.bin": text.replace(b"Configuration Info", b"Configuration Info" + b" " * 300),
                "short-page.bin": text[:-2000]},
    }


@pytest.mark.parametrize("fmt", ["cwa", "bin"])
def test_a_file_not_of_the_format_is_one_line_naming_it(skdh, tmp_path, fmt, capsys):
    spec = {"cwa": "axivity-cwa", "bin": "geneactiv-bin"}[fmt]
    what = {"cwa": "an Axivity .cwa file", "bin": "a GENEActiv .bin file"}[fmt]
    for name, content in _bad_files(tmp_path)[fmt].items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(InputFileError) as ei:
            import_recording(load_import_spec(spec), [tmp_path / name])
        msg = str(ei.value)
        assert f"cannot read '{tmp_path / name}' as {what}" in msg and "\n" not in msg, (name, msg)
    assert main(["import", spec, str(tmp_path / f"junk.{fmt}"), "--out", str(tmp_path / "r.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "junk." + fmt in err[0]


def test_a_bin_with_notes_over_several_lines_reads(skdh, tmp_path):
    """skdh finds the calibration by its line 'Calibration Data' (0.17): notes may take more lines."""
    raw = _counts(300, 5)
    write_bin(tmp_path / "n.bin", raw)
    text = (tmp_path / "n.bin").read_bytes()
    (tmp_path / "n.bin").write_bytes(text.replace(b"Subject Notes:", b"Subject Notes:" + b"n" * 600 + b"\r\nmore"))
    res = import_recording(load_import_spec("geneactiv-bin"), [tmp_path / "n.bin"])
    np.testing.assert_allclose(res.recording.f_g[:, 0], (raw * 100.0 - OFFSET) / GAIN, atol=1e-12)


def test_a_truncated_bin_reads_its_pages_and_warns(skdh, tmp_path):
    raw = _counts(600, 4)
    write_bin(tmp_path / "t.bin", raw[:300], pages=2)         # the header promises a page the file lacks
    with pytest.warns(AccmocapWarning, match="t.bin'.*empty block"):
        res = import_recording(load_import_spec("geneactiv-bin"), [tmp_path / "t.bin"])
    np.testing.assert_allclose(res.recording.f_g[:, 0], (raw[:300] * 100.0 - OFFSET) / GAIN, atol=1e-12)


@pytest.mark.parametrize("spec,name,modules,package", [
    ("axivity-cwa", "s.cwa", ("skdh", "skdh.io"), "scikit-digital-health"),
    ("geneactiv-bin", "s.bin", ("skdh", "skdh.io"), "scikit-digital-health"),
    ("actigraph-gt3x", "s.gt3x", ("pygt3x", "pygt3x.reader"), "pygt3x")])
def test_without_the_package_one_line_names_the_extra(monkeypatch, tmp_path, capsys, spec, name, modules, package):
    (tmp_path / name).write_bytes(b"\0" * 2048)
    for m in modules:                                         # the import fails, installed or not
        monkeypatch.setitem(sys.modules, m, None)
    with pytest.raises(MissingDependencyError, match=package + r".*pip install \"accmocap\[loggers\]\""):
        import_recording(load_import_spec(spec), [tmp_path / name])
    assert main(["import", spec, str(tmp_path / name), "--out", str(tmp_path / "r.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pip install "accmocap[loggers]"' in err[0]


def test_an_installed_package_that_cannot_load_is_one_line(monkeypatch, tmp_path):
    """e.g. a compiled library of skdh's dependencies missing: OSError on import, said in one line."""
    import types

    from accmocap import _optional

    def fail(name):
        raise OSError("libgomp.so.1: cannot open shared object file")

    monkeypatch.setattr(_optional, "importlib", types.SimpleNamespace(import_module=fail))
    (tmp_path / "s.cwa").write_bytes(b"\0" * 2048)
    with pytest.raises(MissingDependencyError, match=r"installed but cannot be imported \(libgomp") as ei:
        import_recording(load_import_spec("axivity-cwa"), [tmp_path / "s.cwa"])
    assert "\n" not in str(ei.value) and 'pip install "accmocap[loggers]"' in str(ei.value)
