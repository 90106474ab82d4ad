"""BVH reader: real CMU takes, analytic rotations, and malformed files."""

import numpy as np
import pytest

from accmocap.errors import InputFileError
from accmocap.io.bvh import MotionFileError, parse_bvh, read_bvh

SMALL = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Arm
  {
    OFFSET 0 0 1
    CHANNELS 3 {order}
    End Site
    {
      OFFSET 0 0 1
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.01
0 0 0 0 0 0 0 0 0
1 2 3 90 0 0 {arm}
"""


def _small(order="Zrotation Xrotation Yrotation", arm="0 0 0"):
    return parse_bvh(SMALL.replace("{order}", order).replace("{arm}", arm), source="small.bvh")


def test_real_cmu_take(shared_data):
    bvh = read_bvh(shared_data / "cmu_bvh" / "scaled_131_01.bvh")
    assert len(bvh.joints) == 31 and bvh.n_frames == 995
    assert abs(bvh.rate_hz - 120.0) < 0.01
    j = bvh.joints[bvh.index("RightShoulder")]
    assert j.channels == ("Zrotation", "Xrotation", "Yrotation")
    assert bvh.joints[bvh.index("RightHip")].channels == ("Zrotation", "Yrotation", "Xrotation")
    g = bvh.global_poses()
    # rigid bones: the elbow stays at the upper arm's length from the shoulder in every frame
    for child, parent in (("RightElbow", "RightShoulder"), ("LeftWrist", "LeftElbow"), ("RightKnee", "RightHip")):
        length = np.linalg.norm(g[child][1] - g[parent][1], axis=1)
        np.testing.assert_allclose(length, np.linalg.norm(bvh.joints[bvh.index(child)].offset_m), atol=1e-9)
    # rotations stay orthonormal
    R = g["RightWrist"][0]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)


def test_root_rotation_and_translation_analytic():
    g = _small().global_poses()
    # frame 1: root at (1, 2, 3) turned 90 deg about z; the arm's offset (0, 0, 1) is along z: unchanged
    np.testing.assert_allclose(g["Arm"][1][1], [1, 2, 4], atol=1e-12)
    np.testing.assert_allclose(g["Hips"][0][1] @ [1, 0, 0], [0, 1, 0], atol=1e-12)


@pytest.mark.parametrize("order, expected", [
    ("Zrotation Xrotation Yrotation", [1.0, 0.0, 0.0]),   # Rz(90) Rx(90) z = Rz(90) (-y) = x
    ("Xrotation Zrotation Yrotation", [0.0, -1.0, 0.0]),  # Rx(90) Rz(90) z = Rx(90) z = -y
])
def test_channel_order_is_respected(order, expected):
    z, x = 90.0, 90.0
    arm = f"{z} {x} 0" if order.startswith("Z") else f"{x} {z} 0"
    bvh = _small(order, arm)
    R_local = bvh.local_rotation("Arm")[1]
    np.testing.assert_allclose(R_local @ [0, 0, 1], expected, atol=1e-12)


@pytest.mark.parametrize("edit, match", [
    (lambda s: s.replace("OFFSET 0 0 1\n    CHANNELS", "OFFSET 0 x 1\n    CHANNELS"),
     r"line 8: OFFSET: 'x' is not a number"),
    (lambda s: s.replace("CHANNELS 3 {order}", "CHANNELS 4 {order}"), "line 9: CHANNELS says 4 but lists 3"),
    (lambda s: s.replace("1 2 3 90 0 0 {arm}", "1 2 3 90 0 0 0 0"), "line 20: frame has 8 values"),
    (lambda s: s.replace("1 2 3 90 0 0 {arm}", "1 2 3 90 0 0 0 zz 0"), "line 20: frame 2: 'zz' is not a number"),
    (lambda s: s.replace("Frames: 2", "Frames: 3"), "'Frames: 3' but the file has 2 frame lines"),
    (lambda s: s.replace("HIERARCHY", "HIERARCHIE"), "line 1: expected 'HIERARCHY'"),
    (lambda s: s.replace("MOTION", ""), "line 17: expected 'MOTION'"),
    (lambda s: s.replace("Yrotation Xrotation\n", "Yrotation Wrotation\n"), "unknown channel 'Wrotation'"),
])
def test_malformed_files_name_the_line(edit, match):
    text = edit(SMALL).replace("{order}", "Zrotation Xrotation Yrotation").replace("{arm}", "0 0 0")
    with pytest.raises(MotionFileError, match=match) as info:
        parse_bvh(text, source="bad.bvh")
    assert str(info.value).startswith("bad.bvh")


def test_missing_file(tmp_path):
    with pytest.raises(InputFileError, match="does not exist"):
        read_bvh(tmp_path / "nope.bvh")
