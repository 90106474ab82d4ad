"""Recording and angles CSV files: round trips and every bad input (line and column named)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from accmocap import (AnglesTable, InputFileError, Recording, RecordingFormatError, load_model,
                      read_angles_csv, read_recording_csv, write_angles_csv, write_recording_csv)

PEND = load_model("pendulum")   # units A, B
HEADER = "time,A_x,A_y,A_z,B_x,B_y,B_z"


def write(tmp_path, text, name="rec.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def good_rows(n=4):
    return "\n".join(f"{0.01 * i:.2f},0.1,0.99,0.0,0.2,0.98,0.0" for i in range(n))


@settings(max_examples=25, deadline=None)
@given(arrays(float, (7, 2, 3), elements=st.floats(-16, 16, allow_nan=False, width=64)))
def test_recording_round_trip(tmp_path_factory, f):
    p = tmp_path_factory.mktemp("rt") / "r.csv"
    t = np.arange(7) * 0.01 + 3.0
    write_recording_csv(p, Recording(t, f, ["A", "B"]))
    rec = read_recording_csv(p, PEND)
    np.testing.assert_allclose(rec.time_s, t, atol=1e-6)
    np.testing.assert_allclose(rec.f_g, f, rtol=1e-8, atol=1e-300)   # %.9g: 9 significant digits
    assert rec.unit_names == ["A", "B"]


def test_angles_round_trip_with_sd_and_flags(tmp_path):
    rng = np.random.default_rng(0)
    arm = load_model("arm")
    q = rng.uniform(-3, 3, (20, 3))
    sd = rng.uniform(0, 0.1, (20, 3))
    flags = rng.integers(0, 64, 20)
    t = np.arange(20) * 0.02
    write_angles_csv(tmp_path / "a.csv", AnglesTable(t, q, arm.dof_names, sd, {"shoulder_flags": flags}))
    header = (tmp_path / "a.csv").read_text().splitlines()[0]
    assert header == ("time,shoulder_1,shoulder_2,elbow_1,shoulder_1_sd,shoulder_2_sd,elbow_1_sd,"
                      "shoulder_flags")
    # the file is in degrees
    first = (tmp_path / "a.csv").read_text().splitlines()[1].split(",")
    assert float(first[1]) == pytest.approx(np.degrees(q[0, 0]), abs=1e-6)
    back = read_angles_csv(tmp_path / "a.csv", arm)
    np.testing.assert_allclose(back.q_rad, q, atol=1e-7)
    np.testing.assert_allclose(back.sd_rad, sd, rtol=1e-5)
    np.testing.assert_array_equal(back.extra["shoulder_flags"], flags)
    assert back.dof_names == arm.dof_names


def test_angles_nan_allowed_only_on_request(tmp_path):
    p = write(tmp_path, "time,hinge_1\n0,1\n0.1,nan\n", "a.csv")
    with pytest.raises(RecordingFormatError, match=r"a.csv, row 3, column 'hinge_1': is NaN"):
        read_angles_csv(p, PEND)
    assert np.isnan(read_angles_csv(p, PEND, allow_nan=True).q_rad[1, 0])


@pytest.mark.parametrize("header, match", [
    ("time,A_x,A_y,A_z,B_x,B_q,B_z", r"row 1, column 'B_q': column 6 is 'B_q'; expected 'B_y'"),
    ("time,A_x,A_y,A_z,B_x,B_y", r"recording has 6 columns, expected 7 .*missing B_z"),
    ("time,A_x,A_y,A_z,B_x,B_y,B_z,C_x", r"has 8 columns, expected 7 .*unexpected C_x"),
    ("t,A_x,A_y,A_z,B_x,B_y,B_z", r"column 1 is 't'; expected 'time'"),
    ("time,B_x,B_y,B_z,A_x,A_y,A_z", r"column 2 is 'B_x'; expected 'A_x'"),
])
def test_recording_columns_must_match_model(tmp_path, header, match):
    ncol = header.count(",") + 1
    body = "\n".join(",".join([f"{0.01 * i}"] + ["0.5"] * (ncol - 1)) for i in range(3))
    with pytest.raises(RecordingFormatError, match=match):
        read_recording_csv(write(tmp_path, header + "\n" + body + "\n"), PEND)


@pytest.mark.parametrize("bad_row, match", [
    ("0.03,0.1,abc,0.0,0.2,0.98,0.0", r"row 5, column 'A_y': 'abc' is not a number"),
    ("0.03,0.1,0.99,,0.2,0.98,0.0", r"row 5, column 'A_z': is empty"),
    ("0.03,0.1,0.99,0.0,nan,0.98,0.0", r"row 5, column 'B_x': is 'nan'; values must be finite"),
    ("0.03,0.1,0.99,0.0,0.2,inf,0.0", r"row 5, column 'B_y': is 'inf'"),
    ("0.03,0.1,0.99,0.0,0.2,0.98", r"row 5: has 6 values, the header has 7"),
    ("", r"row 5: has 0 values"),                       # a blank line inside the data is not skipped
    ("# a comment", r"row 5: has 1 values"),             # neither is a comment
    ("0.01,0.1,0.99,0.0,0.2,0.98,0.0", r"row 5, column 'time': time 0.01 does not increase"),
    ("0.02,0.1,0.99,0.0,0.2,0.98,0.0", r"row 5, column 'time': time 0.02 does not increase"),
])
def test_bad_cells_name_line_and_column(tmp_path, bad_row, match):
    # header is line 1; rows 0.00, 0.01, 0.02 are lines 2-4; the bad row is line 5
    text = HEADER + "\n" + good_rows(3) + "\n" + bad_row + "\n" + "0.5,0.1,0.99,0.0,0.2,0.98,0.0\n"
    with pytest.raises(RecordingFormatError, match=match):
        read_recording_csv(write(tmp_path, text), PEND)


def test_empty_and_missing_files(tmp_path):
    with pytest.raises(RecordingFormatError, match=r"recording is empty"):
        read_recording_csv(write(tmp_path, ""), PEND)
    with pytest.raises(RecordingFormatError, match=r"header but no data rows"):
        read_recording_csv(write(tmp_path, HEADER + "\n"), PEND)
    with pytest.raises(InputFileError, match=r"recording '.*absent.csv' does not exist"):
        read_recording_csv(tmp_path / "absent.csv", PEND)


def test_angles_file_columns(tmp_path):
    p = write(tmp_path, "time,hinge_2\n0,1\n0.1,2\n", "a.csv")
    # columns are matched by name (any order): the missing DOF and the stray angle column are both named
    with pytest.raises(RecordingFormatError, match=r"missing DOF column\(s\) of model 'pendulum': hinge_1; "
                                                   r"column\(s\) not DOFs of model 'pendulum': hinge_2"):
        read_angles_csv(p, PEND)
    p = write(tmp_path, "time,hinge_1\n0,1\n0,2\n", "b.csv")
    with pytest.raises(RecordingFormatError, match=r"b.csv, row 3, column 'time': time 0.0 does not increase"):
        read_angles_csv(p, PEND)


def test_recording_arrays_must_agree():
    with pytest.raises(RecordingFormatError, match=r"expected f_g of shape \(N, K, 3\)"):
        Recording(np.arange(3.0), np.zeros((3, 2, 2)), ["A", "B"])
    rec = Recording(np.arange(3.0), np.zeros((3, 2, 3)), ["B", "A"])
    with pytest.raises(RecordingFormatError, match=r"units B, A do not match model 'pendulum' units A, B"):
        rec.check_against(PEND)


def test_crlf_and_byte_order_mark_are_read(tmp_path):
    text = "\ufeff" + HEADER + "\r\n" + good_rows(3).replace("\n", "\r\n") + "\r\n"
    p = tmp_path / "win.csv"
    p.write_bytes(text.encode("utf-8"))
    rec = read_recording_csv(p, PEND)
    assert len(rec) == 3 and rec.f_g[2, 1, 1] == pytest.approx(0.98)
    p.write_bytes((HEADER + "\r\n0,1,2,3,4,5,6\r\n0.1,1,x,3,4,5,6\r\n").encode())
    with pytest.raises(RecordingFormatError, match=r"row 3, column 'A_y': 'x' is not a number"):
        read_recording_csv(p, PEND)
