"""Analytic Jacobians of the joint-angle functions against finite differences of solve_joint."""

import numpy as np
import pytest

from accmocap.angles.jacobian import angle_gain2, angle_jacobian, propagate_cov, reference_jacobian
from accmocap.angles.solve import FLAG_SINGULAR, solve_joint
from accmocap.kinematics.forward import joint_rotation
from accmocap.kinematics.rotations import AXIS_INDEX
from accmocap.model.body import BodyModel


def _joint(axes):
    return BodyModel.build("t", [dict(name="j", parent="world", segment="s", origin=[0, 0, 0], axes=axes)], []).joints[0]


def _fd(joint, uP, uS, q, hold, h=1e-6):
    """Central differences of solve_joint, following the candidate nearest q (independent of the code)."""
    n = len(uP)
    out = []
    for which in (0, 1):
        J = np.zeros((n, joint.ndof, 3))
        for c in range(3):
            d = np.zeros(3)
            d[c] = h
            vals = []
            for s in (1, -1):
                a = uP + s * d if which == 0 else uP
                b = uS + s * d if which == 1 else uS
                _, _, cands = solve_joint(joint, a, b, None, hold=hold)
                dist = np.abs((cands - q[:, None] + np.pi) % (2 * np.pi) - np.pi).sum(axis=2)
                vals.append(cands[np.arange(n), np.argmin(dist, axis=1)])
            J[:, :, c] = ((vals[0] - vals[1] + np.pi) % (2 * np.pi) - np.pi) / (2 * h)
        out.append(J)
    return out


def _consistent_pairs(joint, hold, n, rng, noise=0.03):
    """u_P random, u_S = R(q)^T u_P (scaled, a little noise) for random q: feasible, generic."""
    uP = rng.normal(size=(n, 3))
    q = rng.uniform(-2.5, 2.5, (n, joint.ndof))
    if hold is not None:
        q[:, hold] = 0.0
    uS = np.einsum("nji,nj->ni", joint_rotation(joint, q), uP) * rng.uniform(0.5, 2.0, (n, 1))
    return uP, uS + rng.normal(size=(n, 3)) * noise


CASES = [("z", None), ("x", None), ("y", None), ("zx", None), ("xz", None), ("yx", None), ("zy", None),
         ("zxy", 0), ("zxy", 2), ("xzx", 0), ("xzx", 2), ("zyx", 2), ("yzy", 0)]


@pytest.mark.parametrize("axes,hold", CASES)
def test_analytic_jacobian_matches_finite_differences_on_both_branches(axes, hold, rng):
    j = _joint(axes)
    uP, uS = _consistent_pairs(j, hold, 300, rng)
    _, flags, cands = solve_joint(j, uP, uS, None, hold=hold)
    # keep generic samples: not singular, not at the fold of a 2-DOF solution
    ok = (flags & FLAG_SINGULAR) == 0
    if j.ndof >= 2:
        sub = axes[1:] if (j.ndof == 3 and hold == 0) else axes[:2]
        a1, a2 = np.eye(3)[AXIS_INDEX[sub[0]]], np.eye(3)[AXIS_INDEX[sub[1]]]
        P = uP / np.linalg.norm(uP, axis=1, keepdims=True)
        S = uS / np.linalg.norm(uS, axis=1, keepdims=True)
        ok &= 1 - (P @ a1) ** 2 - (S @ a2) ** 2 > 0.05
    assert ok.sum() > 150
    for b in range(2):
        q = cands[:, b]
        JP, JS = angle_jacobian(j, uP, uS, q, hold)
        FP, FS = _fd(j, uP, uS, q, hold)
        scale = 1 + np.abs(FP[ok]).max()
        np.testing.assert_allclose(JP[ok], FP[ok], atol=2e-6 * scale)
        np.testing.assert_allclose(JS[ok], FS[ok], atol=2e-6 * (1 + np.abs(FS[ok]).max()))
        # a change of length changes no angle
        np.testing.assert_allclose(np.einsum("nki,ni->nk", JS, uS)[ok], 0, atol=1e-9 * np.abs(JS[ok]).max())
        np.testing.assert_allclose(np.einsum("nki,ni->nk", JP, uP)[ok], 0, atol=1e-9 * np.abs(JP[ok]).max())
        # the row norms given by angle_gain2 are those of the Jacobian
        gP2, gS2 = angle_gain2(j, uP, uS, q, hold)
        np.testing.assert_allclose(gS2[ok], (JS[ok] ** 2).sum(axis=2), rtol=1e-6)
        np.testing.assert_allclose(gP2[ok], (JP[ok] ** 2).sum(axis=2), rtol=1e-6)
        if hold is not None:
            assert np.all(JP[:, hold] == 0) and np.all(JS[:, hold] == 0)


def test_seed_table1_jacobian_closed_form():
    """Root zx joint, u_P = up: d alpha / d f_x = 1/cos(alpha) at beta = 0 (seed eq. 10-11, by hand)."""
    j = _joint("zx")
    alpha = np.radians([0.0, 20.0, 50.0, 80.0])
    f = np.column_stack([np.sin(alpha), np.cos(alpha), np.zeros(4)])
    q = np.column_stack([alpha, np.zeros(4)])
    JP, JS = angle_jacobian(j, np.tile([0, 1.0, 0], (4, 1)), f, q)
    np.testing.assert_allclose(JS[:, 0, 0], np.cos(alpha), atol=1e-9)       # d alpha/d fx = cos(a) (|f| = 1)
    np.testing.assert_allclose(JS[:, 0, 1], -np.sin(alpha), atol=1e-9)      # d alpha/d fy
    np.testing.assert_allclose(JS[:, 1, 2], -1 / np.cos(alpha), rtol=1e-6)  # d beta/d fz = -1/cos(a)
    np.testing.assert_allclose(JS[:, 1, :2], 0, atol=1e-9)


def test_jacobian_finite_at_singularity():
    j = _joint("zx")
    f = np.array([[1.0, 0.0, 0.0], [1.0, 1e-12, 0.0]])      # alpha = 90 deg exactly: beta undefined
    q, _, _ = solve_joint(j, np.tile([0, 1.0, 0], (2, 1)), f, None)
    JP, JS = angle_jacobian(j, np.tile([0, 1.0, 0], (2, 1)), f, q)
    assert np.isfinite(JP).all() and np.isfinite(JS).all()
    # the projected Jacobian can vanish exactly at the singular point; the gain bound does not
    _, gS2 = angle_gain2(j, np.tile([0, 1.0, 0], (2, 1)), f, q)
    assert np.isfinite(gS2).all() and gS2[:, 1].min() > 1e10    # beta: no information at all
    assert 0.5 < gS2[0, 0] < 2.0                                # alpha stays determined


@pytest.mark.parametrize("axes", ["z", "zx", "xzy"])
def test_reference_jacobian_matches_finite_differences(axes, rng):
    j = _joint(axes)
    uP = rng.normal(size=(50, 3))
    q = rng.uniform(-2, 2, (50, j.ndof))
    u, M_P, M_q = reference_jacobian(j, uP, q)
    np.testing.assert_allclose(u, np.einsum("nji,nj->ni", joint_rotation(j, q), uP), atol=1e-12)
    h = 1e-6
    for k in range(j.ndof):
        dq = np.zeros(j.ndof)
        dq[k] = h
        up_, _, _ = reference_jacobian(j, uP, q + dq)
        dn_, _, _ = reference_jacobian(j, uP, q - dq)
        np.testing.assert_allclose(M_q[:, :, k], (up_ - dn_) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", M_P, uP), u, atol=1e-12)


def test_propagate_cov_against_monte_carlo(rng):
    """V = J Q J^T predicts the scatter of the solved angles under small reading noise."""
    j = _joint("zx")
    alpha, beta = np.radians(30.0), np.radians(-40.0)
    f0 = np.array([np.sin(alpha), np.cos(alpha) * np.cos(beta), -np.cos(alpha) * np.sin(beta)])
    L = np.array([[3e-3, 0, 0], [1e-3, 2e-3, 0], [-1e-3, 5e-4, 4e-3]])
    Q = L @ L.T
    n = 100_000
    f = f0 + rng.standard_normal((n, 3)) @ L.T
    up = np.tile([0, 1.0, 0], (n, 1))
    q, _, _ = solve_joint(j, up, f, None)
    _, JS = angle_jacobian(j, up[:1], f0[None], np.array([[alpha, beta]]))
    V = propagate_cov(JS, Q)[0]
    C = np.cov(q.T)
    np.testing.assert_allclose(C, V, rtol=0.02, atol=0.02 * np.sqrt(V[0, 0] * V[1, 1]))
