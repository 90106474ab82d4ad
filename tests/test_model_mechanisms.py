"""Real mechanisms in the model (issue 13, item 5): joint axes as unit vectors in the parent frame, a
fixed frame rotation of the joint, a free root (three rotations, three translations) and the branch
rule of joints whose two solutions both lie within their limits.

Each is checked against something independent of the code under test: finite differences of forward
kinematics (the Newton-Euler model), Rodrigues' formula through scipy (the joint rotation), and the
true pose of a simulated static reading (the closed-form solver)."""

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from accmocap import G0_MPS2, BodyModel, ModelError, model_from_toml, sensor_model, unit_world_poses
from accmocap.angles.solve import solve_joint
from accmocap.errors import ModelWarning
from accmocap.kinematics.forward import forward_kinematics, joint_rotation


def random_rotation(rng):
    return Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()


def random_mechanism(rng, n_joints=4, free_root=True):
    """A random tree whose joints have vector axes (successive ones perpendicular), a random frame
    rotation and, for the root, a free joint."""
    joints, units = [], []
    for i in range(n_joints):
        parent = "world" if i == 0 else f"s{rng.integers(0, i)}"
        nd = 3 if (i == 0 and free_root) else int(rng.integers(1, 4))
        B = random_rotation(rng)                       # columns: three perpendicular unit vectors
        if nd == 3 and rng.random() < 0.3:
            axes = [B[:, 0], B[:, 1], B[:, 0]]         # like 'zxz': the third axis is the first
        elif nd == 3 and rng.random() < 0.5:
            axes = [B[:, 0], B[:, 1], -B[:, 2]]        # a left-handed triple: still a joint
        else:
            axes = [B[:, k] for k in range(nd)]
        # lengths other than 1: the model normalises them
        axes = [(a * rng.uniform(0.5, 2.0)).tolist() for a in axes]
        j = {"name": f"j{i}", "parent": parent, "segment": f"s{i}", "origin": rng.uniform(-0.3, 0.3, 3).tolist(),
             "axes": axes, "frame_rotation": random_rotation(rng).tolist()}
        if i == 0 and free_root:
            j["free"] = True
        joints.append(j)
        for k in range(2):
            units.append({"name": f"u{i}_{k}", "segment": f"s{i}", "position": rng.uniform(-0.3, 0.3, 3).tolist(),
                          "rotation": random_rotation(rng).tolist()})
    g = rng.normal(size=3)
    return BodyModel.build("mech", joints, units, gravity=(g / np.linalg.norm(g)).tolist())


def smooth(rng, n):
    amp, w = rng.uniform(0.2, 1.5, n), rng.uniform(1.0, 6.0, n)
    ph, q0 = rng.uniform(0, 2 * np.pi, n), rng.uniform(-1, 1, n)

    def ev(t):
        t = np.atleast_1d(t)[:, None]
        return q0 + amp * np.sin(w * t + ph), amp * w * np.cos(w * t + ph), -amp * w ** 2 * np.sin(w * t + ph)
    return ev


@pytest.mark.parametrize("seed", range(5))
def test_newton_euler_matches_finite_differences_for_vector_axes_frame_rotations_and_free_root(seed):
    """The approach of tests/test_kinematics.py: a unit's specific force from finite differences of its
    world position (forward kinematics only, translation included), its angular velocity and
    acceleration from differences of its rotation."""
    rng = np.random.default_rng(100 + seed)
    model = random_mechanism(rng, n_joints=int(rng.integers(2, 5)))
    assert model.translation_names == ["j0_tx", "j0_ty", "j0_tz"]
    ev = smooth(rng, model.ndof)
    tr = smooth(rng, 3)                                   # the free root's translation, metres
    t = np.linspace(0.0, 2.0, 21)
    h = 2e-3
    q, qd, qdd = ev(t)
    p_t, _, a_t = tr(t)
    sk = sensor_model(model, q, qd, qdd, translation_m=p_t, translation_acc_mps2=a_t)
    R0, p0 = unit_world_poses(model, q, translation_m=p_t)

    def pos(step):
        return unit_world_poses(model, ev(t + step)[0], translation_m=tr(t + step)[0])

    def second_diff(step):
        return (pos(step)[1] - 2 * p0 + pos(-step)[1]) / step ** 2

    a_fd = (4 * second_diff(h / 2) - second_diff(h)) / 3                       # Richardson, O(h^4)
    f_fd = np.einsum("nkji,nkj->nki", R0, a_fd / G0_MPS2 - model.gravity_world)
    # 1e-6 g: the O(h^4) truncation and rounding of the differences (~1e-8 g seen)
    assert np.abs(sk.f_unit_g - f_fd).max() < 1e-6

    def rot_diffs(step):
        Rm, Rp = pos(-step)[0], pos(step)[0]
        return (Rp - Rm) / (2 * step), (Rp - 2 * R0 + Rm) / step ** 2

    (d1, dd1), (d2, dd2) = rot_diffs(h), rot_diffs(h / 2)
    dR, ddR = (4 * d2 - d1) / 3, (4 * dd2 - dd1) / 3
    W = np.einsum("nkji,nkjl->nkil", R0, dR)
    w_fd = np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)
    A = np.einsum("nkji,nkjl->nkil", R0, ddR) - np.einsum("nkij,nkjl->nkil", W, W)
    al_fd = np.stack([A[..., 2, 1], A[..., 0, 2], A[..., 1, 0]], axis=-1)
    assert np.abs(sk.omega_unit_radps - w_fd).max() < 1e-6       # rad/s, as tests/test_kinematics.py
    assert np.abs(sk.alpha_unit_radps2 - al_fd).max() < 1e-5     # rad/s^2


def test_joint_rotation_is_rodrigues_about_the_given_vectors_then_the_frame_rotation():
    """R_parent_segment(q) = R_a1(q1) R_a2'(q2) F with a2' = R_a1(q1) a2 (moving axes): built
    independently with scipy's rotation vectors."""
    rng = np.random.default_rng(3)
    B = random_rotation(rng)
    F = random_rotation(rng)
    a1, a2 = B[:, 0], B[:, 1]
    m = BodyModel.build("m", [{"name": "j", "parent": "world", "segment": "s", "origin": [0, 0, 0],
                               "axes": [a1.tolist(), a2.tolist()], "frame_rotation": F.tolist()}], [])
    q = rng.uniform(-3, 3, (7, 2))
    R = joint_rotation(m.joints[0], q)
    for n in range(len(q)):
        R1 = Rotation.from_rotvec(q[n, 0] * a1).as_matrix()
        R2 = Rotation.from_rotvec(q[n, 1] * (R1 @ a2)).as_matrix()
        np.testing.assert_allclose(R[n], R2 @ R1 @ F, atol=1e-12)   # R_a2'(q2) R_a1(q1) = R_a1(q1) R_a2(q2)
    np.testing.assert_allclose(joint_rotation(m.joints[0], np.zeros((1, 2)))[0], F, atol=1e-15)


def test_single_vector_axis_is_normalised_and_rotates_about_it():
    m = model_from_toml('''
[[joints]]
name = "hinge"
parent = "world"
segment = "s"
origin = [0.0, 0.0, 0.0]
axes = [[0.1, 0.99, 0.0]]
''')
    j = m.joints[0]
    a = np.array([0.1, 0.99, 0.0]) / np.hypot(0.1, 0.99)
    np.testing.assert_allclose(j.axis_vectors[0], a, atol=1e-15)
    q = np.array([[0.7]])
    np.testing.assert_allclose(joint_rotation(j, q)[0], Rotation.from_rotvec(0.7 * a).as_matrix(), atol=1e-14)
    assert m.ndof == 1 and m.dof_names == ["hinge_1"]


def test_coordinate_vectors_give_the_same_model_as_letters():
    """axes = [[0,0,1],[1,0,0]] is 'zx': forward kinematics and readings agree to rounding."""
    rng = np.random.default_rng(5)
    base = {"name": "j", "parent": "world", "segment": "s", "origin": [0.1, 0.2, 0.0]}
    unit = [{"name": "u", "segment": "s", "position": [0.0, -0.2, 0.05]}]
    m_letters = BodyModel.build("a", [base | {"axes": "zx"}], unit)
    m_vectors = BodyModel.build("b", [base | {"axes": [[0, 0, 1], [1, 0, 0]]}], unit)
    assert m_vectors.joints[0].axes == "zx"
    q, qd, qdd = (rng.uniform(-2, 2, (9, 2)) for _ in range(3))
    np.testing.assert_allclose(sensor_model(m_vectors, q, qd, qdd).f_unit_g,
                               sensor_model(m_letters, q, qd, qdd).f_unit_g, atol=1e-15)


@pytest.mark.parametrize("seed", range(4))
def test_closed_form_solver_recovers_a_static_pose_of_a_vector_axis_joint_with_frame_rotation(seed):
    """The closed-form solution (both branches) contains the true pose; with limits around the true
    pose, the solver returns it.  Independent: the rest reading from the sensor model."""
    rng = np.random.default_rng(40 + seed)
    B, F = random_rotation(rng), random_rotation(rng)
    nd = 1 + seed % 2
    q_true = rng.uniform(-1.2, 1.2, (1, nd))
    lim = [[float(np.degrees(x)) - 30, float(np.degrees(x)) + 30] for x in q_true[0]]
    m = BodyModel.build("m", [{"name": "j", "parent": "world", "segment": "s", "origin": [0, 0, 0],
                               "axes": [B[:, k].tolist() for k in range(nd)], "frame_rotation": F.tolist(),
                               "limits": lim}],
                        [{"name": "u", "segment": "s", "position": [0.0, -0.2, 0.0], "rotation": random_rotation(rng).tolist()}])
    z = np.zeros_like(q_true)
    f = sensor_model(m, q_true, z, z).f_unit_g[:, 0]
    u_seg = f @ m.units[0].R_segment_unit.T                  # the reading in the segment frame
    qs, flags, cands = solve_joint(m.joints[0], m.up_world[None, :], u_seg, None)
    np.testing.assert_allclose(qs, q_true, atol=1e-9)


def test_free_root_translation_moves_every_segment_and_is_kept_apart_from_the_angles():
    m = model_from_toml('''
[[joints]]
name = "pelvis"
parent = "world"
segment = "pelvis"
origin = [0.0, 1.0, 0.0]
axes = "yzx"
limits = [[-180, 180], [-90, 90], [-180, 180]]
free = true

[[joints]]
name = "hip"
parent = "pelvis"
segment = "thigh"
origin = [0.0, -0.1, 0.1]
axes = "z"
''')
    assert m.ndof == 4 and m.dof_names == ["pelvis_1", "pelvis_2", "pelvis_3", "hip_1"]
    assert m.translation_names == ["pelvis_tx", "pelvis_ty", "pelvis_tz"]
    q = np.zeros((2, 4))
    t = np.array([[0.0, 0.0, 0.0], [1.0, -0.2, 0.5]])
    segs = forward_kinematics(m, q, translation_m=t)
    np.testing.assert_allclose(segs["thigh"].p_world_m[1] - segs["thigh"].p_world_m[0], t[1], atol=1e-15)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        forward_kinematics(m, q, translation_m=np.zeros((2, 2)))
    # a free root's translation acceleration is seen by every unit, like a moving base: +a/g0 in the world
    m2 = m.replace_units([{"name": "u", "segment": "thigh", "position": [0.0, -0.3, 0.0]}])
    a = np.array([[0.5, 2.0, -1.0]])
    f0 = sensor_model(m2, q[:1], q[:1], q[:1]).f_unit_g
    f1 = sensor_model(m2, q[:1], q[:1], q[:1], translation_acc_mps2=a).f_unit_g
    np.testing.assert_allclose(f1 - f0, a[:, None, :] / G0_MPS2, atol=1e-15)   # all rotations zero here


def test_new_fields_round_trip_through_to_toml():
    rng = np.random.default_rng(8)
    m = random_mechanism(rng, n_joints=4)
    m = BodyModel.build(m.name, [d | ({"branch": "nearest-zero"} if i == 1 else {})
                                 for i, d in enumerate(m.to_dict()["joints"])], m.to_dict()["units"],
                        m.to_dict()["gravity"])
    m2 = model_from_toml(m.to_toml(), source="roundtrip")
    for a, b in zip(m.joints, m2.joints):
        assert (a.axes, a.free, a.branch, a.vector_axes) == (b.axes, b.free, b.branch, b.vector_axes)
        np.testing.assert_allclose(a.axis_vectors, b.axis_vectors, atol=1e-15)
        np.testing.assert_allclose(a.R_parent_axes, b.R_parent_axes, atol=1e-15)
        np.testing.assert_allclose(a.frame_rotation, b.frame_rotation, atol=1e-15)
    assert m2.joints[1].branch == "nearest-zero" and m2.joints[0].free
    # and again: the text is a fixed point after one round
    assert model_from_toml(m2.to_toml()).to_toml() == m2.to_toml()


BASE = '''
[[joints]]
name = "root"
parent = "world"
segment = "a"
origin = [0.0, 0.0, 0.0]
axes = "zx"
limits = [[-90, 90], [-90, 90]]

[[joints]]
name = "child"
parent = "a"
segment = "b"
origin = [0.0, -0.3, 0.0]
axes = "z"
'''


@pytest.mark.parametrize("old, new, match", [
    ('axes = "z"\n', 'axes = [[0.0, 0.0, 0.0]]\n', r"'child'.*axis 1 \[0.0, 0.0, 0.0\] is zero"),
    ('axes = "z"\n', 'axes = [0.0, 0.0, 1.0]\n', r"'child'.*double brackets"),
    ('axes = "z"\n', 'axes = [[0.0, 1.0]]\n', r"'child'.*'axes' must be 1 to 3 letters .* or a list of 1 to 3 vectors"),
    ('axes = "z"\n', 'axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 0]]\n', r"'child'.*list of 1 to 3 vectors"),
    ('axes = "z"\n', 'axes = [["a", 0, 0]]\n', r"'child'.*'axes' must be"),
    ('axes = "z"\n', 'axes = [[1, 0, 0], [0.1, 1, 0]]\n', r"'child'.*axes 1 and 2 .* are not perpendicular"),
    ('axes = "z"\n', 'axes = [[1, 0, 0], [0, 1, 0], [0.5, 0, 0.5]]\n', r"'child'.*axis 3 .* must be perpendicular"),
    ('axes = "z"\n', 'axes = "z"\nframe_rotation = [[1, 0, 0], [0, 1, 0]]\n', r"'child'.*'frame_rotation' must be a proper rotation"),
    ('axes = "z"\n', 'axes = "z"\nframe_rotation = [[0, 1, 0], [1, 0, 0], [0, 0, 1]]\n', r"'frame_rotation'.*determinant \+1"),
    ('axes = "z"\n', 'axes = "z"\nframe_rotation = [[2, 0, 0], [0, 1, 0], [0, 0, 1]]\n', r"'frame_rotation'.*orthonormal"),
    ('axes = "z"\n', 'axes = "xyz"\nfree = true\n', r"'child'.*only a root joint .* can be free"),
    ('axes = "zx"\n', 'axes = "zx"\nfree = true\n', r"'root'.*a free joint has three rotations.*got 2"),
    ('axes = "zx"\n', 'axes = "zx"\nfree = "yes"\n', r"'root'.*'free' must be true or false"),
    ('axes = "zx"\n', 'axes = "zx"\nbranch = "closest"\n', r"'root'.*'branch' must be one of 'plus', 'nearest-zero'"),
    ('axes = "zx"\n', 'axes = "zx"\nfree_root = true\n', r"joints\[0\]: unknown field\(s\) 'free_root'"),
])
def test_bad_mechanism_fields_name_the_joint_and_the_fix(old, new, match):
    assert old in BASE
    with pytest.raises(ModelError, match=match):
        model_from_toml(BASE.replace(old, new, 1), source="m.toml")


def test_three_dof_joint_without_limits_says_its_branch_rule_at_load():
    text = BASE.replace('axes = "z"\n', 'axes = "xzy"\n', 1)
    with pytest.warns(ModelWarning, match=r"joint 'child': a 3-DOF joint without limits.*'plus'.*branch ="):
        model_from_toml(text)
    for extra in ('branch = "plus"\n', 'branch = "nearest-zero"\n', 'limits = [[-90, 90], [-90, 90], [-90, 90]]\n'):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            model_from_toml(text.replace('axes = "xzy"\n', 'axes = "xzy"\n' + extra, 1))


@pytest.mark.parametrize("axes", ["xz", "xy", "zy"])
def test_nearest_zero_branch_takes_the_solution_near_zero_on_the_first_frame(axes):
    """With no limits, the '+' solution of these axes at a pose near zero is the far one
    (e.g. xz at (10, 5) deg gives (170, -175)); the 'nearest-zero' rule gives the true pose."""
    q_true = np.radians([[10.0, 5.0]])
    z = np.zeros_like(q_true)
    got = {}
    for rule in ("plus", "nearest-zero"):
        m = BodyModel.build("m", [{"name": "j", "parent": "world", "segment": "s", "origin": [0, 0, 0],
                                   "axes": axes, "branch": rule}],
                            [{"name": "u", "segment": "s", "position": [0, -0.2, 0]}])
        f = sensor_model(m, q_true, z, z).f_unit_g[:, 0]
        got[rule] = solve_joint(m.joints[0], m.up_world[None, :], f, None)[0]
    np.testing.assert_allclose(got["nearest-zero"], q_true, atol=1e-12)
    assert np.abs(got["plus"] - q_true).max() > 1.0     # the other branch: what the rule is for


def test_capture_of_a_free_root_model_reports_its_translation_as_nan(tmp_path):
    """End to end: a free root on a vector-axis chain, simulated at rest in a pose, captured by the
    gravity method: the angles are recovered (the true pose is within the limits), the translation
    columns are written and NaN."""
    from accmocap import capture, simulate
    from accmocap.simulate.motions import StaticMotion
    m = model_from_toml('''
[[joints]]
name = "base"
parent = "world"
segment = "a"
origin = [0.0, 1.0, 0.0]
axes = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]
limits = [[-80, 80], [-80, 80], [-180, 180]]
free = true

[[joints]]
name = "hinge"
parent = "a"
segment = "b"
origin = [0.0, -0.3, 0.0]
axes = [[0.1, 0.0, 0.99]]
frame_rotation = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
limits = [[-170, 170]]

[[units]]
name = "ua"
segment = "a"
position = [0.0, -0.1, 0.0]

[[units]]
name = "ub"
segment = "b"
position = [0.0, -0.1, 0.0]
''')
    pose_deg = np.array([20.0, -15.0, 0.0, 40.0])
    sim = simulate(m, StaticMotion(np.radians(pose_deg)), duration_s=1.0, rate_hz=50.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")       # the unobservable third root DOF is announced
        res = capture(m, sim.recording, method="gravity")
    q = np.degrees(res.angles.q_rad)
    # base_3 (about the vertical, axis 3 here) is held and NaN; the rest is exact (noise-free readings)
    np.testing.assert_allclose(q[:, [0, 1, 3]], np.broadcast_to(pose_deg[[0, 1, 3]], (len(q), 3)), atol=1e-6)
    for c in ("base_tx", "base_ty", "base_tz"):
        assert np.isnan(res.angles.extra[c]).all()


def _write_table(path, t, cols: dict):
    names = list(cols)
    data = np.column_stack([t] + [cols[n] for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(["time"] + names), comments="", fmt="%.9f")


def test_a_motion_table_in_any_column_order_simulates_the_same_as_in_model_order(tmp_path):
    """The fullbody preset stores joints parents first; a table whose columns follow another order (here
    reversed, with capture's diagnostic columns mixed in) gives the identical recording."""
    from accmocap import load_model, make_motion, simulate
    m = load_model("fullbody")
    t = np.arange(60) / 30.0
    rng = np.random.default_rng(2)
    deg = {n: 10 * np.sin(2 * np.pi * rng.uniform(0.2, 1.0) * t + rng.uniform(0, 6)) for n in m.dof_names}
    _write_table(tmp_path / "model_order.csv", t, deg)
    shuffled = {n: deg[n] for n in reversed(m.dof_names)}
    shuffled = {"pelvis_flags": np.zeros_like(t), **shuffled, "neck_1_sd": np.ones_like(t)}
    _write_table(tmp_path / "any_order.csv", t, shuffled)
    a = simulate(m, make_motion(str(tmp_path / "model_order.csv"), m), rate_hz=30.0, seed=4)
    b = simulate(m, make_motion(str(tmp_path / "any_order.csv"), m), rate_hz=30.0, seed=4)
    np.testing.assert_array_equal(a.recording.f_g, b.recording.f_g)
    np.testing.assert_array_equal(a.truth.q_rad, b.truth.q_rad)


def test_a_motion_table_names_its_missing_and_extra_columns(tmp_path):
    from accmocap import RecordingFormatError, load_model, make_motion
    m = load_model("arm")
    t = np.arange(20) / 10.0
    _write_table(tmp_path / "m.csv", t, {"elbow_1": t, "shoulder_1": t, "wrist_1": t})
    with pytest.raises(RecordingFormatError, match=r"missing DOF column\(s\) of model 'arm': shoulder_2; "
                                                   r"column\(s\) not DOFs of model 'arm': wrist_1"):
        make_motion(str(tmp_path / "m.csv"), m)
    _write_table(tmp_path / "x.csv", t, {"elbow_1": t, "shoulder_1": t, "shoulder_2": t, "wrist_1": t})
    with pytest.raises(RecordingFormatError, match=r"column\(s\) not DOFs of model 'arm': wrist_1"):
        make_motion(str(tmp_path / "x.csv"), m)


def test_a_motion_table_with_a_free_root_translation_moves_the_root(tmp_path):
    """<joint>_tx,_ty,_tz columns (metres) of a free root drive its translation: the readings change by
    the translation's acceleration / g0 in the world frame (zero rotation here), checked against the
    analytic second derivative of the table's sine."""
    from accmocap import load_model, make_motion, simulate
    m = model_from_toml('''
[[joints]]
name = "base"
parent = "world"
segment = "a"
origin = [0.0, 1.0, 0.0]
axes = "yzx"
limits = [[-180, 180], [-90, 90], [-180, 180]]
free = true

[[units]]
name = "u"
segment = "a"
position = [0.0, -0.1, 0.0]
''')
    t = np.arange(400) / 100.0
    w = 2 * np.pi * 0.5
    cols = {"base_1": 0 * t, "base_2": 0 * t, "base_3": 0 * t, "base_tx": 0.2 * np.sin(w * t),
            "base_ty": 0 * t, "base_tz": 0 * t}
    _write_table(tmp_path / "tr.csv", t, cols)
    from accmocap.simulate.errors import IDEAL
    sim = simulate(m, make_motion(str(tmp_path / "tr.csv"), m), rate_hz=100.0, errors=IDEAL, seed=0)
    inner = slice(50, 350)          # away from the table's ends, where the spline is free
    ax = -0.2 * w ** 2 * np.sin(w * sim.recording.time_s[inner]) / G0_MPS2
    # 2e-3 g: the smoothing spline's second derivative of a 6-decimal table (measured ~1e-4 g)
    np.testing.assert_allclose(sim.recording.f_g[inner, 0, 0], ax, atol=2e-3)
    np.testing.assert_allclose(sim.recording.f_g[inner, 0, 1], 1.0, atol=2e-3)


def test_bvh_export_refuses_a_joint_it_cannot_describe(tmp_path):
    from accmocap import RecordingFormatError
    from accmocap.io.bvh_writer import write_bvh
    from accmocap.io.tables import AnglesTable
    m = BodyModel.build("m", [{"name": "j", "parent": "world", "segment": "s", "origin": [0, 0, 0],
                               "axes": [[0.1, 0.99, 0.0]]}], [])
    t = AnglesTable(np.arange(3.0), np.zeros((3, 1)), m.dof_names)
    with pytest.raises(RecordingFormatError, match=r"BVH cannot describe joint\(s\) j"):
        write_bvh(tmp_path / "a.bvh", t, m)
