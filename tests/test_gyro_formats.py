"""Gyroscope columns in recordings and in the stream protocol (docs/formats.md).

A recording may carry ``<unit>_gx, _gy, _gz`` (rad/s, unit frame) for some of its units; an
accelerometer-only recording reads and writes exactly as before.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from accmocap.errors import RecordingFormatError
from accmocap.io.tables import Recording, read_recording_csv, recording_columns, write_recording_csv
from accmocap.model import load_model
from accmocap.stream.protocol import LineParser, format_line, header_line
from accmocap.stream.sources import FileSource


@pytest.fixture
def arm():
    return load_model("arm")


def _rec(model, has, n=7, seed=0):
    rng = np.random.default_rng(seed)
    k = len(model.units)
    om = rng.normal(0, 2.0, (n, k, 3)) if any(has) else None
    return Recording(np.arange(n) * 0.01, rng.normal(0, 1, (n, k, 3)), model.unit_names, om, np.array(has))


@settings(max_examples=20, deadline=None)
@given(st.lists(st.booleans(), min_size=4, max_size=4))
def test_recording_round_trip_any_mix_of_gyro_units(tmp_path_factory, has):
    model = load_model("arm")
    rec = _rec(model, has)
    p = tmp_path_factory.mktemp("rt") / "rec.csv"
    write_recording_csv(p, rec)
    back = read_recording_csv(p, model)
    assert back.has_gyro.tolist() == has
    # 9 significant digits in the file: relative error below 1e-8
    np.testing.assert_allclose(back.f_g, rec.f_g, rtol=1e-8, atol=1e-12)
    if any(has):
        np.testing.assert_allclose(back.omega_radps[:, back.has_gyro], rec.omega_radps[:, rec.has_gyro],
                                   rtol=1e-8, atol=1e-12)
        assert np.isnan(back.omega_radps[:, ~back.has_gyro]).all()
    else:
        assert back.omega_radps is None


def test_accelerometer_only_file_is_unchanged(tmp_path, arm):
    """Without gyroscopes the writer writes the model's columns, as before, and the reader gives no
    angular velocity."""
    rec = _rec(arm, [False] * 4)
    p = tmp_path / "rec.csv"
    write_recording_csv(p, rec)
    lines = p.read_text().splitlines()
    assert lines[0] == ",".join(arm.recording_columns)
    expected = np.column_stack([rec.time_s, rec.f_g.reshape(len(rec), -1)])
    np.testing.assert_array_equal(np.loadtxt(p, delimiter=",", skiprows=1),
                                  np.loadtxt([",".join(["%.6f" % r[0]] + ["%.9g" % v for v in r[1:]])
                                              for r in expected], delimiter=","))
    back = read_recording_csv(p, arm)
    assert back.omega_radps is None and not back.has_gyro.any() and back.gyro_units == []


def test_mixed_header_layout_and_values(tmp_path, arm):
    rec = _rec(arm, [True, False, False, True])
    p = tmp_path / "rec.csv"
    write_recording_csv(p, rec)
    header = p.read_text().splitlines()[0].split(",")
    assert header[:8] == ["time", "ua_near_x", "ua_near_y", "ua_near_z", "ua_near_gx", "ua_near_gy",
                          "ua_near_gz", "ua_far_x"]
    assert header == recording_columns(arm.unit_names, [True, False, False, True])
    back = read_recording_csv(p, arm)
    assert back.gyro_units == ["ua_near", "fa_far"]


def test_gyro_columns_at_the_end_are_read(tmp_path, arm):
    """An importer may write every accelerometer column first, then the gyroscope columns."""
    cols = arm.recording_columns + ["fa_near_gx", "fa_near_gy", "fa_near_gz"]
    row = [0.0] + [0.1 * i for i in range(12)] + [1.5, -2.5, 3.5]
    p = tmp_path / "r.csv"
    p.write_text(",".join(cols) + "\n" + ",".join(map(str, row)) + "\n"
                 + ",".join(map(str, [0.01] + row[1:])) + "\n")
    rec = read_recording_csv(p, arm)
    assert rec.gyro_units == ["fa_near"]
    np.testing.assert_array_equal(rec.omega_radps[0, 2], [1.5, -2.5, 3.5])
    np.testing.assert_array_equal(rec.f_g[0].ravel(), row[1:13])


@pytest.mark.parametrize("cols, match", [
    (["ua_near_gx", "ua_near_gy"], "not ua_near_gz"),
    (["ua_near_gy", "ua_near_gx", "ua_near_gz"], "next to each other in the order"),
    (["ua_near_gx", "ua_near_gy", "ua_near_gz", "ua_near_gx"], "appears twice"),
])
def test_bad_gyro_headers(tmp_path, arm, cols, match):
    header = arm.recording_columns + cols
    p = tmp_path / "r.csv"
    p.write_text(",".join(header) + "\n" + ",".join(["0"] * len(header)) + "\n")
    with pytest.raises(RecordingFormatError, match=match):
        read_recording_csv(p, arm)


def test_wrong_accel_column_beside_gyro_columns_names_the_file_column(tmp_path, arm):
    header = recording_columns(arm.unit_names, [True, False, False, False])
    header[8] = "ua_far_q"       # column 9 of the file (time, 3 + 3 of ua_near, then ua_far_x, ua_far_y)
    p = tmp_path / "r.csv"
    p.write_text(",".join(header) + "\n" + ",".join(["0"] * len(header)) + "\n")
    with pytest.raises(RecordingFormatError, match=r"column 9 is 'ua_far_q'; expected 'ua_far_y'"):
        read_recording_csv(p, arm)


def test_nan_in_gyro_column_names_row_and_column(tmp_path, arm):
    header = recording_columns(arm.unit_names, [False, True, False, False])
    p = tmp_path / "r.csv"
    vals = ["0"] * len(header)
    vals[header.index("ua_far_gy")] = "nan"
    p.write_text(",".join(header) + "\n" + ",".join(["0"] * len(header)) + "\n"
                 + ",".join(["0.01"] + vals[1:]) + "\n")
    with pytest.raises(RecordingFormatError, match=r"row 3, column 'ua_far_gy'"):
        read_recording_csv(p, arm)


def test_recording_checks_shapes(arm):
    with pytest.raises(RecordingFormatError, match="omega_radps"):
        Recording(np.zeros(3), np.zeros((3, 4, 3)), arm.unit_names, np.zeros((3, 2, 3)))
    with pytest.raises(RecordingFormatError, match="has_gyro"):
        Recording(np.zeros(3), np.zeros((3, 4, 3)), arm.unit_names, None, np.ones(4, bool))
    r = Recording(np.arange(3.0), np.zeros((3, 4, 3)), arm.unit_names, np.ones((3, 4, 3)), [1, 0, 0, 1])
    assert np.isnan(r.omega_radps[:, 1]).all() and r.slice(1, 3).gyro_units == ["ua_near", "fa_far"]


# ---------------------------------------------------------------------------- stream protocol
def test_protocol_headerless_all_units_gyro(arm):
    f = [0.1 * i for i in range(12)]
    w = [1.0 + i for i in range(12)]
    # one parser per layout: a stream's first data line fixes its layout (issue 14)
    for seq, bad in ((None, None), (3, None), (4, 5)):
        p = LineParser(arm)     # the first data line fixes the layout
        for k in range(2):
            fr = p.parse(format_line(0.5 + k, f, seq=None if seq is None else seq + k, bad_mask=bad, gyro_radps=w))
            assert fr is not None, p.examples
            np.testing.assert_allclose(fr.values_g, f, atol=1e-5)     # 5 decimals in g
            np.testing.assert_allclose(fr.gyro_radps, w, atol=1e-6)   # 6 decimals in rad/s
            assert fr.bad_mask == (bad or 0)
        # after gyroscope lines, an accelerometer-only line has the wrong length
        assert p.parse(format_line(9.0, f, seq=None if seq is None else 99, bad_mask=bad)) is None
        assert p.malformed == 1 and "gyroscopes" in p.examples[-1]
    # an accelerometer-only stream has no gyroscope values
    p = LineParser(arm)
    assert p.parse(format_line(0.6, f)).gyro_radps is None


def test_protocol_declared_layout_takes_gyro_lines(arm):
    """With a layout given (no header), the first data line says whether gyroscopes come too."""
    from accmocap.stream.protocol import LAYOUTS
    name = next(k for k, v in LAYOUTS.items() if v == (True, False))
    p = LineParser(arm, layout=name)
    f = [0.1 * i for i in range(12)]
    w = [1.0 + i for i in range(12)]
    fr = p.parse(format_line(0.5, f, seq=1, gyro_radps=w))
    assert fr is not None and fr.gyro_radps is not None, p.examples
    assert p.parse(format_line(0.6, f, seq=2)) is None and p.malformed == 1


def test_protocol_mixed_needs_and_follows_the_header(arm):
    has = [False, True, True, False]
    p = LineParser(arm)
    assert p.parse(header_line(arm, has, seq=True, time_ms=True)) is None and p.headers == 1
    f = [0.1 * i for i in range(12)]
    w = [float("nan")] * 3 + [1.0, 2.0, 3.0, 4.0, 5.0, 6.0] + [float("nan")] * 3
    fr = p.parse(format_line(1500, f, seq=1, gyro_radps=w, has_gyro=has))
    assert fr.time_s == pytest.approx(1.5)
    np.testing.assert_allclose(fr.gyro_radps[3:9], w[3:9])
    assert np.isnan(fr.gyro_radps[:3]).all() and np.isnan(fr.gyro_radps[9:]).all()
    # after this header a line of the accelerometer-only length is malformed
    assert p.parse(format_line(1600, f, seq=2)) is None and p.malformed == 1
    bad = format_line(1700, f, seq=3, gyro_radps=w, has_gyro=has).split(",")
    bad[6] = "x"   # seq, t, ua_near (3), then ua_far_x: field 6 is ua_far_y
    assert p.parse(",".join(bad)) is None
    assert "ua_far_y" in p.examples[-1]


def test_protocol_rejects_wrong_gyro_header(arm):
    p = LineParser(arm)
    cols = header_line(arm, [True, False, False, False]).split(",")
    cols[4], cols[5] = cols[5], cols[4]   # ua_near_gy before ua_near_gx
    assert p.parse(",".join(cols)) is None and p.malformed == 1 and p.headers == 0


def test_file_source_replays_gyro_recording(tmp_path, arm):
    """A recording CSV with gyroscope columns is itself protocol text: replayed, it gives the same
    angular velocities."""
    rec = _rec(arm, [True, False, True, False], n=20)
    path = tmp_path / "rec.csv"
    write_recording_csv(path, rec)
    chunks = list(FileSource(arm, path, batch=8))
    om = np.concatenate([c.omega_radps for c in chunks])
    f = np.concatenate([c.f_g for c in chunks])
    np.testing.assert_allclose(f, rec.f_g, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(om[:, [0, 2]], rec.omega_radps[:, [0, 2]], rtol=1e-8, atol=1e-12)
    assert np.isnan(om[:, [1, 3]]).all()
