"""Newton-Euler sensor model against an independent computation: finite differences of each unit's
world position (from forward kinematics) and of its rotation."""

import numpy as np
import pytest

from accmocap import G0_MPS2, BodyModel, sensor_model, unit_world_poses
from accmocap.kinematics.rotations import axis_rotation


def random_model(rng, n_joints=5):
    joints, units = [], []
    for i in range(n_joints):
        parent = "world" if i == 0 else f"s{rng.integers(0, i)}"  # random tree: branches
        nd = int(rng.integers(1, 4))
        axes = "".join(rng.choice(list("xyz"), 1)[0] for _ in range(1))
        while len(axes) < nd:
            a = rng.choice([c for c in "xyz" if c != axes[-1]])
            axes += a
        joints.append({"name": f"j{i}", "parent": parent, "segment": f"s{i}",
                       "origin": rng.uniform(-0.3, 0.3, 3).tolist(), "axes": axes})
        for k in range(2):
            R = axis_rotation("z", rng.uniform(-3, 3)) @ axis_rotation("x", rng.uniform(-3, 3)) @ axis_rotation("y", rng.uniform(-3, 3))
            units.append({"name": f"u{i}_{k}", "segment": f"s{i}", "position": rng.uniform(-0.3, 0.3, 3).tolist(),
                          "rotation": R.tolist()})
    g = rng.normal(size=3)
    return BodyModel.build("random", joints, units, gravity=(g / np.linalg.norm(g)).tolist())


def smooth_motion(rng, ndof):
    amp = rng.uniform(0.2, 1.5, ndof)
    w = rng.uniform(1.0, 6.0, ndof)
    ph = rng.uniform(0, 2 * np.pi, ndof)
    q0 = rng.uniform(-1, 1, ndof)

    def ev(t):
        t = np.atleast_1d(t)[:, None]
        return (q0 + amp * np.sin(w * t + ph), amp * w * np.cos(w * t + ph), -amp * w ** 2 * np.sin(w * t + ph))
    return ev


def fd_errors(seed):
    """Worst differences between the Newton-Euler sensor model and finite differences of forward
    kinematics on random model ``seed``: {"f_g": g, "omega_radps": rad/s, "alpha_radps2": rad/s^2}.

    Print them with
    ``PYTHONPATH=src python -c "import sys; sys.path.insert(0, 'tests'); import test_kinematics as t; t.report()"``
    """
    rng = np.random.default_rng(seed)
    model = random_model(rng, n_joints=int(rng.integers(2, 6)))
    ev = smooth_motion(rng, model.ndof)
    t = np.linspace(0.0, 2.0, 25)
    h = 2e-3
    q, qd, qdd = ev(t)
    sk = sensor_model(model, q, qd, qdd)
    R0, p0 = unit_world_poses(model, q)

    def second_diff(step):  # independent: positions from forward kinematics only
        pm = unit_world_poses(model, ev(t - step)[0])[1]
        pp = unit_world_poses(model, ev(t + step)[0])[1]
        return (pp - 2 * p0 + pm) / step ** 2

    a_fd = (4 * second_diff(h / 2) - second_diff(h)) / 3          # Richardson: O(h^4)
    f_fd = np.einsum("nkji,nkj->nki", R0, a_fd / G0_MPS2 - model.gravity_world)
    err_g = np.abs(sk.f_unit_g - f_fd).max()

    # angular velocity and acceleration from the unit rotation's derivatives (unit frame):
    # [w]x = R^T dR/dt and R^T d2R/dt2 = [alpha]x + [w]x^2
    def rot_diffs(step):
        Rm = unit_world_poses(model, ev(t - step)[0])[0]
        Rp = unit_world_poses(model, ev(t + step)[0])[0]
        return (Rp - Rm) / (2 * step), (Rp - 2 * R0 + Rm) / step ** 2

    (d1, dd1), (d2, dd2) = rot_diffs(h), rot_diffs(h / 2)
    dR, ddR = (4 * d2 - d1) / 3, (4 * dd2 - dd1) / 3
    W = np.einsum("nkji,nkjl->nkil", R0, dR)
    w_fd = np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)
    A = np.einsum("nkji,nkjl->nkil", R0, ddR) - np.einsum("nkij,nkjl->nkil", W, W)
    al_fd = np.stack([A[..., 2, 1], A[..., 0, 2], A[..., 1, 0]], axis=-1)
    return {"f_g": float(err_g), "omega_radps": float(np.abs(sk.omega_unit_radps - w_fd).max()),
            "alpha_radps2": float(np.abs(sk.alpha_unit_radps2 - al_fd).max()),
            "joints": len(model.joints), "dof": model.ndof, "units": len(model.units)}


def report(seeds=range(6)):
    worst = {}
    for s in seeds:
        e = fd_errors(s)
        print(f"model {s}: {e['joints']} joints, {e['dof']} DOF, {e['units']} units: |f_NE - f_FD| = "
              f"{e['f_g']:.2e} g, omega {e['omega_radps']:.2e} rad/s, alpha {e['alpha_radps2']:.2e} rad/s^2")
        for k in ("f_g", "omega_radps", "alpha_radps2"):
            worst[k] = max(worst.get(k, 0.0), e[k])
    print(f"worst: {worst['f_g']:.2e} g, {worst['omega_radps']:.2e} rad/s, {worst['alpha_radps2']:.2e} rad/s^2")


@pytest.mark.parametrize("seed", range(6))
def test_newton_euler_matches_finite_differences(seed):
    e = fd_errors(seed)
    assert e["f_g"] < 1e-6, f"specific force differs from finite differences by {e['f_g']:.2e} g"
    assert e["omega_radps"] < 1e-6
    assert e["alpha_radps2"] < 1e-5


def test_rest_reading_is_plus_one_g_up():
    m = BodyModel.build("m", [{"name": "j", "parent": "world", "segment": "s", "origin": [0, 0, 0], "axes": "zx"}],
                        [{"name": "u", "segment": "s", "position": [0, -0.2, 0]}])
    a = np.radians([[20.0, 35.0]])
    z = np.zeros_like(a)
    f = sensor_model(m, a, z, z).f_unit_g[0, 0]
    al, be = a[0]
    # seed eq. 6-8
    np.testing.assert_allclose(f, [np.sin(al), np.cos(al) * np.cos(be), -np.cos(al) * np.sin(be)], atol=1e-15)


def test_pendulum_centripetal_and_tangential():
    """Analytic: a point at radius r on a hinge rotating at rate w, acceleration a: radial w^2 r
    (towards the hinge), tangential a r."""
    m = BodyModel.build("p", [{"name": "h", "parent": "world", "segment": "s", "origin": [0, 0, 0], "axes": "z"}],
                        [{"name": "u", "segment": "s", "position": [0, -0.5, 0]}])
    q, w, a = np.array([[0.0]]), np.array([[2.0]]), np.array([[3.0]])
    f = sensor_model(m, q, w, a).f_unit_g[0, 0]
    # at q=0 the unit hangs at (0,-0.5,0): centripetal accel +y * w^2 r, tangential +x * a r
    expect = np.array([3.0 * 0.5, 4.0 * 0.5, 0.0]) / G0_MPS2 + np.array([0, 1, 0])
    np.testing.assert_allclose(f, expect, atol=1e-15)


def test_moving_root_matches_finite_differences():
    """A translating root (root_p, root_a) adds its acceleration to every unit: checked by finite
    differences of world positions that include the root's translation."""
    rng = np.random.default_rng(11)
    model = random_model(rng, n_joints=3)
    ev = smooth_motion(rng, model.ndof)
    t = np.linspace(0.0, 1.0, 11)
    h = 1e-3

    def root_p(t):
        t = np.atleast_1d(t)[:, None]
        return np.hstack([0.3 * np.sin(2 * t), 0.1 * t ** 2, -0.2 * np.cos(3 * t)])

    def root_a(t):
        t = np.atleast_1d(t)[:, None]
        return np.hstack([-1.2 * np.sin(2 * t), 0.2 + 0 * t, 1.8 * np.cos(3 * t)])

    q, qd, qdd = ev(t)
    sk = sensor_model(model, q, qd, qdd, root_a_world_mps2=root_a(t), root_p_world_m=root_p(t))
    R0, p0 = unit_world_poses(model, q, root_p(t))
    pm = unit_world_poses(model, ev(t - h)[0], root_p(t - h))[1]
    pp = unit_world_poses(model, ev(t + h)[0], root_p(t + h))[1]
    a_fd = (pp - 2 * p0 + pm) / h ** 2
    f_fd = np.einsum("nkji,nkj->nki", R0, a_fd / G0_MPS2 - model.gravity_world)
    assert np.abs(sk.f_unit_g - f_fd).max() < 1e-4          # O(h^2) second difference
    # and the root's acceleration enters as a_root / g0, the same for every unit in world terms
    sk0 = sensor_model(model, q, qd, qdd)
    d_world = np.einsum("nkij,nkj->nki", sk.R_world_unit, sk.f_unit_g - sk0.f_unit_g)
    np.testing.assert_allclose(d_world, np.broadcast_to(root_a(t)[:, None, :] / G0_MPS2, d_world.shape), atol=1e-14)
