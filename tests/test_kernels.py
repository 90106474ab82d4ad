"""The solver and fusion kernels against independent references: closed forms, finite differences and
Monte Carlo (no frozen copy of older code).  Each tolerance says why it is what it is.

float64 has a unit roundoff of 1.1e-16; the kernels take a few dozen operations on unit vectors, so a
closed form holds to ~1e-14 and a tolerance of 1e-9 to 1e-12 leaves room for the conditioning near
(but not at) a singular pose, which the tests keep away from by drawing and filtering poses.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import accmocap as am
from accmocap.angles.jacobian import angle_gain2, angle_jacobian, propagate_cov, reference_jacobian
from accmocap.angles.solve import held_dof, solve_joint, wrap_into_limits, wrap_pi
from accmocap.flags import Flag
from accmocap.fuse.fusion import (fuse_information, fuse_readings, fuse_segment, inv_small, segment_noise_cov)
from accmocap.kinematics.forward import joint_rotation
from accmocap.methods.gravity import rotate_units
from accmocap.model.body import BodyModel

UP = np.array([0.0, 1.0, 0.0])


def _framed_joints(rng):
    """Joints about vector axes with a frame rotation (the axes frame code path), 1-3 DOF."""
    out = []
    for nd in (1, 2, 3):
        B = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
        F = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
        m = BodyModel.build(f"f{nd}", [{"name": "j", "parent": "world", "segment": "s", "origin": [0, 0, 0],
                                        "axes": [B[:, k].tolist() for k in range(nd)],
                                        "frame_rotation": F.tolist()}], [])
        out.append((f"framed{nd}", m.joints[0]))
    return out


def _joints():
    rng = np.random.default_rng(0)
    out = []
    for name in ("arm", "fullbody", "link2dof", "pendulum"):
        for j in am.load_model(name).joints:
            out.append((f"{name}:{j.name}", j))
    return out + _framed_joints(rng)


JOINTS = _joints()


def _poses(joint, rng, n):
    """Angles inside the joint's limits (or within +-3 rad), the held DOF of a 3-DOF joint at zero."""
    d = joint.ndof
    lim = np.array(joint.limits_rad, float) if joint.limits_rad is not None else np.tile([-3.0, 3.0], (d, 1))
    lo, hi = np.maximum(lim[:, 0], -3.0), np.minimum(lim[:, 1], 3.0)
    q = lo + (hi - lo) * rng.uniform(0.02, 0.98, (n, d))
    hold = held_dof(joint, UP)
    if hold is not None:
        q[:, hold] = 0.0
    return q, hold


@pytest.mark.parametrize("label, joint", JOINTS, ids=[j[0] for j in JOINTS])
def test_solve_joint_inverts_the_joint_rotation(label, joint):
    """Closed form: for u_S = R(q)^T u_P the solver returns q on one of its two branches (both
    branches reproduce u_S exactly).  Singular samples are left out (the angle is ill-determined
    there); elsewhere 1e-9 rad is 1e5 roundoffs, room for sin(10 deg) conditioning."""
    rng = np.random.default_rng(1)
    q, hold = _poses(joint, rng, 400)
    R = joint_rotation(joint, q)
    uP = rng.normal(size=(len(q), 3))
    uS = np.einsum("nji,nj->ni", R, uP) * rng.uniform(0.5, 2.0, (len(q), 1))   # any length
    got, flags, cands = solve_joint(joint, uP, uS, None, hold=hold)
    ok = (flags & Flag.SINGULAR) == 0
    assert ok.mean() > 0.5, "the draw should be mostly away from singular poses"
    for b in range(2):   # every candidate turns u_P into the direction of u_S
        Rb = joint_rotation(joint, cands[:, b])
        back = np.einsum("nji,nj->ni", Rb, uP)
        cos = np.einsum("ni,ni->n", back, uS) / np.linalg.norm(back, axis=1) / np.linalg.norm(uS, axis=1)
        np.testing.assert_allclose(cos[ok], 1.0, atol=1e-12)     # 1 - cos ~ err^2 / 2: err ~ 1e-6 rad at most
    dist = np.minimum(np.abs(wrap_pi(cands[:, 0] - q)).max(axis=1), np.abs(wrap_pi(cands[:, 1] - q)).max(axis=1))
    assert np.all(dist[ok] < 1e-9), (label, dist[ok].max())
    if joint.ndof == 1:     # one DOF has one solution
        np.testing.assert_allclose(wrap_pi(got[ok] - q[ok]), 0.0, atol=1e-9)


def test_zx_root_is_the_corrected_seed_formula():
    """Seed eq. 10-11 (corrected, docs/conventions.md): for the 'zx' root with u_P = up,
    beta = atan2(-f_z, f_y) and alpha = atan2(f_x, f_y cos(beta) - f_z sin(beta)), '+' branch."""
    j = am.load_model("link2dof").joints[0]
    assert j.axes == "zx"
    rng = np.random.default_rng(2)
    f = rng.normal(size=(300, 3))
    f[:, 1] = np.abs(f[:, 1]) + 0.5                               # upright-ish: the '+' branch inside the limits
    q, flags, cands = solve_joint(j, np.tile(UP, (300, 1)), f, None)
    beta = np.arctan2(-f[:, 2], f[:, 1])
    alpha = np.arctan2(f[:, 0], f[:, 1] * np.cos(beta) - f[:, 2] * np.sin(beta))
    np.testing.assert_allclose(cands[:, 0, 0], alpha, atol=1e-12)   # a handful of roundoffs on O(1) angles
    np.testing.assert_allclose(cands[:, 0, 1], beta, atol=1e-12)


@pytest.mark.parametrize("shape", [(1, 1), (5, 2), (7, 3), (300, 3)])
def test_wrap_into_limits_is_the_best_shift_by_two_pi(shape):
    """Against its definition, angle by angle: among q - 2 pi, q, q + 2 pi the one inside the limits
    (the nearest to them if none is), ties to the smaller shift; with prev, the nearest to prev among
    those inside.  The result differs from q by an exact multiple of 2 pi (to 1e-12 rad)."""
    rng = np.random.default_rng(3)
    n, d = shape
    lo = rng.uniform(-4.0, 0.0, d)
    hi = lo + rng.uniform(0.5, 6.0, d)
    lim = np.column_stack([lo, hi])
    q = rng.uniform(-10, 10, shape)
    prev = rng.uniform(-4, 4, shape)
    for p in (None, prev):
        out = wrap_into_limits(q, lim, None if p is None else p)
        k = (out - q) / (2 * np.pi)
        np.testing.assert_allclose(k, np.round(k), atol=1e-12)
        for i in range(n):
            for c in range(d):
                cands = [q[i, c] + s for s in (-2 * np.pi, 0.0, 2 * np.pi)]
                outside = [max(lo[c] - x, 0.0) + max(x - hi[c], 0.0) for x in cands]
                if p is None:
                    score = [1e3 * o + 1e-6 * abs(x - q[i, c]) for o, x in zip(outside, cands)]
                else:
                    score = [1e3 * o + abs(x - p[i, c]) for o, x in zip(outside, cands)]
                want = cands[int(np.argmin(score))]
                assert abs(out[i, c] - want) < 1e-12, (i, c, out[i, c], want)


def test_wrap_pi_closed_form():
    x = np.linspace(-50, 50, 10001)
    w = wrap_pi(x)
    assert np.all((w >= -np.pi) & (w < np.pi))
    k = (x - w) / (2 * np.pi)
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)   # 50 rad: ~1e-14 absolute roundoff
    assert np.isnan(wrap_pi(np.array([np.nan]))).all()


@pytest.mark.parametrize("label, joint", JOINTS, ids=[j[0] for j in JOINTS])
def test_angle_jacobian_is_the_derivative_of_the_solver(label, joint):
    """Central finite differences of solve_joint (step h = 1e-6 on unit-scale vectors: truncation
    error ~h^2 |q'''| ~ 1e-12, roundoff ~1e-16/h = 1e-10) agree with the analytic J_P and J_S to
    1e-6 absolute plus 1e-6 relative, on samples away from singular poses (there the Jacobian is
    regularised on purpose)."""
    rng = np.random.default_rng(4)
    q, hold = _poses(joint, rng, 60)
    R = joint_rotation(joint, q)
    uP = rng.normal(size=(len(q), 3))
    uS = np.einsum("nji,nj->ni", R, uP)
    q0, flags, _ = solve_joint(joint, uP, uS, None, hold=hold)
    ok = (flags & (Flag.SINGULAR | Flag.AMBIGUOUS | Flag.OUT_OF_LIMITS)) == 0
    JP, JS = angle_jacobian(joint, uP, uS, q0, hold)
    h = 1e-6
    for which, J in (("P", JP), ("S", JS)):
        fd = np.empty_like(J)
        for c in range(3):
            e = np.zeros(3)
            e[c] = h
            if which == "P":
                qp = solve_joint(joint, uP + e, uS, q0[0], hold=hold)[2]
                qm = solve_joint(joint, uP - e, uS, q0[0], hold=hold)[2]
            else:
                qp = solve_joint(joint, uP, uS + e, q0[0], hold=hold)[2]
                qm = solve_joint(joint, uP, uS - e, q0[0], hold=hold)[2]
            # the same branch as q0: the candidate nearer to it
            pick = lambda cands: cands[np.arange(len(q0)), np.argmin(np.abs(wrap_pi(cands - q0[:, None])).sum(2), 1)]  # noqa: E731
            fd[:, :, c] = wrap_pi(pick(qp) - pick(qm)) / (2 * h)
        np.testing.assert_allclose(J[ok], fd[ok], atol=1e-6, rtol=1e-6, err_msg=f"{label} J_{which}")
    if joint.ndof < 3:   # the gains are the row norms of the Jacobians away from singularities
        gP, gS = angle_gain2(joint, uP, uS, q0, hold)
        np.testing.assert_allclose(gP[ok], (JP ** 2).sum(-1)[ok], rtol=1e-9)
        np.testing.assert_allclose(gS[ok], (JS ** 2).sum(-1)[ok], rtol=1e-9)


@pytest.mark.parametrize("label, joint", JOINTS, ids=[j[0] for j in JOINTS])
def test_reference_jacobian_closed_form_and_finite_differences(label, joint):
    """u_seg = R(q)^T u_P and M_P = R(q)^T (closed forms, 1e-12); M_q against central differences of
    R(q)^T u_P (h = 1e-6: truncation ~1e-12, roundoff ~1e-10; tolerance 1e-7)."""
    rng = np.random.default_rng(5)
    q, _ = _poses(joint, rng, 50)
    uP = rng.normal(size=(len(q), 3))
    u_seg, M_P, M_q = reference_jacobian(joint, uP, q)
    R = joint_rotation(joint, q)
    np.testing.assert_allclose(u_seg, np.einsum("nji,nj->ni", R, uP), atol=1e-12)
    np.testing.assert_allclose(M_P, np.swapaxes(R, 1, 2), atol=1e-12)
    h = 1e-6
    for k in range(joint.ndof):
        dq = np.zeros(joint.ndof)
        dq[k] = h
        up = np.einsum("nji,nj->ni", joint_rotation(joint, q + dq), uP)
        um = np.einsum("nji,nj->ni", joint_rotation(joint, q - dq), uP)
        np.testing.assert_allclose(M_q[:, :, k], (up - um) / (2 * h), atol=1e-7)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_inv_small_is_the_inverse(d):
    """A A^-1 = I to 1e-12 for matrices with condition number below ~100 (error ~cond * 1e-16)."""
    rng = np.random.default_rng(6)
    B = rng.normal(size=(500, d, d))
    A = B @ np.swapaxes(B, 1, 2) + 0.5 * np.eye(d)
    cond = np.linalg.cond(A)
    keep = cond < 100
    np.testing.assert_allclose((A @ inv_small(A))[keep], np.broadcast_to(np.eye(d), A[keep].shape), atol=1e-12)


def test_rotation_helpers_against_their_definitions():
    """rotate_units: R_k f_k unit by unit; segment_noise_cov: R_k Q_k R_k^T; propagate_cov: J Q J^T,
    all against plain per-row matrix products (roundoff: 1e-14 on O(1) entries)."""
    rng = np.random.default_rng(7)
    R = Rotation.random(4, random_state=7).as_matrix()
    f = rng.normal(size=(30, 4, 3))
    out = rotate_units(R, f)
    for n in range(30):
        for k in range(4):
            np.testing.assert_allclose(out[n, k], R[k] @ f[n, k], atol=1e-14)
    Q = rng.normal(size=(4, 3, 3))
    Q = Q @ np.swapaxes(Q, 1, 2)
    C = segment_noise_cov(R, Q)
    for k in range(4):
        np.testing.assert_allclose(C[k], R[k] @ Q[k] @ R[k].T, atol=1e-14)
    J = rng.normal(size=(30, 2, 3))
    V = propagate_cov(J, Q[0])
    for n in range(30):
        np.testing.assert_allclose(V[n], J[n] @ Q[0] @ J[n].T, atol=1e-13)


def test_fuse_readings_closed_form():
    """Two units with isotropic noise s1^2 I and s2^2 I: the fused reading is
    (v1/s1^2 + v2/s2^2) / (1/s1^2 + 1/s2^2) with covariance I / (1/s1^2 + 1/s2^2); a unit marked invalid
    drops out (the other's reading and covariance); none valid: zeros."""
    rng = np.random.default_rng(8)
    v = rng.normal(size=(40, 2, 3))
    s1, s2 = 0.004, 0.009
    Q = np.stack([s1 ** 2 * np.eye(3), s2 ** 2 * np.eye(3)])
    valid = np.ones((40, 2), bool)
    valid[5, 1] = False
    valid[6, 0] = False
    valid[7] = False
    fv, fQ, count = fuse_readings(v, Q, valid)
    w1, w2 = 1 / s1 ** 2, 1 / s2 ** 2
    both = valid.all(axis=1)
    np.testing.assert_allclose(fv[both], (w1 * v[both, 0] + w2 * v[both, 1]) / (w1 + w2), atol=1e-14)
    np.testing.assert_allclose(fQ[both], np.broadcast_to(np.eye(3) / (w1 + w2), fQ[both].shape), rtol=1e-12)
    np.testing.assert_allclose(fv[5], v[5, 0], atol=1e-15)
    np.testing.assert_allclose(fQ[5], Q[0], rtol=1e-12)
    np.testing.assert_allclose(fv[6], v[6, 1], atol=1e-15)
    assert count[7] == 0 and not fv[7].any() and not fQ[7].any()
    np.testing.assert_array_equal(count, valid.sum(axis=1))


def test_fuse_information_closed_form():
    """The seed's eq. 18-19 for scalar estimates: x = (x1/v1 + x2/v2) / (1/v1 + 1/v2), V = 1/(1/v1 + 1/v2)."""
    rng = np.random.default_rng(9)
    x = rng.normal(size=(20, 2, 1))
    V = rng.uniform(0.1, 2.0, size=(20, 2, 1, 1))
    xf, Vf, W = fuse_information(x, V, np.ones((20, 2), bool))
    w = 1 / V[:, :, 0, 0]
    np.testing.assert_allclose(xf[:, 0], (w * x[:, :, 0]).sum(1) / w.sum(1), rtol=1e-10)   # 1e-12 regulariser
    np.testing.assert_allclose(Vf[:, 0, 0], 1 / w.sum(1), rtol=1e-10)
    np.testing.assert_allclose(W.sum(axis=1)[:, 0, 0], 1.0, rtol=1e-10)


@pytest.mark.parametrize("mode", ["measurement", "information"])
@pytest.mark.parametrize("pose_deg", [(20.0, 10.0), (-35.0, 50.0)])
def test_fuse_segment_covariance_by_monte_carlo(mode, pose_deg):
    """A static 'zx' root with three units of known, unequal noise: over M = 20 000 noisy samples the
    mean angle is the true pose and the scatter of the angles is the covariance fuse_segment reports.
    The relative standard error of a sample variance is sqrt(2/M) = 1.0 %; first-order propagation adds
    a bias of order (noise / 1 g)^2 ~ 1e-4.  Tolerance 5 % (5 standard errors) on each variance, and 5
    standard errors of the mean on the angles."""
    j = am.load_model("link2dof").joints[0]
    rng = np.random.default_rng(10)
    M = 20_000
    q_true = np.radians(np.array([pose_deg]))
    R = joint_rotation(j, q_true)[0]
    u_true = R.T @ UP
    sds = np.array([[0.004, 0.006, 0.005], [0.010, 0.008, 0.012], [0.007, 0.007, 0.007]])   # g, per axis
    Q = np.stack([np.diag(s ** 2) for s in sds])
    v = u_true + rng.normal(size=(M, 3, 3)) * sds
    res = fuse_segment(j, np.tile(UP, (M, 1)), v, Q, np.ones((M, 3), bool), mode=mode, need_reference=False)
    assert not (res.flags & Flag.SINGULAR).any()
    emp = np.cov(res.q_rad.T)
    rep = res.cov_rad2.mean(axis=0)
    np.testing.assert_allclose(np.diag(emp), np.diag(rep), rtol=0.05)
    corr_emp = emp[0, 1] / np.sqrt(emp[0, 0] * emp[1, 1])
    corr_rep = rep[0, 1] / np.sqrt(rep[0, 0] * rep[1, 1])
    assert abs(corr_emp - corr_rep) < 5 / np.sqrt(M) + 0.01     # se of a correlation ~ 1/sqrt(M)
    se = np.sqrt(np.diag(emp) / M)
    assert np.all(np.abs(res.q_rad.mean(axis=0) - q_true[0]) < 5 * se + 1e-5), (res.q_rad.mean(0), q_true)


def test_fuse_segment_carries_the_parent_uncertainty():
    """The parent's covariance enters through J_P: with an exact segment reading (tiny unit noise) the
    angles' covariance is J_P C_uP J_P^T; by Monte Carlo over parent vectors (M = 20 000, 5 %)."""
    j = am.load_model("link2dof").joints[0]
    rng = np.random.default_rng(11)
    M = 20_000
    q_true = np.radians(np.array([[15.0, -25.0]]))
    R = joint_rotation(j, q_true)[0]
    u_seg = R.T @ UP
    C = np.diag([0.01, 0.002, 0.008]) ** 2
    uP = UP + rng.multivariate_normal(np.zeros(3), C, size=M)
    v = np.tile(u_seg, (M, 1, 1))
    Q = np.stack([np.eye(3) * 1e-14])
    res = fuse_segment(j, uP, v, Q, np.ones((M, 1), bool), cov_u_parent=np.tile(C, (M, 1, 1)), need_reference=False)
    emp = np.cov(res.q_rad.T)
    np.testing.assert_allclose(np.diag(emp), np.diag(res.cov_rad2.mean(axis=0)), rtol=0.05)


def test_invalid_units_get_no_weight_and_no_data_holds():
    """A unit marked invalid changes nothing (its reading may be anything, even NaN); a sample with
    no valid unit holds the previous angles and is flagged NO_DATA with the capped variance."""
    j = am.load_model("link2dof").joints[0]
    rng = np.random.default_rng(12)
    n = 50
    v = np.array([0.3, 0.9, -0.2]) + rng.normal(scale=0.005, size=(n, 2, 3))
    Q = np.stack([np.eye(3) * 25e-6] * 2)
    valid = np.ones((n, 2), bool)
    valid[10:20, 1] = False
    v_bad = v.copy()
    v_bad[10:20, 1] = np.nan
    a = fuse_segment(j, np.tile(UP, (n, 1)), v_bad, Q, valid, need_reference=False)
    b = fuse_segment(j, np.tile(UP, (10, 1)), v[10:20, :1], Q[:1], np.ones((10, 1), bool), need_reference=False)
    np.testing.assert_allclose(a.q_rad[10:20], b.q_rad, atol=1e-12)
    assert np.all(a.flags[10:20] & Flag.UNIT_EXCLUDED)
    valid[30] = False
    c = fuse_segment(j, np.tile(UP, (n, 1)), v, Q, valid, need_reference=False)
    np.testing.assert_array_equal(c.q_rad[30], c.q_rad[29])
    assert c.flags[30] & Flag.NO_DATA
    np.testing.assert_allclose(np.diag(c.cov_rad2[30]), np.pi ** 2 / 3)


def test_gravity_method_on_a_chain_of_framed_joints():
    """A static pose of two 2-DOF joints about vector axes with frame rotations, read by ideal units:
    the gravity method returns the pose exactly (to 1e-9 rad).  The child's reference vector comes
    from reference_jacobian; with C^T F in place of F^T C there (before this test) the child was off
    by 10.5 and 11.9 deg."""
    from accmocap.simulate.motions import PiecewiseStaticMotion
    R = [Rotation.random(random_state=s).as_matrix() for s in (1, 2, 3, 5)]
    lim = [[-90, 90], [-90, 90]]
    m = BodyModel.build("framed_chain", [
        {"name": "j0", "parent": "world", "segment": "s0", "origin": [0, 0, 0], "limits": lim,
         "axes": [R[0][:, 0].tolist(), R[0][:, 1].tolist()], "frame_rotation": R[1].tolist()},
        {"name": "j1", "parent": "s0", "segment": "s1", "origin": [0, -0.3, 0], "limits": lim,
         "axes": [R[2][:, 0].tolist(), R[2][:, 1].tolist()], "frame_rotation": R[3].tolist()}],
        [{"name": "u0", "segment": "s0", "position": [0.05, -0.1, 0]},
         {"name": "u1", "segment": "s1", "position": [0.05, -0.1, 0]}])
    q = np.radians([[20.0, 15.0, -30.0, 25.0]])
    sim = am.simulate(m, PiecewiseStaticMotion(q, hold_s=0.2), errors=am.IDEAL, rate_hz=50)
    got = am.capture(m, sim.recording, method="gravity").angles.q_rad
    np.testing.assert_allclose(wrap_pi(got - q), 0.0, atol=1e-9)
