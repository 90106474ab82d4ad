"""OpenSim .mot reader: real OpenSense files, degree/radian detection, malformed files."""

import numpy as np
import pytest

from accmocap.errors import AccmocapWarning, InputFileError
from accmocap.io.mot import MotionFileError, parse_mot, read_mot

HEAD = """demo
nRows=3
nColumns=4
{extra}endheader
time\tarm_flex_r\tpelvis_tx\telbow_flex_r
"""
ROWS = "0.0\t{a}\t0.5\t0.2\n0.1\t0.2\t0.6\t0.3\n0.2\t0.3\t0.7\t0.4\n"


def _text(extra="", a="0.1", rows=None):
    return HEAD.replace("{extra}", extra) + (ROWS.replace("{a}", a) if rows is None else rows)


def test_real_running_file(shared_data):
    mot = read_mot(shared_data / "opensim_opensense" / "mot" / "subject02_running_arms_ik.mot")
    assert len(mot) == 600 and len(mot.columns) == 160
    assert mot.in_degrees and mot.in_degrees_source == "detected"
    # published range of the file's elbow flexion: 50.96 .. 128.15 deg
    e = mot.column("elbow_flex_r")
    assert abs(np.degrees(e.max()) - 128.148) < 1e-3 and abs(np.degrees(e.min()) - 50.961) < 1e-3
    # translations stay metres
    assert 0.75 < mot.column("pelvis_tx").min() < 0.76


def test_real_arm26_file_is_degrees(shared_data):
    mot = read_mot(shared_data / "opensim_opensense" / "mot" / "arm26_InverseKinematics.mot")
    assert mot.in_degrees and len(mot) == 121
    assert abs(np.degrees(mot.column("r_elbow_flex").max()) - 90.108) < 1e-3


def test_header_decides_units():
    mot = parse_mot(_text("inDegrees=no\n", a="50"))
    assert not mot.in_degrees and mot.in_degrees_source == "header"
    assert mot.column("arm_flex_r")[0] == 50.0
    mot = parse_mot(_text("inDegrees=yes\n"))
    np.testing.assert_allclose(mot.column("elbow_flex_r"), np.radians([0.2, 0.3, 0.4]))
    np.testing.assert_allclose(mot.column("pelvis_tx"), [0.5, 0.6, 0.7])     # translations untouched


def test_detection_and_override():
    mot = parse_mot(_text(a="45"))                      # 45 > 2 pi: cannot be radians
    assert mot.in_degrees and mot.in_degrees_source == "detected"
    with pytest.warns(AccmocapWarning, match="read as radians"):
        mot = parse_mot(_text())
    assert not mot.in_degrees
    mot = parse_mot(_text(), in_degrees=True)
    assert mot.in_degrees and mot.in_degrees_source == "argument"


@pytest.mark.parametrize("text, match", [
    (_text().replace("endheader", "endhead"), "no 'endheader'"),
    (_text(rows="0.0\t0.1\t0.5\n0.1\t0.2\t0.6\t0.3\n0.2\t0.3\t0.7\t0.4\n"), "line 6: row has 3 values, expected 4"),
    (_text(a="abc"), "line 6: column 'arm_flex_r': 'abc' is not a number"),
    (_text().replace("nRows=3", "nRows=5"), "nRows=5 but the file has 3 rows"),
    (_text().replace("nColumns=4", "nColumns=9"), "line 5: header says nColumns=9"),
    (_text().replace("time\t", "t\t"), "line 5: the first column must be 'time'"),
    (_text(rows="0.0\t0.1\t0.5\t0.2\n0.0\t0.2\t0.6\t0.3\n0.2\t0.3\t0.7\t0.4\n").replace("nRows=3", "nRows=3"),
     "time must increase"),
    (_text("inDegrees=maybe\n"), "expected yes or no"),
])
def test_malformed(text, match):
    with pytest.raises(MotionFileError, match=match):
        parse_mot(text, source="bad.mot")


def test_missing_column_and_file(tmp_path):
    mot = parse_mot(_text("inDegrees=no\n"))
    with pytest.raises(MotionFileError, match="no column 'knee'"):
        mot.column("knee")
    with pytest.raises(InputFileError, match="does not exist"):
        read_mot(tmp_path / "x.mot")


def test_repeated_column_names_are_kept(shared_data):
    # OpenSim writes ground_force_vx once per force plate
    mot = read_mot(shared_data / "opensim_opensense" / "mot" / "subject01_walk1_ik.mot")
    assert mot.columns.count("ground_force_vx") == 2
    with pytest.raises(MotionFileError, match="appears 2 times"):
        mot.column("ground_force_vx")
    assert len(mot.column("knee_angle_r")) == len(mot)
