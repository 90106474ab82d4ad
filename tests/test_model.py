"""Body model: presets, TOML round trip, every bad input named in issue 2, immutability."""

import numpy as np
import pytest

from accmocap import PRESETS, BodyModel, InputFileError, ModelError, load_model, model_from_toml
from accmocap.kinematics import forward_kinematics

GOOD = """
name = "m"
[[joints]]
name = "shoulder"
parent = "world"
segment = "upper_arm"
origin = [0.0, 0.0, 0.0]
axes = "zx"
limits = [[-60, 180], [-90, 90]]

[[joints]]
name = "elbow"
parent = "upper_arm"
segment = "forearm"
origin = [0.0, -0.30, 0.0]
axes = "z"

[[units]]
name = "ua"
segment = "upper_arm"
position = [0.0, -0.10, 0.0]

[[units]]
name = "fa"
segment = "forearm"
position = [0.0, -0.10, 0.0]
rotation = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
"""


def test_presets_load_with_expected_structure():
    assert set(PRESETS) == {"pendulum", "link2dof", "arm", "fullbody"}   # fullbody: tests/test_stream.py
    p = load_model("pendulum")
    assert [j.axes for j in p.joints] == ["z"] and len(p.units) == 2
    # seed Fig. 9: both units on one line through the joint
    a, b = (u.position_m for u in p.units)
    assert np.linalg.norm(np.cross(a, b)) < 1e-12 and np.linalg.norm(b) > np.linalg.norm(a)
    l2 = load_model("link2dof")
    assert [j.axes for j in l2.joints] == ["zx"] and len(l2.units) == 2
    arm = load_model("arm")
    assert [(j.name, j.axes, j.parent) for j in arm.joints] == [
        ("shoulder", "zx", "world"), ("elbow", "z", "upper_arm")]
    assert arm.dof_names == ["shoulder_1", "shoulder_2", "elbow_1"]
    assert arm.ndof == 3 and arm.segments == ["upper_arm", "forearm"]
    for seg in arm.segments:
        us = arm.units_on(seg)
        assert len(us) == 2
        assert np.linalg.norm(np.cross(us[0].position_m, us[1].position_m)) < 1e-12
    # adult dimensions: upper arm 0.25-0.40 m
    assert 0.25 <= np.linalg.norm(arm.joint("elbow").origin_m) <= 0.40
    np.testing.assert_array_equal(arm.gravity_world, [0, -1, 0])
    np.testing.assert_array_equal(arm.up_world, [0, 1, 0])


def test_toml_fields_and_defaults(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text(GOOD)
    m = load_model(f)
    np.testing.assert_array_equal(m.gravity_world, [0.0, -1.0, 0.0])       # default gravity
    np.testing.assert_allclose(m.joint("shoulder").limits_rad, np.radians([[-60, 180], [-90, 90]]))
    assert m.joint("elbow").limits_rad is None
    np.testing.assert_array_equal(m.limits_rad()[2], [-np.inf, np.inf])
    np.testing.assert_array_equal(m.unit("ua").R_segment_unit, np.eye(3))   # default rotation
    assert m.parent_joint(m.joint("elbow")).name == "shoulder"
    assert [c.name for c in m.children(m.joint("shoulder"))] == ["elbow"]
    assert m.recording_columns == ["time", "ua_x", "ua_y", "ua_z", "fa_x", "fa_y", "fa_z"]
    # at zero angles a segment frame is its parent's frame moved to the joint origin
    segs = forward_kinematics(m, np.zeros((1, 3)))
    np.testing.assert_allclose(segs["forearm"].R_world_segment[0], np.eye(3))
    np.testing.assert_allclose(segs["forearm"].p_world_m[0], [0, -0.3, 0])


def test_joints_in_any_order_are_stored_parents_first():
    j = [{"name": "b", "parent": "s1", "segment": "s2", "origin": [0, 0, 0], "axes": "x"},
         {"name": "a", "parent": "world", "segment": "s1", "origin": [0, 0, 0], "axes": "zx"}]
    m = BodyModel.build("m", j, [{"name": "u", "segment": "s2", "position": [0, 0, 0]}])
    assert [x.name for x in m.joints] == ["a", "b"]
    assert m.joint("b").dof_slice == slice(2, 3)


@pytest.mark.parametrize("preset", PRESETS)
def test_toml_round_trip(preset):
    m = load_model(preset)
    m2 = model_from_toml(m.to_toml(), source="roundtrip")
    assert m2.to_dict() == m.to_dict()
    assert m2.description == m.description != ""


def test_round_trip_of_rotated_units_and_gravity(tmp_path):
    g = np.array([0.3, -0.9, 0.1])
    g /= np.linalg.norm(g)
    m = model_from_toml(GOOD.replace('name = "m"', f'name = "m"\ngravity = {g.tolist()}'))
    path = tmp_path / "rt.toml"
    path.write_text(m.to_toml())
    m2 = load_model(path)
    np.testing.assert_allclose(m2.gravity_world, g, rtol=0, atol=1e-15)
    np.testing.assert_allclose(m2.unit("fa").R_segment_unit, [[0, -1, 0], [1, 0, 0], [0, 0, 1]])


# ------------------------------------------------------------------ bad input: each names what and where
def bad(text_edit):
    old, new = text_edit
    assert old in GOOD
    return GOOD.replace(old, new, 1)


@pytest.mark.parametrize("edit, match", [
    (('parent = "upper_arm"', 'parent = "uper_arm"'),
     r"joint 'elbow': parent 'uper_arm' is neither 'world' nor a segment"),
    (('axes = "zx"', 'axes = "zq"'), r"'shoulder'.*'axes' must be 1 to 3 letters from x, y, z, got 'zq'"),
    (('axes = "zx"', 'axes = "zxyx"'), r"'axes' must be 1 to 3 letters"),
    (('axes = "zx"', 'axes = "zz"'), r"axes 'zz' repeat 'z'"),
    (('name = "m"', 'name = "m"\ngravity = [0.0, -2.0, 0.0]'), r"'gravity' must be a unit vector.*norm 2"),
    (('name = "m"', 'name = "m"\ngravity = [0.0, -1.0]'), r"'gravity' must be 3 numbers"),
    (('name = "m"', 'name = "m"\ncolour = "red"'), r"top level: unknown field\(s\) 'colour'"),
    (('axes = "z"\n', 'axes = "z"\nlimit = [[0, 1]]\n'), r"joints\[1\]: unknown field\(s\) 'limit'"),
    (('position = [0.0, -0.10, 0.0]\n\n', 'position = [0.0, -0.10, 0.0]\nrot = 1\n\n'),
     r"units\[0\]: unknown field\(s\) 'rot'"),
    (('limits = [[-60, 180], [-90, 90]]', 'limits = [[-60, 180]]'), r"'shoulder'.*'limits' must be one \[low, high\]"),
    (('limits = [[-60, 180], [-90, 90]]', 'limits = [[180, -60], [-90, 90]]'), r"low < high"),
    (('origin = [0.0, -0.30, 0.0]', 'origin = [0.0, -0.30]'), r"'elbow'.*'origin' must be 3 numbers"),
    (('segment = "forearm"\norigin', 'segment = "upper_arm"\norigin'),
     r"segment 'upper_arm' is already moved by joint 'shoulder'"),
    (('rotation = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]', 'rotation = [[0, 1, 0], [1, 0, 0], [0, 0, 1]]'),
     r"'fa'.*'rotation' must be a proper rotation matrix"),
    (('name = "fa"\nsegment = "forearm"', 'name = "fa"\nsegment = "hand"'), r"'fa'.*segment 'hand' is not moved"),
    (('name = "fa"', 'name = "ua"'), r"unit name 'ua' is used twice"),
    (('name = "elbow"', 'name = "shoulder"'), r"joint name 'shoulder' is used twice"),
    (('name = "elbow"\n', ''), r"joints\[1\]: missing field 'name'"),
])
def test_bad_model_fields(edit, match):
    with pytest.raises(ModelError, match=match):
        model_from_toml(bad(edit), source="bad.toml")


@pytest.mark.parametrize("text, match", [
    ('joints = 3', r"'joints' must be an array of tables"),
    ('gravity = "down"\n[[joints]]\nname="j"\nparent="world"\nsegment="s"\norigin=[0,0,0]\naxes="z"',
     r"'gravity' must be 3 numbers, got 'down'"),
    ('[[joints]]\nname="j"\nparent="world"\nsegment="s"\norigin=[0,0,0]\naxes="z"\n'
     '[[units]]\nname="u"\nsegment="s"\nposition=[0,0,0]\nrotation="none"', r"'u'.*'rotation' must be a proper"),
    ('name = "e"', r"the model has no \[\[joints\]\]"),
])
def test_wrong_types_are_model_errors(text, match):
    with pytest.raises(ModelError, match=match):
        model_from_toml(text)


def test_cycle_is_reported():
    text = GOOD.replace('parent = "world"', 'parent = "forearm"')
    with pytest.raises(ModelError, match=r"joints 'shoulder', 'elbow' form a cycle"):
        model_from_toml(text)
    j = [{"name": "self", "parent": "s", "segment": "s", "origin": [0, 0, 0], "axes": "x"}]
    with pytest.raises(ModelError, match=r"'self' form a cycle"):
        BodyModel.build("m", j, [])


def test_malformed_toml_names_the_file_and_line(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text('name = "m"\n[[joints]\nname = "a"\n')
    with pytest.raises(ModelError, match=r"broken.toml: malformed TOML: .*line 2"):
        load_model(f)


def test_unknown_preset_and_missing_file(tmp_path):
    with pytest.raises(ModelError, match=r"unknown model 'armm': not a preset \(pendulum, link2dof, arm, fullbody\)"):
        load_model("armm")
    with pytest.raises(InputFileError, match=r"model file '.*nope.toml' does not exist"):
        load_model(tmp_path / "nope.toml")


def test_model_errors_are_value_errors():
    with pytest.raises(ValueError):
        load_model("armm")


def test_model_is_immutable():
    m = load_model("arm")
    with pytest.raises(ValueError):
        m.gravity_world[0] = 1.0
    with pytest.raises(ValueError):
        m.joints[0].origin_m[0] = 1.0
    with pytest.raises(ValueError):
        m.joints[0].limits_rad[0, 0] = 1.0
    with pytest.raises(ValueError):
        m.units[0].position_m[1] = 0.0
    with pytest.raises(ValueError):
        m.units[0].R_segment_unit[0, 0] = 2.0
    with pytest.raises(AttributeError):
        m.name = "other"
    with pytest.raises(AttributeError):
        m.joints[0].axes = "x"
    m.dof_names.append("junk")          # a caller's list, not the model's
    m.unit_names.clear()
    assert m.dof_names == ["shoulder_1", "shoulder_2", "elbow_1"] and len(m.unit_names) == 4


def test_replace_units_keeps_joints():
    m = load_model("arm")
    m2 = m.replace_units([{"name": "x", "segment": "forearm", "position": [0, -0.1, 0]}])
    assert m2.unit_names == ["x"] and m2.dof_names == m.dof_names
    assert m.unit_names == ["ua_near", "ua_far", "fa_near", "fa_far"]
