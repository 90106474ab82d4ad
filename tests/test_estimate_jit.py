"""The model-based estimator's compiled kernels (accmocap._jit) against their numpy twins, the reference.

On random inputs (angles, rates, accelerations, root accelerations and covariances far outside any
recording, so that every branch and term matters) the compiled path must give what the numpy path
gives, to 1e-12 relative: the same equations, summed in another order (rounding of ~1e-16 per
operation, over a few hundred operations).  Without numba both paths are the numpy one and the test
still runs (it then checks nothing new, and says so by its skip)."""

import numpy as np
import pytest

from accmocap import _jit
from accmocap.estimate.fastmodel import SpecificForceModel
from accmocap.model import load_model

needs_numba = pytest.mark.skipif(not _jit.HAVE_NUMBA, reason="numba (the optional extra 'fast') is not installed")


@needs_numba
@pytest.mark.parametrize("name", ["arm", "fullbody"])
@pytest.mark.parametrize("with_root", [False, True])
def test_specific_force_kernel_matches_numpy(name, with_root):
    model = load_model(name)
    h = SpecificForceModel(model)
    assert not h._general
    rng = np.random.default_rng(7)
    N = 37
    q, qd, qdd = rng.normal(0, 2.0, (3, N, model.ndof))
    root = rng.normal(0, 3.0, (N, 3)) if with_root else None
    f_ref, w_ref = h._numpy(q, qd, qdd, root, True)
    f_jit, w_jit = h._compiled(q, qd, qdd, root, True)
    scale_f = np.abs(f_ref).max()
    scale_w = np.abs(w_ref).max()
    np.testing.assert_allclose(f_jit, f_ref, rtol=0, atol=1e-12 * scale_f)
    np.testing.assert_allclose(w_jit, w_ref, rtol=0, atol=1e-12 * scale_w)
    # the public calls take the compiled path where it is enabled, the numpy one inside jit_disabled()
    np.testing.assert_array_equal(h(q, qd, qdd, root), f_jit)
    with _jit.jit_disabled():
        np.testing.assert_array_equal(h(q, qd, qdd, root), f_ref)


def _random_bank(rng, H, n, m):
    x = rng.normal(size=(H, n))
    A = rng.normal(size=(H, n, n))
    P = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(n)
    W = rng.normal(size=(m, n))
    B = rng.normal(size=(m, m))
    R = B @ B.T + np.eye(m)
    return x, P, rng.normal(size=m), (lambda X: np.sin(X @ W.T) + 0.1 * (X @ W.T) ** 2), R


@needs_numba
@pytest.mark.parametrize("H,n,m", [(1, 9, 6), (27, 9, 6), (5, 30, 21)])
@pytest.mark.parametrize("robust", [False, True])
def test_cubature_kernels_match_numpy(H, n, m, robust):
    """The compiled update against the numpy one, with a robust reweighting that scales the noise per
    hypothesis (R (H, m, m)) or without one (R shared)."""
    from accmocap.estimate import kalman
    rng = np.random.default_rng(H * 100 + n)
    x, P, z, h, R = _random_bank(rng, H, n, m)
    rw = (lambda innov, Pzz0, Rm: kalman.huber_noise(innov, Pzz0, Rm, 0.5)[0]) if robust else None
    a = kalman._cubature_update_numpy(x, P, z, h, R, np.linalg.cholesky(R).T, rw)
    b = kalman._cubature_update_compiled(x, P, z, h, R, np.linalg.cholesky(R).T, rw)
    for field in ("x", "P", "innov", "S_chol", "nis", "Pzz_noiseless", "Pxz"):
        ref, got = getattr(a, field), getattr(b, field)
        assert got.shape == ref.shape
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max(), err_msg=field)


@needs_numba
def test_cubature_update_hands_an_indefinite_covariance_to_the_numpy_repair():
    """A covariance that rounding made indefinite fails the compiled Cholesky; the public update then
    takes the numpy path (floored eigenvalues) and returns what that path returns."""
    from accmocap.estimate import kalman
    rng = np.random.default_rng(3)
    x, P, z, h, R = _random_bank(rng, 2, 6, 4)
    lam, V = np.linalg.eigh(P)
    lam[:, 0] = -1e-14 * lam[:, -1]
    P = (V * lam[:, None, :]) @ np.swapaxes(V, 1, 2)
    up = kalman.cubature_update(x, P, z, h, R)
    with _jit.jit_disabled():
        ref = kalman.cubature_update(x, P, z, h, R)
    np.testing.assert_array_equal(up.x, ref.x)
    np.testing.assert_array_equal(up.P, ref.P)


@needs_numba
def test_the_compiled_steady_loop_gives_the_python_loops_output():
    """The whole estimator (capture's ``model``: the filter with its closed-form monitor) with the
    compiled steady loop against the Python loop (``jit_disabled``: the numpy reference everywhere), on
    a recording that leaves the steady path several ways: dropped units, a time gap (a restart), a
    unit with a burst of spikes (robust reweighting, adapted noise).  The outputs agree to 1e-8 rad:
    both compute the same steps, rounded differently (1e-16 per operation), and the filter's
    recursion carries that over thousands of frames without growing it past ~1e-10 rad (measured);
    every flag must be the same."""
    from accmocap import ErrorModel, make_motion, simulate
    from accmocap.capture import CapturePipeline
    from accmocap.estimate import ModelBasedMethod
    from accmocap.io.tables import Recording
    model = load_model("arm")
    sim = simulate(model, make_motion("arm-swing", model), duration_s=8.0, rate_hz=100.0,
                   errors=ErrorModel(bias_mg=2, scale_pct=0.2, misalign_deg=0.2), seed=3)
    r = sim.recording
    keep = np.r_[0:400, 500:800]                          # a 1 s gap: a restart
    f = r.f_g[keep].copy()
    f[600:606, 1] += 0.3                                   # spikes on one unit
    f[200:210, 0] = np.nan                                 # a dropout (invalid unit)
    rec = Recording(r.time_s[keep], f, list(r.unit_names))
    pipe = CapturePipeline(model, method="model")
    fast = pipe.run(rec).angles
    with _jit.jit_disabled():
        ref = pipe.run(rec).angles
    np.testing.assert_allclose(fast.q_rad, ref.q_rad, rtol=0, atol=1e-8, equal_nan=True)
    np.testing.assert_allclose(fast.sd_rad, ref.sd_rad, rtol=0, atol=1e-8, equal_nan=True)
    for c in ref.extra:
        np.testing.assert_array_equal(fast.extra[c], ref.extra[c], err_msg=c)
    # the direct method (no monitor), with estimated biases or a moving root in the state: the compiled
    # loop against the Python loop (both with the compiled update), and against numpy everywhere.  A
    # state with biases and a root acceleration is less well conditioned (one frame's rounding moves it
    # more): the Python loop with and without the compiled update already differ by up to 3.6e-9 rad
    # here, the two loops by 7e-11 (measured), hence 1e-7 and 1e-9
    valid = np.isfinite(f).all(axis=2)
    f0 = np.nan_to_num(f)
    for opts in ({"estimate_bias": True}, {"moving_root": True}):
        meth = ModelBasedMethod(model, **opts)
        out, _ = meth.step(meth.init_state(), rec.time_s, f0, valid)
        meth._steady_loop = False
        loop, _ = meth.step(meth.init_state(), rec.time_s, f0, valid)
        with _jit.jit_disabled():
            ref2, _ = meth.step(meth.init_state(), rec.time_s, f0, valid)
        for got, want, tol in ((out, loop, 1e-9), (out, ref2, 1e-7)):
            np.testing.assert_allclose(got.q_rad, want.q_rad, rtol=0, atol=tol, equal_nan=True)
            np.testing.assert_allclose(got.sd_rad, want.sd_rad, rtol=0, atol=tol, equal_nan=True)
            np.testing.assert_array_equal(got.joint_flags, want.joint_flags)


@needs_numba
def test_the_compiled_steady_loop_with_gyroscopes():
    """The gyroscope variant (bias states, rate-dependent gyroscope noise, a gyroscope dropout that
    leaves the steady pattern): the compiled loop against the Python loop (1e-9 rad; measured 6e-14)
    and against numpy everywhere (1e-7 rad; measured 2.6e-9, the start-up bank's rounding carried on)."""
    from accmocap import ErrorModel, make_motion, simulate
    from accmocap.estimate import ModelBasedMethod
    from accmocap.simulate.gyro import GyroErrorModel
    model = load_model("arm")
    sim = simulate(model, make_motion("arm-swing", model), duration_s=6.0, rate_hz=100.0,
                   errors=ErrorModel(bias_mg=2, scale_pct=0.2, misalign_deg=0.2), gyro=GyroErrorModel(), seed=3)
    r = sim.recording
    f = r.f_g.copy()
    f[450:455, 1] += 0.3                                   # spikes on one accelerometer
    om = r.omega_radps.copy()
    om[300:305, 1] = np.nan                                # a gyroscope dropout
    valid = np.ones(f.shape[:2], bool)
    meth = ModelBasedMethod(model)
    out, state = meth.step(meth.init_state(), r.time_s, f, valid, omega_radps=om)
    assert len(state["gyro_units"]) == len(model.units)
    meth._gyro_variant(tuple(state["gyro_units"]))._steady_loop = False
    loop, _ = meth.step(meth.init_state(), r.time_s, f, valid, omega_radps=om)
    with _jit.jit_disabled():
        ref, _ = meth.step(meth.init_state(), r.time_s, f, valid, omega_radps=om)
    for got, want, tol in ((out, loop, 1e-9), (out, ref, 1e-7)):
        np.testing.assert_allclose(got.q_rad, want.q_rad, rtol=0, atol=tol, equal_nan=True)
        np.testing.assert_allclose(got.sd_rad, want.sd_rad, rtol=0, atol=tol, equal_nan=True)
        np.testing.assert_array_equal(got.joint_flags, want.joint_flags)
