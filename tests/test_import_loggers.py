"""Logger formats (issue 13, item 3) through a maintained reader: ActiGraph .gt3x via pygt3x, on a small
file made here in the GT3X layout (a zip of info.txt and log.bin events: 8-byte header separator 0x1E,
type, Unix second, payload size; the payload; a checksum), read back to the values written."""

import io
import os
import struct
import zipfile

import numpy as np
import pytest

from accmocap.cli import main
from accmocap.io.importer import import_recording, load_import_spec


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
