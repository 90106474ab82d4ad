"""Joint angles from gravity (seed eq. 10-11, corrected and generalised; eq. 49-51 down a chain).

Readings come from the Newton-Euler sensor model at rest, or from the seed's closed form (eq. 6-8);
the truth is the angles that produced them."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from accmocap import BodyModel, Recording, capture, load_model, sensor_model
from accmocap.angles import FLAG_AMBIGUOUS, FLAG_OUT_OF_LIMITS, FLAG_SINGULAR, solve_joint, unobservable_dofs
from accmocap.methods import GravityMethod
from accmocap.errors import ObservabilityWarning
from accmocap.kinematics import joint_rotation
from accmocap.kinematics.rotations import axis_rotation

E = {"x": np.array([1.0, 0, 0]), "y": np.array([0, 1.0, 0]), "z": np.array([0, 0, 1.0])}
COMBOS = ["x", "y", "z", "xy", "xz", "yx", "yz", "zx", "zy"]


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def random_rotation(rng):
    v = rng.normal(size=4)
    w, x, y, z = v / np.linalg.norm(v)            # uniform random unit quaternion
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def one_joint_model(axes, rng, gravity=(0.0, -1.0, 0.0), limits=None, n_units=2):
    j = {"name": "j", "parent": "world", "segment": "s", "origin": [0, 0, 0], "axes": axes}
    if limits is not None:
        j["limits"] = limits
    units = [{"name": f"u{k}", "segment": "s", "position": rng.uniform(-0.3, 0.3, 3).tolist(),
              "rotation": random_rotation(rng).tolist()} for k in range(n_units)]
    return BodyModel.build("one", [j], units, gravity=list(gravity))


def at_rest(model, q):
    z = np.zeros_like(q)
    return Recording(np.arange(len(q)) * 0.01, sensor_model(model, q, z, z).f_unit_g, model.unit_names)


def branch_geometry(axes, up):
    """Independent geometry of the two solutions of a 2-DOF joint R_a1(q1) R_a2(q2) for reference u
    (= up, in the parent frame): with theta_P the angle of u about a1 measured from a2, the two
    solutions have q1 and 2 theta_P - q1, i.e. one in [theta_P - pi, theta_P], one in
    [theta_P, theta_P + pi]; they meet (singular) at q1 = theta_P (mod pi)."""
    a1, a2 = E[axes[0]], E[axes[1]]
    a3 = np.cross(a1, a2)
    return np.arctan2(up @ a3, up @ a2)


def sample_case(axes, rng, gravity, n=40, margin=np.radians(12)):   # > singular_deg = 10
    """Random true angles (N, ndof) and the limits that make them the only solution."""
    up = -np.asarray(gravity)
    ndof = len(axes)
    q = rng.uniform(-np.pi, np.pi, (n, ndof))
    limits = None
    if ndof == 2 and abs(up @ E[axes[0]]) < 0.999:
        th = branch_geometry(axes, up)
        lo = th - np.pi if rng.random() < 0.5 else th       # pick either branch by its limits
        q[:, 0] = rng.uniform(lo + margin, lo + np.pi - margin, n)
        # avoid the second singularity (u_S // a2) for a general gravity direction
        limits = np.degrees([[lo, lo + np.pi], [-180.0, 180.0]]).tolist()
    return q, limits


def gravity_vector(rng, default, axes):
    """-y, or a random direction at least 20 deg away from the joint's first axis (closer, that DOF
    is near-unobservable everywhere and its samples are flagged singular: not a recovery test)."""
    if default:
        return np.array([0.0, -1.0, 0.0])
    while True:
        g = rng.normal(size=3)
        g /= np.linalg.norm(g)
        if abs(g @ E[axes[0]]) < np.cos(np.radians(20)):
            return g


@pytest.mark.parametrize("axes", COMBOS)
@pytest.mark.parametrize("default_gravity", [True, False], ids=["g=-y", "g=random"])
@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_angles_to_readings_to_angles(axes, default_gravity, seed):
    rng = np.random.default_rng(seed)
    g = gravity_vector(rng, default_gravity, axes)
    up = -g
    q, limits = sample_case(axes, rng, g)
    model = one_joint_model(axes, rng, gravity=g, limits=limits)
    # which DOFs gravity cannot see: a root joint's first axis along gravity
    vertical_first = abs(up @ E[axes[0]]) > 1 - 1e-9
    if vertical_first:
        with pytest.warns(ObservabilityWarning, match=r"j_1 \(rotation about the vertical\)"):
            res = capture(model, at_rest(model, q), method="gravity")
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("error", ObservabilityWarning)
            res = capture(model, at_rest(model, q), method="gravity")
    est = res.angles.q_rad
    if vertical_first:
        assert np.isnan(est[:, 0]).all()               # never estimated
        np.testing.assert_allclose(wrap(est[:, 1:] - q[:, 1:]), 0, atol=1e-7)
        return
    # the limits leave one solution; away from the singularities it is the truth.  (With a random
    # gravity a 2-DOF joint also has the pose-dependent singularity u_S // a2: flagged, and excluded.)
    fl = res.angles.extra["j_flags"]
    ok = (fl & FLAG_SINGULAR) == 0
    assert ok.mean() > 0.5
    if default_gravity:
        assert ok.all()
    np.testing.assert_allclose(wrap(est - q)[ok], 0, atol=1e-7)
    assert not (fl & FLAG_AMBIGUOUS).any() and not (fl & FLAG_OUT_OF_LIMITS).any()


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), axes=st.sampled_from(["xy", "xz", "yx", "yz", "zx", "zy"]))
def test_solve_joint_general_reference_vector(seed, axes):
    """Any reference vector (as a child joint sees the carried vector): one of the two candidates is the
    truth, and both candidates map u_P to u_S exactly."""
    rng = np.random.default_rng(seed)
    n = 30
    u_P = rng.normal(size=(n, 3))
    u_P /= np.linalg.norm(u_P, axis=1, keepdims=True)
    q = rng.uniform(-np.pi, np.pi, (n, 2))
    j = one_joint_model(axes, rng).joints[0]
    R = joint_rotation(j, q)
    u_S = np.einsum("nji,nj->ni", R, u_P)
    _, flags, cands = solve_joint(j, u_P, 3.0 * u_S, None)   # the length of u does not matter
    err = np.min([np.abs(wrap(cands[:, b] - q)).max(axis=1) for b in range(2)], axis=0)
    ok = (flags & FLAG_SINGULAR) == 0
    assert ok.sum() >= 1
    assert err[ok].max() < 1e-7
    for b in range(2):
        Rb = joint_rotation(j, cands[:, b])
        np.testing.assert_allclose(np.einsum("nji,nj->ni", Rb, u_P), u_S, atol=1e-9)


def test_zx_matches_corrected_seed_equations():
    """Readings from the seed's closed form (eq. 6-8), angles from the corrected eq. 10-11."""
    rng = np.random.default_rng(3)
    al = rng.uniform(-np.radians(85), np.radians(85), 200)
    be = rng.uniform(-np.pi, np.pi, 200)
    f = np.column_stack([np.sin(al), np.cos(al) * np.cos(be), -np.cos(al) * np.sin(be)])   # eq. 6-8
    beta = np.arctan2(-f[:, 2], f[:, 1])                                                    # eq. 11
    alpha = np.arctan2(f[:, 0], f[:, 1] * np.cos(beta) - f[:, 2] * np.sin(beta))           # eq. 10, corrected
    np.testing.assert_allclose(alpha, al, atol=1e-12)
    np.testing.assert_allclose(wrap(beta - be), 0, atol=1e-12)
    link = load_model("link2dof")
    rec = Recording(np.arange(200) * 0.01, np.stack([f, f], axis=1), link.unit_names)
    est = capture(link, rec, method="gravity").angles.q_rad
    np.testing.assert_allclose(est[:, 0], alpha, atol=1e-12)
    np.testing.assert_allclose(wrap(est[:, 1] - beta), 0, atol=1e-12)
    # the paper's printed eq. 10, alpha = atan(-f_x cos(beta) / f_y), has the wrong sign
    printed = np.arctan(-f[:, 0] * np.cos(beta) / f[:, 1])
    assert np.abs(printed - al).max() > 0.5
    # and the sensor model agrees with eq. 6-8
    z = np.zeros((200, 2))
    np.testing.assert_allclose(sensor_model(link, np.column_stack([al, be]), z, z).f_unit_g[:, 0], f, atol=1e-14)


def test_branch_by_limits():
    """Pose (alpha, beta) and (180 - alpha, beta + 180) give the same reading; the limits decide."""
    rng = np.random.default_rng(0)
    true_plus = np.radians([[30.0, 40.0]])
    true_minus = np.radians([[150.0, -140.0]])             # the other solution for the same reading
    for lim, expect in (([[-90, 90], [-180, 180]], true_plus), ([[90, 270], [-180, 180]], true_minus),
                        ([[-180, 180], [-90, 90]], true_plus), ([[-180, 180], [90, 270]], true_minus)):
        m = one_joint_model("zx", rng, limits=lim)
        res = capture(m, at_rest(m, true_plus), method="gravity")
        np.testing.assert_allclose(wrap(res.angles.q_rad - expect), 0, atol=1e-9)
        assert res.angles.extra["j_flags"][0] & (FLAG_AMBIGUOUS | FLAG_OUT_OF_LIMITS) == 0
    # neither solution inside the limits: the nearest is taken and the sample flagged
    m = one_joint_model("zx", rng, limits=[[-10, 10], [-10, 10]])
    res = capture(m, at_rest(m, true_plus), method="gravity")
    assert res.angles.extra["j_flags"][0] & FLAG_OUT_OF_LIMITS


def test_branch_by_continuity_and_ambiguous_flag():
    """No limits: both solutions are legal; the estimate follows the previous frame and is flagged.
    The motion crosses the singularity alpha = 90 deg and goes on to 150 deg on the other side."""
    rng = np.random.default_rng(1)
    m = one_joint_model("zx", rng)
    t = np.linspace(0, 4, 801)
    q = np.column_stack([np.radians(75) * (1 - np.cos(np.pi * t / 2)),       # 0 -> 150 -> 0 deg
                         np.radians(25) * np.sin(2 * np.pi * 0.7 * t)])
    res = capture(m, at_rest(m, q), method="gravity")
    est, fl = res.angles.q_rad, res.angles.extra["j_flags"]
    sing = (fl & FLAG_SINGULAR) > 0
    assert ((fl & FLAG_AMBIGUOUS) > 0)[~sing].all()
    np.testing.assert_allclose(wrap(est - q)[~sing], 0, atol=1e-6)
    assert np.degrees(est[~sing, 0]).max() > 149                         # really on the far branch
    # the continuity state of a solve_joint call: a previous pose near the far branch picks it
    qa = np.radians([[150.0, -140.0]])
    u_S = np.einsum("nji,j->ni", joint_rotation(m.joints[0], qa), [0, 1.0, 0])
    for prev, expect in ((np.radians([145.0, -135.0]), qa), (np.radians([25.0, 35.0]), np.radians([[30, 40]]))):
        got, flags, _ = solve_joint(m.joints[0], np.array([[0, 1.0, 0]]), u_S, prev)
        np.testing.assert_allclose(wrap(got - expect), 0, atol=1e-9)
        assert flags[0] & FLAG_AMBIGUOUS


def test_zx_singular_near_cos_alpha_zero():
    rng = np.random.default_rng(2)
    m = load_model("link2dof")
    al = np.radians([0, 45, 70, 79, 81, 84, 86, 89, 89.99, -86, -84, -70])
    q = np.column_stack([al, rng.uniform(-1, 1, len(al))])
    fl = capture(m, at_rest(m, q), method="gravity").angles.extra["joint_flags"]
    singular = (fl & FLAG_SINGULAR) > 0
    np.testing.assert_array_equal(singular, np.abs(np.degrees(al)) > 80)     # singular_deg = 10
    fl5 = capture(m, at_rest(m, q), method="gravity", singular_deg=5.0).angles.extra["joint_flags"]
    np.testing.assert_array_equal((fl5 & FLAG_SINGULAR) > 0, np.abs(np.degrees(al)) > 85)


def test_unobservable_dofs_reported_when_method_is_built():
    rng = np.random.default_rng(4)
    assert unobservable_dofs(load_model("arm")) == {}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        GravityMethod(load_model("arm"))
    m = one_joint_model("y", rng)
    with pytest.warns(ObservabilityWarning, match=r"gravity cannot observe j_1 \(rotation about the vertical\)"):
        meth = GravityMethod(m)
    q = rng.uniform(-3, 3, (10, 1))
    out, _ = meth.step(meth.init_state(), np.arange(10.0), at_rest(m, q).f_g, np.ones((10, 2), bool))
    assert np.isnan(out.q_rad).all()
    # a child about y under a root about y is still about the vertical; under a root about x it is not
    units = [{"name": "u", "segment": "a", "position": [0, -0.1, 0]}, {"name": "v", "segment": "b", "position": [0, -0.1, 0]}]
    for root, expected in (("y", {"r_1", "c_1"}), ("x", set())):
        mm = BodyModel.build("chain", [{"name": "r", "parent": "world", "segment": "a", "origin": [0, 0, 0], "axes": root},
                                       {"name": "c", "parent": "a", "segment": "b", "origin": [0, -0.3, 0], "axes": "y"}],
                             units)
        assert set(unobservable_dofs(mm)) == expected


def test_three_dof_joint_holds_one_dof():
    rng = np.random.default_rng(5)
    m = one_joint_model("zxy", rng, limits=[[-85, 85], [-180, 180], [-180, 180]])
    q = np.column_stack([rng.uniform(-1.4, 1.4, 20), rng.uniform(-3, 3, 20), rng.uniform(-3, 3, 20)])
    with pytest.warns(ObservabilityWarning, match=r"j_3 \(a 3-DOF joint"):
        res = capture(m, at_rest(m, q), method="gravity")
    est = res.angles.q_rad
    assert np.isnan(est[:, 2]).all()
    # the two solved DOFs, with the third held at zero, reproduce the segment's tilt exactly
    R_est = joint_rotation(m.joints[0], np.column_stack([est[:, :2], np.zeros(20)]))
    R_true = joint_rotation(m.joints[0], q)
    up = np.array([0, 1.0, 0])
    np.testing.assert_allclose(np.einsum("nji,j->ni", R_est, up), np.einsum("nji,j->ni", R_true, up), atol=1e-9)


def test_arm_chain_static_poses():
    """The elbow is solved from the forearm's units and "up" carried through the shoulder's estimate."""
    rng = np.random.default_rng(6)
    arm = load_model("arm")
    n = 300
    a1 = rng.uniform(-55, 175, n)
    a1 = np.where(np.abs(a1 - 90) < 12, a1 + 24, a1)                 # away from the shoulder singularity
    q = np.radians(np.column_stack([a1, rng.uniform(-80, 80, n), rng.uniform(-5, 185, n)]))
    res = capture(arm, at_rest(arm, q), method="gravity")
    np.testing.assert_allclose(wrap(res.angles.q_rad - q), 0, atol=1e-7)
    # with the shoulder estimate off (upper-arm units tilted by 5 deg about z) the elbow, solved from the
    # carried vector, is off by the same 5 deg in the other direction: the forearm's tilt stays right
    tilted = arm.replace_units([dict(name=u.name, segment=u.segment, position=u.position_m.tolist(),
                                     rotation=(axis_rotation("z", np.radians(5.0)) if u.segment == "upper_arm"
                                               else np.eye(3)).tolist()) for u in arm.units])
    qs = np.radians([[20.0, 0.0, 60.0]])
    rec = at_rest(tilted, qs)
    est = capture(arm, rec, method="gravity").angles.q_rad
    np.testing.assert_allclose(np.degrees(est[0]), [25.0, 0.0, 55.0], atol=1e-7)


@pytest.mark.parametrize("chunk", [1, 7, 100])
def test_chunked_run_equals_batch(chunk):
    """The gravity method's state (previous angles: branch continuity, held samples) carries across
    chunks: a run split anywhere equals the unsplit run, on a motion that needs continuity."""
    from accmocap import CapturePipeline
    rng = np.random.default_rng(7)
    m = one_joint_model("zx", rng)
    t = np.linspace(0, 4, 201)
    q = np.column_stack([np.radians(75) * (1 - np.cos(np.pi * t / 2)), np.radians(25) * np.sin(4.4 * t)])
    rec = at_rest(m, q)
    rec.f_g[50:60, :] = np.nan                                        # no data: previous angles held
    pipe = CapturePipeline(m, method="gravity")
    whole = pipe.run(rec).angles
    parts = pipe.run(rec, chunk_size=chunk).angles
    np.testing.assert_array_equal(parts.q_rad, whole.q_rad)
    np.testing.assert_array_equal(parts.extra["j_flags"], whole.extra["j_flags"])
    from accmocap.angles import FLAG_NO_DATA
    assert (whole.extra["j_flags"][50:60] & FLAG_NO_DATA).all()
    np.testing.assert_array_equal(whole.q_rad[50:60], np.broadcast_to(whole.q_rad[49], (10, 2)))
