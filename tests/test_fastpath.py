"""The optimised closed-form kernels give the numbers of the previous (general) code.

``tests/_reference_kernels.py`` holds frozen copies of the kernels as they were before the speed work;
every optimised kernel is compared with its copy on random and degenerate inputs (exactly where the
arithmetic is the same, to 1e-12 where only the order of a sum changed), and the all-units-valid fast
path of the fusion is compared with the general per-pattern path.
"""

from __future__ import annotations

import numpy as np
import pytest

import _reference_kernels as ref
import accmocap as am
from accmocap.angles import jacobian as jac
from accmocap.angles import solve
from accmocap.methods.gravity import rotate_units
from accmocap.capture import CapturePipeline
from accmocap.fuse import fusion
from accmocap.kinematics.rotations import rotation_from_rpy_deg
from accmocap.separate.method import _quad

PRESETS = ("arm", "fullbody", "link2dof", "pendulum")


def _joints():
    for name in PRESETS:
        for j in am.load_model(name).joints:
            for hold in ((None,) if j.ndof < 3 else (0, 2)):
                yield name, j, hold


def _vectors(rng, n):
    """Random reference vectors plus the degenerate ones: along each axis, zero components, NaN."""
    uP = rng.normal(size=(n, 3))
    uS = rng.normal(size=(n, 3))
    uP[:40] = [0.0, 1.0, 0.0]
    uS[40:50] = [0.0, 1.0, 0.0]
    uS[50:60] = [1.0, 0.0, 0.0]
    uS[60:70] = [0.0, 0.0, -1.0]
    uP[70:80] = [0.0, 0.0, 1.0]
    uS[80:90] = [0.0, -0.0, 1.0]
    return uP, uS


def test_wrap_into_limits_equals_reference():
    rng = np.random.default_rng(0)
    lim = np.array([[-1.0, 3.0], [-np.pi, np.pi], [-np.inf, np.inf]])
    q = rng.uniform(-10, 10, (5000, 3))
    q[::97] = np.nan
    q[5] = [-1.0, np.pi, 0.0]                       # on the limits
    for qq in (q, q[:3]):                           # the selecting path and the direct one
        for prev in (None, rng.uniform(-4, 4, qq.shape), np.array([0.1, 0.2, 0.3])):
            np.testing.assert_array_equal(solve.wrap_into_limits(qq, lim, prev), ref.wrap_into_limits(qq, lim, prev))


@pytest.mark.parametrize("name,joint,hold", list(_joints()), ids=lambda x: getattr(x, "name", str(x)))
def test_solve_and_jacobian_equal_reference(name, joint, hold):
    rng = np.random.default_rng(1)
    uP, uS = _vectors(rng, 3000)
    uS[90:95] = np.nan
    for prev in (None, rng.uniform(-1, 1, joint.ndof)):
        new = solve.solve_joint(joint, uP, uS, prev, hold=hold)
        old = ref.solve_joint(joint, uP, uS, prev, hold=hold)
        for a, b in zip(new, old):
            assert a.dtype == b.dtype
            np.testing.assert_array_equal(a, b)
    q = new[0]
    for a, b in zip(jac.angle_jacobian(joint, uP, uS, q, hold), ref.angle_jacobian(joint, uP, uS, q, hold)):
        np.testing.assert_array_equal(a, b)
    gains = jac.angle_gain2(joint, uP, uS, q, hold)
    for a, b in zip(gains, ref.angle_gain2(joint, uP, uS, q, hold)):
        np.testing.assert_array_equal(a, b)
    # parent=False: no parent part, the segment part unchanged
    JP, JS = jac.angle_jacobian(joint, uP, uS, q, hold, parent=False)
    assert JP is None
    np.testing.assert_array_equal(JS, ref.angle_jacobian(joint, uP, uS, q, hold)[1])
    gP, gS = jac.angle_gain2(joint, uP, uS, q, hold, parent=False)
    assert gP is None
    np.testing.assert_array_equal(gS, gains[1])


@pytest.mark.parametrize("name", PRESETS)
def test_reference_jacobian_equals_reference(name):
    rng = np.random.default_rng(6)
    for j in am.load_model(name).joints:
        for n in (1, 300):
            uP = rng.normal(size=(n, 3))
            q = rng.uniform(-3, 3, (n, j.ndof))
            for a, b in zip(jac.reference_jacobian(j, uP, q), ref.reference_jacobian(j, uP, q)):
                assert a.shape == b.shape
                np.testing.assert_array_equal(a, b)
            u, M_P, M_q = jac.reference_jacobian(j, uP, q, parent=False)
            assert M_P is None
            np.testing.assert_array_equal(u, ref.reference_jacobian(j, uP, q)[0])
            np.testing.assert_array_equal(M_q, ref.reference_jacobian(j, uP, q)[2])


def _fusion_case(rng, k, n=2000, rotated=True):
    R = np.stack([rotation_from_rpy_deg(rng.uniform(-40, 40, 3)) if rotated else np.eye(3) for _ in range(k)])
    Q_unit = np.stack([np.diag(rng.uniform(2e-3, 6e-3, 3) ** 2) for _ in range(k)])
    Q_seg = fusion.segment_noise_cov(R, Q_unit)
    a, b = rng.uniform(-1.5, 1.5, n), rng.uniform(-2.5, 2.5, n)
    f0 = np.column_stack([np.sin(a), np.cos(a) * np.cos(b), -np.cos(a) * np.sin(b)])
    v = f0[:, None, :] + rng.normal(scale=5e-3, size=(n, k, 3))
    return v, Q_seg


@pytest.mark.parametrize("mode", fusion.MODES)
@pytest.mark.parametrize("k", [1, 2, 4])
def test_fuse_segment_equals_reference(mode, k):
    rng = np.random.default_rng(2)
    model = am.load_model("link2dof")
    j = model.joints[0]
    v, Q = _fusion_case(rng, k)
    n = len(v)
    up = np.tile([0.0, 1.0, 0.0], (n, 1))
    C = np.broadcast_to(np.diag([1e-4, 0.0, 2e-4]), (n, 3, 3)).copy()
    all_valid = np.ones((n, k), bool)
    some = all_valid.copy()
    some[rng.random((n, k)) < 0.2] = False
    some[100:110] = False
    for valid in (all_valid, some):
        for cov in (None, C):
            new = fusion.fuse_segment(j, up, v, Q, valid, None, cov_u_parent=cov, mode=mode)
            old = ref.fuse_segment(j, up, v, Q, valid, None, cov_u_parent=cov, mode=mode)
            for field in ("q_rad", "cov_rad2", "norm_g", "u_seg", "cov_u_seg"):
                np.testing.assert_allclose(getattr(new, field), getattr(old, field), rtol=0, atol=1e-12,
                                           err_msg=field)
            np.testing.assert_array_equal(new.flags, old.flags)
            np.testing.assert_array_equal(new.n_units, old.n_units)


def test_all_valid_fast_path_equals_pattern_path():
    """The constant-weight path (every unit valid) and the per-pattern path give identical numbers for the
    same samples, so a chunk without gaps equals the same samples inside a recording with gaps."""
    rng = np.random.default_rng(3)
    j = am.load_model("link2dof").joints[0]
    v, Q = _fusion_case(rng, 3)
    n = len(v)
    up = np.tile([0.0, 1.0, 0.0], (n, 1))
    valid = np.ones((n, 3), bool)
    fast = fusion.fuse_segment(j, up, v, Q, valid)
    valid[-1, 1] = False                 # one gap: every sample now goes through the pattern loop
    slow = fusion.fuse_segment(j, up, v, Q, valid)
    for field in ("q_rad", "cov_rad2", "norm_g", "u_seg", "cov_u_seg"):
        np.testing.assert_array_equal(getattr(fast, field)[:-1], getattr(slow, field)[:-1], err_msg=field)
    np.testing.assert_array_equal(fast.flags[:-1], slow.flags[:-1])
    small = fusion.fuse_segment(j, up[:5], v[:5], Q, np.ones((5, 3), bool))     # few samples: other sums
    for field in ("q_rad", "cov_rad2", "norm_g", "u_seg", "cov_u_seg"):
        np.testing.assert_array_equal(getattr(small, field), getattr(fast, field)[:5], err_msg=field)


def test_sandwich_equals_reference():
    rng = np.random.default_rng(7)
    for a in (1, 2, 3):
        for b in (1, 2, 3):
            for n in (1, 32, 33, 200):                 # both ways of summing
                J = rng.normal(size=(n, a, b))
                for Q in (rng.normal(size=(b, b)), rng.normal(size=(n, b, b))):
                    np.testing.assert_array_equal(fusion._sandwich(J, Q), ref._sandwich(J, Q))


def test_rotate_units_and_quad_match_einsum():
    rng = np.random.default_rng(4)
    R = np.stack([rotation_from_rpy_deg(rng.uniform(-90, 90, 3)) for _ in range(5)])
    f = rng.normal(size=(300, 5, 3))
    np.testing.assert_allclose(rotate_units(R, f), np.einsum("kij,nkj->nki", R, f), rtol=0, atol=1e-15)
    eye = np.broadcast_to(np.eye(3), (5, 3, 3))
    np.testing.assert_array_equal(rotate_units(eye, f), f)
    J = rng.normal(size=(300, 2, 3))
    C = rng.normal(size=(300, 3, 3))
    C = C @ np.swapaxes(C, 1, 2)
    np.testing.assert_allclose(_quad(J, C[0]), np.einsum("nai,ij,naj->na", J, C[0], J), rtol=1e-14)
    np.testing.assert_allclose(_quad(J, C), np.einsum("nai,nij,naj->na", J, C, J), rtol=1e-14)


def _status_reference(range_g, f, bad):
    """The unit status as first written: NaN -> missing, |axis| >= 0.999 range -> saturated, bad -> flagged."""
    status = np.where(np.isnan(f).any(axis=2), 2, 0)
    status |= np.where((np.abs(f) >= range_g[None, :, None] * 0.999).any(axis=2), 1, 0)
    with np.errstate(invalid="ignore", over="ignore"):
        norm = np.sqrt(np.sum(f * f, axis=2))
    status |= np.where(np.isfinite(f).all(axis=2) & (norm <= 20.0), 0, 8) * (status & 2 == 0)
    if bad is not None:
        status |= np.where(bad, 4, 0)
    return status.astype(np.int64)


@pytest.mark.parametrize("range_g", [None, 2.0, {"ua_near": 1.5}])
def test_unit_status_equals_reference(range_g):
    m = am.load_model("arm")
    pipe = CapturePipeline(m, method="gravity", range_g=range_g)
    rng = np.random.default_rng(5)
    f = rng.normal(scale=1.2, size=(400, len(m.units), 3))
    f[3, 0, 1] = np.nan
    f[4, 1] = [np.inf, -np.inf, 0.0]        # the axis sum is NaN, but nothing is missing
    f[5, 2] = [np.nan, 5.0, 0.0]            # missing and saturated
    f[6, 3, 2] = -np.inf
    bad = rng.random((400, len(m.units))) < 0.1
    for b in (None, bad):
        got = pipe.unit_status(f, b)
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, _status_reference(pipe.range_g, f, b))
