"""docs/conventions.md cannot drift: its tables are parsed and recomputed from the code."""

import re
from pathlib import Path

import numpy as np
import pytest

from accmocap import load_model, sensor_model
from accmocap.kinematics.rotations import axis_rotation, rotation_from_rpy_deg

DOC = Path(__file__).resolve().parents[1] / "docs" / "conventions.md"


def table_rows(text: str, first_header: str):
    """Rows (lists of cells) of the markdown table whose header starts with ``| first_header |``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first_header} |"))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


def test_rest_reading_table_matches_the_sensor_model():
    text = DOC.read_text()
    block = text.split("<!-- rest-table")[1].split("<!-- /rest-table -->")[0]
    rows = table_rows(block, "preset")
    assert len(rows) >= 15
    checked = set()
    for preset, pose, units, x, y, z in rows:
        m = load_model(preset)
        values = dict(re.fullmatch(r"(\w+)=(-?[\d.]+)", p.strip()).groups() for p in pose.split(","))
        assert list(values) == m.dof_names, pose
        q = np.radians([[float(values[d]) for d in m.dof_names]])
        f = sensor_model(m, q, np.zeros_like(q), np.zeros_like(q)).f_unit_g[0]
        for name in (u.strip() for u in units.split(",")):
            k = m.unit_names.index(name)
            np.testing.assert_allclose(f[k], [float(x), float(y), float(z)], atol=5.1e-4,
                                       err_msg=f"{preset} {pose} {name}")
            checked.add((preset, name))
    # every unit of every preset appears
    assert checked == {(p, u) for p in ("pendulum", "link2dof", "arm") for u in load_model(p).unit_names}


def test_limits_table_matches_the_presets():
    rows = table_rows(DOC.read_text(), "preset | joint")
    assert len(rows) == 4
    for preset, joint, axes, limits, _ in rows:
        j = load_model(preset).joint(joint)
        assert j.axes == axes
        lim = [[float(a), float(b)] for a, b in re.findall(r"\[(-?\d+), (-?\d+)\]", limits)]
        np.testing.assert_allclose(np.degrees(j.limits_rad), lim)


def test_stated_rotation_conventions():
    # Rz turns x towards y; rpy = Rz(yaw) Ry(pitch) Rx(roll)
    np.testing.assert_allclose(axis_rotation("z", np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(axis_rotation("x", np.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(axis_rotation("y", np.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    r, p, y = 10.0, 20.0, 30.0
    np.testing.assert_allclose(rotation_from_rpy_deg([r, p, y]),
                               axis_rotation("z", np.radians(y)) @ axis_rotation("y", np.radians(p))
                               @ axis_rotation("x", np.radians(r)))


@pytest.mark.parametrize("pose, direction", [([90, 0, 0], [1, 0, 0]),      # flexion: forward
                                              ([0, 90, 0], [0, 0, -1]),     # shoulder_2 > 0: towards -z
                                              ([0, -90, 0], [0, 0, 1])])    # abduction of a right arm < 0
def test_arm_signs_as_documented(pose, direction):
    from accmocap import unit_world_poses
    arm = load_model("arm")
    _, p = unit_world_poses(arm, np.radians([pose]))
    ua = p[0, arm.unit_names.index("ua_far")]
    np.testing.assert_allclose(ua / np.linalg.norm(ua), direction, atol=1e-12)


def test_documented_singular_poses_are_flagged():
    from accmocap import Recording, capture
    from accmocap.angles import FLAG_SINGULAR
    arm = load_model("arm")
    poses = np.radians([[90.0, 0, 45], [0, -90, 45], [0, 89, 120], [30, 20, 60]])
    z = np.zeros_like(poses)
    rec = Recording(np.arange(4.0), sensor_model(arm, poses, z, z).f_unit_g, arm.unit_names)
    a = capture(arm, rec, method="gravity").angles.extra
    sh, el = (a["shoulder_flags"] & FLAG_SINGULAR) > 0, (a["elbow_flags"] & FLAG_SINGULAR) > 0
    np.testing.assert_array_equal(sh, [True, False, False, False])      # shoulder_1 -> 90
    np.testing.assert_array_equal(el, [False, True, True, False])       # upper arm horizontal sideways
