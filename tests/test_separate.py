"""Separation geometry and eq. 29-37 (accmocap.separate), checked against the Newton-Euler model's own
segment states, analytic weights and random affine fields."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from accmocap import IDEAL, load_model, make_motion, simulate
from accmocap.capture.methods import METHODS, make_method
from accmocap.kinematics.forward import G0_MPS2, sensor_model
from accmocap.model.body import BodyModel
from accmocap.separate import (GeometryWarning, SeparationError, SeparationMethod, affine_weights, format_report,
                               separate, separation_report, split_pair)


def _truth_segments(model, motion, t):
    q, qd, qdd = motion.evaluate(t)
    return sensor_model(model, q, qd, qdd).segments


def test_split_pair_recovers_gravity_and_motion_of_a_pendulum():
    m = load_model("pendulum")
    mot = make_motion("pendulum", m)
    sim = simulate(m, mot, duration_s=3.0, rate_hz=100.0, errors=IDEAL)
    f = sim.recording.f_g
    k = 0.35 / 0.15
    g_part, a_A = split_pair(f[:, 0], f[:, 1], k)
    seg = _truth_segments(m, mot, sim.recording.time_s)["link"]
    up_seg = np.einsum("nji,j->ni", seg.R_world_segment, m.up_world)        # fixed hinge: no joint acceleration
    assert np.max(np.abs(g_part - up_seg)) < 1e-12
    # motion part of A: (alpha x p + omega x (omega x p)) / g0 in the link frame
    R = seg.R_world_segment
    w = np.einsum("nji,nj->ni", R, seg.omega_world_radps)
    al = np.einsum("nji,nj->ni", R, seg.alpha_world_radps2)
    p = np.array([0.0, -0.15, 0.0])
    expect = (np.cross(al, p) + np.cross(w, np.cross(w, np.broadcast_to(p, w.shape)))) / G0_MPS2
    assert np.max(np.abs(a_A - expect)) < 1e-12
    assert np.max(np.abs(a_A)) > 0.1      # the motion part is large: the check is not trivial


def test_pair_weights_are_the_seed_amplification():
    w, off, rank = affine_weights(np.array([[0, -0.10, 0], [0, -0.25, 0]]), np.zeros(3))
    k = 2.5
    assert np.allclose(w, [k / (k - 1), -1 / (k - 1)], atol=1e-12)
    assert off < 1e-12 and rank == 1
    rep = separation_report(load_model("arm"))
    ua = rep["segments"][0]
    assert ua["k"] == pytest.approx(2.5)
    assert ua["amplification"]["near (k/(k-1))"] == pytest.approx(5 / 3)
    assert ua["amplification"]["far (1/(k-1))"] == pytest.approx(2 / 3)
    # a 1 mm error per unit at the typical motion: |w| sum * 1 mm * sqrt(w^4 + a^2) / g0
    expect = (5 / 3 + 2 / 3) * 1e-3 * np.hypot(np.pi ** 2, 4 * np.pi) / G0_MPS2 * 1000
    assert ua["queries"][0]["length_error_bias_mg"] == pytest.approx(expect)
    assert "k = 2.500" in format_report(rep)


def test_offset_is_the_distance_from_the_units_line():
    P = np.array([[0.02, -0.1, 0.0], [0.02, -0.3, 0.0]])
    w, off, rank = affine_weights(P, np.zeros(3))
    assert off == pytest.approx(0.02, abs=1e-12) and rank == 1
    assert np.allclose(w @ P, [0.02, 0.0, 0.0])     # reproduces the foot point on the line


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(4, 7))
def test_affine_weights_reproduce_any_affine_field(seed, m):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-0.2, 0.2, (m, 3))
    if np.linalg.svd(P - P.mean(0), compute_uv=False)[-1] < 0.03:
        return                                  # nearly coplanar draw: the units span less than 3-D
    f0, K, x = rng.normal(size=3), rng.normal(size=(3, 3)), rng.uniform(-0.3, 0.3, 3)
    w, off, rank = affine_weights(P, x, var=rng.uniform(0.5, 2.0, m), min_spread_m=1e-3)
    f = f0 + P @ K.T
    assert rank == 3 and off < 1e-12
    assert np.allclose(w @ f, f0 + K @ x, atol=1e-9)
    assert w.sum() == pytest.approx(1.0)


def test_separate_matches_newton_euler_on_the_arm():
    m = load_model("arm")
    mot = make_motion("arm-swing", m)
    sim = simulate(m, mot, duration_s=2.0, rate_hz=100.0, errors=IDEAL)
    res = separate(m, sim.recording.f_g)
    segs = _truth_segments(m, mot, sim.recording.time_s)
    for s in m.segments:
        st_ = segs[s]
        expect = np.einsum("nji,nj->ni", st_.R_world_segment, st_.a_world_mps2 / G0_MPS2 - m.gravity_world)
        assert np.max(np.abs(res.joint_g[s] - expect)) < 1e-12
    # carried to the elbow in the upper-arm frame = the forearm's joint vector rotated back
    ua, fa = segs["upper_arm"], segs["forearm"]
    R_ua_fa = np.einsum("nji,njk->nik", ua.R_world_segment, fa.R_world_segment)
    carried = np.einsum("nij,nj->ni", R_ua_fa, res.joint_g["forearm"])
    assert np.max(np.abs(res.at_child_g["elbow"] - carried)) < 1e-12
    assert np.max(np.linalg.norm(res.motion_unit_g, axis=2)) > 0.05


def _offset_model(dx=0.02):
    return BodyModel.build("off", [{"name": "j", "parent": "world", "segment": "s", "origin": [0, 0, 0], "axes": "zx",
                                    "limits": [[-90, 90], [-90, 90]]}],
                           [{"name": "A", "segment": "s", "position": [dx, -0.15, 0]},
                            {"name": "B", "segment": "s", "position": [dx, -0.35, 0]}])


def test_units_off_the_line_warn_with_distance_and_cost():
    with pytest.warns(GeometryWarning, match=r"joint centre is 20\.0 mm \(\d+\.\d deg\) off the line of units A, B.*mg"):
        SeparationMethod(_offset_model(0.02))
    with warnings.catch_warnings():
        warnings.simplefilter("error", GeometryWarning)
        SeparationMethod(load_model("arm"))      # collinear: no warning


def test_rigid_uses_every_unit_and_is_exact_off_axis():
    units = [{"name": n, "segment": "s", "position": p} for n, p in
             (("U1", [0.05, -0.10, 0.0]), ("U2", [-0.05, -0.25, 0.0]), ("U3", [0.0, -0.30, 0.05]),
              ("U4", [0.0, -0.40, -0.05]))]
    m = BodyModel.build("four", [{"name": "j", "parent": "world", "segment": "s", "origin": [0, 0, 0], "axes": "zx",
                                  "limits": [[-90, 90], [-90, 90]]}], units)
    assert METHODS["rigid"][2](m) and METHODS["dual"][2](m)
    sim = simulate(m, make_motion("swing", m), duration_s=3.0, rate_hz=100.0, errors=IDEAL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rigid = make_method("rigid", m, track_jerk_g_ps3=None, with_sd=False)
        dual = make_method("dual", m, track_jerk_g_ps3=None, with_sd=False)
    valid = np.ones(sim.recording.f_g.shape[:2], bool)
    qr = rigid.step(rigid.init_state(), sim.recording.time_s, sim.recording.f_g, valid)[0].q_rad
    qd = dual.step(dual.init_state(), sim.recording.time_s, sim.recording.f_g, valid)[0].q_rad
    assert np.max(np.abs(qr - sim.truth.q_rad)) < 1e-9
    assert np.max(np.abs(qd - sim.truth.q_rad)) > 1e-3       # a pair off the joint's line leaves a motion term


def test_error_paths():
    with pytest.raises(SeparationError, match="differ from 1"):
        split_pair(np.zeros((2, 3)), np.zeros((2, 3)), 1.0)
    m = load_model("arm")
    with pytest.raises(SeparationError, match=r"noise_cov_g2\['ua_near'\] must be a \(3, 3\)"):
        SeparationMethod(m, noise_cov_g2={"ua_near": np.eye(2)})
    with pytest.raises(SeparationError, match="does not have"):
        SeparationMethod(m, noise_cov_g2={"nope": np.eye(3)})
    with pytest.raises(SeparationError, match="track_jerk_g_ps3"):
        SeparationMethod(m, track_jerk_g_ps3=-1)
    one = BodyModel.build("one", [{"name": "j", "parent": "world", "segment": "s", "origin": [0, 0, 0], "axes": "z"}],
                          [{"name": "A", "segment": "s", "position": [0, -0.2, 0]}])
    with pytest.raises(SeparationError, match="at least two units"):
        SeparationMethod(one)
    with pytest.raises(ValueError, match="cannot run on model 'one'"):
        make_method("dual", one)


def test_inspect_cli(capsys):
    from accmocap.cli import main
    assert main(["inspect", "arm"]) == 0
    out = capsys.readouterr().out
    assert "ua_near + ua_far, k = 2.500" in out and "near unit x1.667" in out
    assert main(["inspect", "no_such_model"]) == 2


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000))
def test_solve_joint_round_trip(seed):
    """angles -> the vector in both frames -> angles (the branch inside the limits), for zx and z joints;
    guards the vectorised solve_joint helpers (accmocap.angles.solve) the chain relies on."""
    from accmocap.angles import solve_joint
    from accmocap.kinematics.forward import joint_rotation
    rng = np.random.default_rng(seed)
    m = load_model("arm")
    for j in m.joints:
        lo, hi = j.limits_rad[:, 0] + 0.2, j.limits_rad[:, 1] - 0.2
        if j.ndof == 2:
            hi = np.minimum(hi, [np.pi / 2 - 0.2, np.pi / 2 - 0.2])   # away from cos(q1) = 0
        q = rng.uniform(lo, hi, (50, j.ndof))
        u_P = rng.normal(size=(50, 3)) if j.ndof == 1 else np.broadcast_to(m.up_world, (50, 3))
        u_S = np.einsum("nji,nj->ni", joint_rotation(j, q), u_P)
        q_hat, flags, _ = solve_joint(j, u_P, u_S, None)
        ok = (flags & 1) == 0                                         # not singular
        assert ok.mean() > 0.5
        assert np.max(np.abs(q_hat[ok] - q[ok])) < 1e-9


def test_length_error_leaves_the_predicted_motion_term():
    """Seed eq. 33-37: unit A really 1 mm farther out than assumed leaves w_A K delta in the separated
    vector; the report's figure bounds it at the motion's own peak rate and acceleration."""
    from accmocap.separate import length_error_bias_g
    from accmocap.simulate import UnitErrors
    m = load_model("pendulum")
    mot = make_motion("pendulum", m)
    errs = [UnitErrors(position_error_m=np.array([0.0, -0.001, 0.0])), UnitErrors()]
    sim = simulate(m, mot, duration_s=3.0, rate_hz=100.0, errors=errs)
    res = separate(m, sim.recording.f_g)
    seg = _truth_segments(m, mot, sim.recording.time_s)["link"]
    R = seg.R_world_segment
    f0 = np.einsum("nji,j->ni", R, m.up_world)
    w = np.einsum("nji,nj->ni", R, seg.omega_world_radps)
    al = np.einsum("nji,nj->ni", R, seg.alpha_world_radps2)
    d = np.broadcast_to([0.0, -0.001, 0.0], w.shape)
    k = 0.35 / 0.15
    expect = k / (k - 1) * (np.cross(al, d) + np.cross(w, np.cross(w, d))) / G0_MPS2
    err = res.joint_g["link"] - f0
    assert np.max(np.abs(err - expect)) < 1e-12
    bound = length_error_bias_g(np.array([k / (k - 1), 0.0]), 0.001, np.max(np.abs(w[:, 2])), np.max(np.abs(al[:, 2])))
    assert np.max(np.linalg.norm(err, axis=1)) <= bound * (1 + 1e-9)
    assert np.max(np.linalg.norm(err, axis=1)) > 0.5 * bound      # and the bound is not loose
