"""The model-based estimator's parts: the pure predict/update against a textbook linear Kalman filter,
the parameters dataclass and the registry's option check."""

import numpy as np
import pytest

from accmocap.capture.methods import MethodError, make_method
from accmocap.estimate import EstimatorError, ModelBasedMethod, ModelParams
from accmocap.estimate.kalman import cubature_update, predict
from accmocap.estimate.policy import RestartPolicy
from accmocap.model import load_model


def _textbook_kf(x, P, z, F, Q, H, R):
    """The linear Kalman filter as written in the textbooks (predict, then gain and Joseph-form update)."""
    x = F @ x
    P = F @ P @ F.T + Q
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x = x + K @ (z - H @ x)
    A = np.eye(len(x)) - K @ H
    P = A @ P @ A.T + K @ R @ K.T
    return x, P


def test_cubature_update_is_the_linear_kalman_filter_on_a_linear_model():
    """On h(x) = H x the cubature rule integrates mean and covariance of the linear map exactly
    (points x +- sqrt(n) L e_i: their mean is H x, their spread H P H^T, their cross term P H^T), so
    predict + cubature_update must give the textbook filter's numbers; the only difference is rounding
    (a few 1e-15 relative per step, grown over 60 steps), hence 1e-10."""
    rng = np.random.default_rng(3)
    n, m, steps = 5, 3, 60
    A = rng.normal(size=(n, n))
    F = np.eye(n) + 0.05 * A                       # a stable-ish linear process
    B = rng.normal(size=(n, n))
    Q = 0.01 * B @ B.T + 1e-3 * np.eye(n)
    H = rng.normal(size=(m, n))
    C = rng.normal(size=(m, m))
    R = 0.1 * C @ C.T + 0.05 * np.eye(m)
    x_true = rng.normal(size=n)
    x_kf, P_kf = np.zeros(n), np.eye(n)
    x_cu, P_cu = x_kf[None].copy(), P_kf[None].copy()
    nis_ref = []
    for _ in range(steps):
        x_true = F @ x_true + rng.multivariate_normal(np.zeros(n), Q)
        z = H @ x_true + rng.multivariate_normal(np.zeros(m), R)
        # reference innovation statistic before its update
        xp, Pp = F @ x_kf, F @ P_kf @ F.T + Q
        v = z - H @ xp
        nis_ref.append(float(v @ np.linalg.solve(H @ Pp @ H.T + R, v)))
        x_kf, P_kf = _textbook_kf(x_kf, P_kf, z, F, Q, H, R)
        x_cu, P_cu = predict(x_cu, P_cu, F, Q)
        up = cubature_update(x_cu, P_cu, z, lambda X: X @ H.T, R)
        x_cu, P_cu = up.x, up.P
        np.testing.assert_allclose(x_cu[0], x_kf, rtol=0, atol=1e-10)
        np.testing.assert_allclose(P_cu[0], P_kf, rtol=0, atol=1e-10)
        assert abs(up.nis[0] - nis_ref[-1]) < 1e-9 * max(1.0, nis_ref[-1])


def test_cubature_update_treats_each_hypothesis_of_a_bank_on_its_own():
    """A bank of H hypotheses updated at once equals H single updates (same arithmetic per row; 1e-12)."""
    rng = np.random.default_rng(1)
    n, m = 4, 2
    H = rng.normal(size=(m, n))
    R = np.diag([0.2, 0.3])
    X = rng.normal(size=(3, n))
    P = np.stack([np.eye(n) * s for s in (0.5, 1.0, 2.0)])
    z = rng.normal(size=m)

    def h(pts):
        return np.sin(pts) @ H.T                     # nonlinear: each hypothesis sees a different Jacobian

    bank = cubature_update(X, P, z, h, R)
    for i in range(3):
        one = cubature_update(X[i:i + 1], P[i:i + 1], z, h, R)
        np.testing.assert_allclose(bank.x[i], one.x[0], atol=1e-12)
        np.testing.assert_allclose(bank.P[i], one.P[0], atol=1e-12)


def test_params_are_frozen_and_validated():
    p = ModelParams(jerk_psd=500.0)
    with pytest.raises(Exception):
        p.jerk_psd = 1.0                             # frozen
    with pytest.raises(EstimatorError, match="jerk_psd"):
        ModelParams(jerk_psd=0.0)
    with pytest.raises(EstimatorError, match="nis_memory"):
        ModelParams(nis_memory=1.5)
    with pytest.raises(EstimatorError, match="init_sd_deg"):
        ModelParams(init_sd_deg=-1)
    # the keyword form and the dataclass form build the same method
    arm = load_model("arm")
    a = ModelBasedMethod(arm, jerk_psd=500.0)
    b = ModelBasedMethod(arm, params=p)
    assert a.params == b.params and np.array_equal(a.jerk_psd, b.jerk_psd)


def test_a_misspelled_option_names_itself_and_the_valid_ones():
    arm = load_model("arm")
    with pytest.raises(MethodError, match=r"no option 'jerk_pds'.*valid options: .*jerk_psd"):
        make_method("model", arm, jerk_pds=100.0)
    with pytest.raises(MethodError, match=r"no option 'nosie_cov_g2'.*noise_cov_g2"):
        make_method("gravity", arm, nosie_cov_g2=None)
    with pytest.raises(EstimatorError, match=r"no option 'movingroot'.*moving_root"):
        ModelBasedMethod(arm, movingroot=True)


def test_restart_policy_counts_consecutive_inconsistent_frames():
    pol = RestartPolicy(startup_frames=25, startup_rate_radps=2.0, recover_frames=3, recover_p=1e-6, gap_frames=5)
    bad = 0
    seq = []
    for nis in (1.0, 100.0, 100.0, 1.0, 100.0, 100.0, 100.0):   # chi2(3) at 1e-6 is 30.7
        inc, bad, restart = pol.observe(nis, 3, bad)
        seq.append((inc, restart))
    assert [s[0] for s in seq] == [False, True, True, False, True, True, True]
    assert [s[1] for s in seq] == [False] * 6 + [True]
    assert pol.is_gap(0.2, 0.01) and not pol.is_gap(0.04, 0.01) and not pol.is_gap(0.2, None)
    assert pol.rate_grid(2).shape == (9, 2) and pol.rate_grid(5).shape == (11, 5)
