"""``accmocap model from-osim``: forward kinematics of the converted model against OpenSim's own, on
random coordinates, for the shared .osim files (arm26, the gait model subject01, Rajagopal 2015) and
a model with every joint type built here with OpenSim's API."""

from __future__ import annotations

import numpy as np
import pytest

from accmocap.cli import main
from accmocap.errors import ModelError
from accmocap.io.osim_model import load_osim, model_from_osim, read_units_toml
from accmocap.io.tables import AnglesTable
from accmocap.kinematics.forward import forward_kinematics, unit_world_poses
from accmocap.model.load import load_model

from _osim import need_opensim

ARM26_UNITS = """
[[units]]
name = "ua"
body = "r_humerus"
position = [0.01, -0.15, 0.03]

[[units]]
name = "fa"
body = "r_ulna_radius_hand"
position = [0.0, -0.2, 0.02]
rotation = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
"""


def _mat(R) -> np.ndarray:
    M = R.asMat33()
    return np.array([[M.get(i, j) for j in range(3)] for i in range(3)])


def _vec(v) -> np.ndarray:
    return np.array([v.get(i) for i in range(3)])


def _random_q(model, n, rng):
    lim = model.limits_rad()
    return rng.uniform(np.maximum(lim[:, 0], -np.pi), np.minimum(lim[:, 1], np.pi), (n, model.ndof))


def fk_errors(osim_path, conv, q, t=None, units=None):
    """Per body: (max position error m, max rotation-matrix entry error) of accmocap's FK against
    OpenSim's at the coordinates ``q`` (accmocap DOF order) and free translations ``t``; and per
    unit the position error against OpenSim's station of the same body point."""
    osim, om, st = load_osim(osim_path)
    model = conv.model
    segs = forward_kinematics(model, q, translation_m=t)
    R_u, p_u = unit_world_poses(model, q, translation_m=t) if units else (None, None)
    cs = om.getCoordinateSet()
    body_err, unit_err = {}, {u["name"]: 0.0 for u in units or []}
    for i in range(len(q)):
        Q = st.updQ()
        for k in range(Q.size()):
            Q.set(k, 0.0)
        for k, d in enumerate(model.dof_names):
            c = cs.get(conv.coordinates[d])
            c.setLocked(st, False)                      # a locked coordinate would ignore setValue
            c.setValue(st, float(q[i, k]), False)
        for k, d in enumerate(model.translation_names):
            cs.get(conv.translations[d]).setValue(st, float(t[i, k]), False)
        om.realizePosition(st)
        for b, (seg, R_sb, p_sb) in conv.body_in_segment.items():
            if seg == "world":
                continue
            T = om.getBodySet().get(b).getTransformInGround(st)
            S = segs[seg]
            ep = np.linalg.norm(S.p_world_m[i] + S.R_world_segment[i] @ p_sb - _vec(T.p()))
            er = np.abs(S.R_world_segment[i] @ R_sb - _mat(T.R())).max()
            old = body_err.get(b, (0.0, 0.0))
            body_err[b] = (max(old[0], ep), max(old[1], er))
        for k, u in enumerate(units or []):
            body = om.getBodySet().get(u["body"])
            p = _vec(body.findStationLocationInGround(st, osim.Vec3(*u["position"])))
            unit_err[u["name"]] = max(unit_err[u["name"]], float(np.linalg.norm(p_u[i, k] - p)))
            R_osim = _mat(body.getTransformInGround(st).R()) @ u["rotation"]
            assert np.abs(R_u[i, k] - R_osim).max() < 1e-12
    return body_err, unit_err


@pytest.mark.realdata
def test_arm26_converted_has_opensims_forward_kinematics(tmp_path, shared_data, capsys):
    osim = need_opensim()
    src = shared_data / "opensim_opensense" / "mot" / "arm26.osim"
    (tmp_path / "units.toml").write_text(ARM26_UNITS)
    out = tmp_path / "arm26.toml"
    assert main(["model", "from-osim", str(src), "--units", str(tmp_path / "units.toml"), "--out", str(out)]) == 0
    msg = capsys.readouterr()
    assert "0 thing(s) not represented" in msg.out and "not represented:" not in msg.err
    model = load_model(str(out))
    assert model.dof_names == ["r_shoulder_1", "r_elbow_1"] and model.unit_names == ["ua", "fa"]
    conv = model_from_osim(src, read_units_toml(tmp_path / "units.toml"))
    assert model.to_dict() | {"name": ""} == conv.model.to_dict() | {"name": ""}   # the file is the model
    assert conv.coordinates == {"r_shoulder_1": "r_shoulder_elev", "r_elbow_1": "r_elbow_flex"}
    # coordinate ranges -> limits (degrees): OpenSim's numbers
    _, om, _ = load_osim(src)
    c = om.getCoordinateSet().get("r_elbow_flex")
    np.testing.assert_allclose(model.joint("r_elbow").limits_rad[0], [c.getRangeMin(), c.getRangeMax()], atol=1e-9)

    q = _random_q(model, 50, np.random.default_rng(26))
    body_err, unit_err = fk_errors(src, conv, q, units=read_units_toml(tmp_path / "units.toml"))
    assert set(body_err) == {"r_humerus", "r_ulna_radius_hand"}
    for b, (ep, er) in body_err.items():
        assert ep < 1e-9 and er < 1e-12, (b, ep, er)     # the done-when: within 1e-9 m (measured ~1e-16)
    assert max(unit_err.values()) < 1e-9, unit_err

    # the mapping file written next to the model drives `export --map`; OpenSim reads the labels
    tab = AnglesTable(np.arange(5) * 0.01, q[:5], model.dof_names)
    from accmocap.io.tables import write_angles_csv
    write_angles_csv(tmp_path / "angles.csv", tab)
    assert main(["export", str(tmp_path / "angles.csv"), "--model", str(out), "--out", str(tmp_path / "a.mot"),
                 "--map", str(tmp_path / "arm26_osim_map.toml")]) == 0
    labels = set(osim.TimeSeriesTable(str(tmp_path / "a.mot")).getColumnLabels())
    assert labels == {cc.getName() for cc in om.getCoordinateSet()}


@pytest.mark.realdata
def test_gait_model_rotations_exact_and_the_knee_translation_named(shared_data):
    need_opensim()
    src = shared_data / "opensim_opensense" / "mot" / "subject01.osim"
    conv = model_from_osim(src)
    model = conv.model
    assert model.joint("ground_pelvis").free
    assert conv.translations == {"ground_pelvis_tx": "pelvis_tx", "ground_pelvis_ty": "pelvis_ty",
                                 "ground_pelvis_tz": "pelvis_tz"}
    assert len(model.dof_names) == 20
    named = "\n".join(conv.notes)
    assert "joint 'knee_r': translation along [1, 0, 0] follows knee_angle_r (a SimmSpline)" in named
    rng = np.random.default_rng(1)
    q = _random_q(model, 30, rng)
    t = rng.uniform(-1, 1, (30, 3))
    body_err, _ = fk_errors(src, conv, q, t)
    for b, (ep, er) in body_err.items():
        assert er < 1e-12, (b, er)                       # every rotation is represented exactly
        if b in ("pelvis", "femur_r", "femur_l", "torso"):
            assert ep < 1e-9, (b, ep)                    # no approximated joint above these
    # below the knee the position is off by exactly the knee's spline translation, t(q) - t(0),
    # evaluated here from OpenSim's own spline functions
    osim, om, _ = load_osim(src)
    st = osim.CustomJoint.safeDownCast(om.getJointSet().get("knee_r")).getSpatialTransform()
    qk = q[:, model.dof_names.index("knee_r_1")]
    shift = [np.linalg.norm([st.getTransformAxis(a).get_function().calcValue(osim.Vector(1, float(x)))
                             - st.getTransformAxis(a).get_function().calcValue(osim.Vector(1, 0.0))
                             for a in (3, 4)]) for x in qk]
    assert body_err["tibia_r"][0] == pytest.approx(max(shift), abs=1e-9)
    assert 0.01 < max(shift) < 0.05                      # measured 3.0 cm over these samples


@pytest.mark.realdata
def test_rajagopal_exact_except_what_is_named(shared_data):
    need_opensim()
    src = shared_data / "opensim_opensense" / "Rajagopal_2015.osim"
    conv = model_from_osim(src)
    named = "\n".join(conv.notes)
    for what in ("joint 'walker_knee_r': rotation about [0, 0, 1] follows a SimmSpline of knee_angle_r",
                 "joint 'patellofemoral_r' (CustomJoint): no rotation accmocap can use; welded",
                 "constraint 'patellofemoral_knee_angle_r_con' (CoordinateCouplerConstraint) is left out",
                 "coordinate 'wrist_flex_r' is locked"):
        assert what in named
    rng = np.random.default_rng(2)
    q = _random_q(conv.model, 20, rng)
    body_err, _ = fk_errors(src, conv, q, rng.uniform(-1, 1, (20, 3)))
    below_knee = {f"{b}_{s}" for b in ("tibia", "talus", "calcn", "toes") for s in "rl"}
    for b, (ep, er) in body_err.items():
        if b not in below_knee:
            assert ep < 1e-9 and er < 1e-12, (b, ep, er)
    # the walker knee's coupled rotations are what is lost: measured 0.24 in a rotation-matrix
    # entry (about 14 deg at full flexion); this checks that they are indeed the only loss
    assert body_err["tibia_r"][1] > 0.05


def test_every_joint_type_built_with_opensims_api(tmp_path):
    osim = need_opensim()
    rng = np.random.default_rng(5)
    m = osim.Model()
    m.setName("alljoints")
    prev = m.getGround()
    types = ["FreeJoint", "BallJoint", "GimbalJoint", "UniversalJoint", "PinJoint", "WeldJoint", "PinJoint"]
    for i, jt in enumerate(types):
        b = osim.Body(f"b{i}", 1.0, osim.Vec3(0), osim.Inertia(0.1, 0.1, 0.1))
        m.addBody(b)
        o_parent = osim.Vec3(0) if i == 0 else osim.Vec3(*rng.uniform(-1, 1, 3))   # a free root on the ground axes
        J = getattr(osim, jt)(f"j{i}", prev, osim.Vec3(*rng.uniform(-0.2, 0.2, 3)), o_parent,
                              b, osim.Vec3(*rng.uniform(-0.2, 0.2, 3)), osim.Vec3(*rng.uniform(-1, 1, 3)))
        m.addJoint(J)
        prev = b
    m.finalizeConnections()
    path = tmp_path / "alljoints.osim"
    m.printToXML(str(path))
    units = [{"name": f"u{i}", "body": f"b{i}", "position": rng.uniform(-0.3, 0.3, 3),
              "rotation": np.eye(3)} for i in range(len(types))]
    conv = model_from_osim(path, units)
    model = conv.model
    assert [len(j.axes) for j in model.joints] == [3, 3, 3, 2, 1, 1]    # the weld merges b5 into b4's segment
    assert model.joint("j0").free and conv.body_in_segment["b5"][0] == "b4"
    q = _random_q(model, 20, rng)
    t = rng.uniform(-1, 1, (20, 3))
    body_err, unit_err = fk_errors(path, conv, q, t, units)
    for b, (ep, er) in body_err.items():
        assert ep < 1e-9 and er < 1e-12, (b, ep, er)
    assert max(unit_err.values()) < 1e-9, unit_err


@pytest.mark.realdata
def test_from_osim_errors(tmp_path, shared_data, capsys):
    need_opensim()
    src = shared_data / "opensim_opensense" / "mot" / "arm26.osim"
    (tmp_path / "u.toml").write_text('[[units]]\nname = "a"\nbody = "r_femur"\nposition = [0, 0, 0]\n')
    for args, frag in [([str(tmp_path / "missing.osim")], "does not exist"),
                       ([str(tmp_path / "u.toml")], "not an OpenSim model"),
                       ([str(src), "--units", str(tmp_path / "u.toml")], "body 'r_femur' is not in arm26.osim")]:
        capsys.readouterr()
        assert main(["model", "from-osim", *args, "--out", str(tmp_path / "m.toml")]) == 2
        err = capsys.readouterr().err
        assert frag in err and "Traceback" not in err, err
    (tmp_path / "u.toml").write_text('[[units]]\nname = "a"\nbody = "r_humerus"\nposition = [0, 0]\n')
    with pytest.raises(ModelError, match="'position' must be 3 numbers"):
        read_units_toml(tmp_path / "u.toml")
