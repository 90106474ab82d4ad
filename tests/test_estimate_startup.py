"""The model-based method's start-up (issue 17): the first frame's fit, the pruned bank, and the
compiled cubature pieces it runs on.

* The first frame's Gauss-Newton fit works row by row on the hypotheses still moving: the whole bank
  at once must give each hypothesis exactly what it gets fitted alone (bit for bit, both paths).
* Pruning the bank (``startup_prune_nats``, from the bank's ``prune_from_frame``-th frame) must not
  change the angles (bit for bit) and changes the bank frames' mixture sd only by rounding where the
  weights it drops are far below float64's resolution (e^-50 here), against the bank without
  pruning; and it must actually drop hypotheses (else the test checks nothing).
* The compiled cubature update with a block-diagonal noise (the bank's and the steady frames' case)
  against the numpy update (1e-12 relative).
"""

from contextlib import nullcontext
from dataclasses import replace

import numpy as np
import pytest

from accmocap import _jit, make_motion
from accmocap.estimate import ModelBasedMethod
from accmocap.estimate.policy import RestartPolicy
from accmocap.model import load_model
from accmocap.simulate import IDEAL, simulate

needs_numba = pytest.mark.skipif(not _jit.HAVE_NUMBA, reason="numba (the optional extra 'fast') is not installed")


def _arm_recording(seconds=0.6, seed=0):
    model = load_model("arm")
    sim = simulate(model, make_motion("arm-swing", model), duration_s=seconds, rate_hz=100.0,
                   errors=replace(IDEAL, noise_mg=5.0), seed=seed)
    rec = sim.recording
    return model, rec.time_s, rec.f_g, np.ones(rec.f_g.shape[:2], bool)


def test_survivors_rule():
    pol = RestartPolicy(25, 1.0, 5, 1e-3, 0, prune_nats=10.0)
    late = pol.prune_from_frame
    assert pol.survivors(np.array([0.0, -3.0, -9.9]), late) is None          # nothing 10 behind
    np.testing.assert_array_equal(pol.survivors(np.array([0.0, -30.0, -5.0, -10.5]), late), [0, 2])
    # not before the bank has seen prune_from_frame frames
    assert pol.survivors(np.array([0.0, -30.0, -5.0, -10.5]), late - 1) is None
    # the best two are kept whatever their gap, in their order
    np.testing.assert_array_equal(pol.survivors(np.array([-50.0, 0.0, -20.0, -80.0]), late), [1, 2])
    assert pol.survivors(np.array([0.0, -1e9]), late) is None                # two left: a bank stays a bank
    off = RestartPolicy(25, 1.0, 5, 1e-3, 0, prune_nats=0.0)
    assert off.survivors(np.array([0.0, -1e9, -1e9]), late) is None


@pytest.mark.parametrize("jit", [True, False])
def test_first_update_rows_independent(jit):
    """The bank's first-frame fit at once equals each hypothesis fitted alone, bit for bit."""
    if jit and not _jit.HAVE_NUMBA:
        pytest.skip("numba (the optional extra 'fast') is not installed")
    model, t, f, valid = _arm_recording(0.05)
    meth = ModelBasedMethod(model, warn_unobservable=False)
    x0, P0 = meth._initial(f[0], valid[0])
    X, P = meth._hypotheses(x0, P0)
    assert len(X) == 27
    with (_jit.jit_disabled() if not jit else nullcontext()):
        xb, Pb, llb = meth._first_update(X, P, f[0], valid[0])
        for h in (0, 5, 13, 26):
            x1, P1, ll1 = meth._first_update(X[h:h + 1], P[h:h + 1], f[0], valid[0])
            np.testing.assert_array_equal(x1[0], xb[h])
            np.testing.assert_array_equal(P1[0], Pb[h])
            np.testing.assert_array_equal(ll1[0], llb[h])


@pytest.mark.parametrize("jit", [True, False])
def test_pruned_bank_same_output(jit):
    if jit and not _jit.HAVE_NUMBA:
        pytest.skip("numba (the optional extra 'fast') is not installed")
    model, t, f, valid = _arm_recording(0.6, seed=3)
    outs = {}
    with (_jit.jit_disabled() if not jit else nullcontext()):
        for nats in (0.0, 50.0, 10.0):
            meth = ModelBasedMethod(model, warn_unobservable=False, startup_prune_nats=nats)
            diag = []
            out, state = meth._step(meth.init_state(), t, f, valid, None, diag, None)
            outs[nats] = (out, [g["bank"] for g in diag], state)
    ref, bank_ref, _ = outs[0.0]
    assert bank_ref[:25] == [27] * 25 and bank_ref[25] == 1
    first = RestartPolicy.prune_from_frame
    for nats in (50.0, 10.0):
        out, bank, state = outs[nats]
        assert bank[:first - 1] == [27] * (first - 1)          # nothing pruned before prune_from_frame
        assert min(bank[:25]) >= 2 and bank[25] == 1
        assert min(bank[:25]) < 27                 # it pruned (else this test checks nothing)
        np.testing.assert_array_equal(out.q_rad, ref.q_rad)
        np.testing.assert_array_equal(out.joint_flags, ref.joint_flags)
    # at 50 nats the dropped weights (< e^-50) are below rounding: the sd too; at 10 (weights up to
    # e^-10) the bank frames' mixture sd moves, the angles (the best hypothesis) do not
    np.testing.assert_allclose(outs[50.0][0].sd_rad, ref.sd_rad, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(outs[10.0][0].sd_rad[25:], ref.sd_rad[25:])


def test_prune_option_checked():
    from accmocap.estimate import EstimatorError
    with pytest.raises(EstimatorError, match="startup_prune_nats"):
        ModelBasedMethod(load_model("arm"), startup_prune_nats=-1.0)


@needs_numba
@pytest.mark.parametrize("H,n,k", [(1, 9, 2), (7, 30, 7)])
def test_cubature_block_noise_matches_numpy(H, n, k):
    """The compiled update with a block-diagonal noise (k units of 3 axes) against the numpy update."""
    from accmocap.estimate import kalman
    rng = np.random.default_rng(H + n)
    m = 3 * k
    x = rng.normal(size=(H, n))
    A = rng.normal(size=(H, n, n))
    P = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(n)
    W = rng.normal(size=(m, n))
    R = np.zeros((m, m))
    for u in range(k):
        B = rng.normal(size=(3, 3))
        R[3 * u:3 * u + 3, 3 * u:3 * u + 3] = B @ B.T + np.eye(3)
    z = rng.normal(size=m)

    def h(X):
        return np.sin(X @ W.T) + 0.1 * (X @ W.T) ** 2

    Lt = np.linalg.cholesky(R).T
    a = kalman._cubature_update_compiled(x, P, z, h, R, Lt, None)
    b = kalman._cubature_update_numpy(x, P, z, h, R, Lt, None)
    for name in ("x", "P", "nis", "Pxz", "S_chol"):
        u, v = getattr(a, name), getattr(b, name)
        np.testing.assert_allclose(u, v, rtol=0, atol=1e-12 * max(np.abs(v).max(), 1.0), err_msg=name)
