"""The model-based estimator with a small assumed measurement noise (good MEMS units, or the
0.05 mg floor that ``accmocap.fuse.noise`` gives a quantised unit that never changes at rest).

A filter told that its units are better must not get worse.  On main before this file the arm
held still with ideal units was 0.36 deg off at 1 mg, 0.25 deg at 0.2 mg and raised
``LinAlgError`` at 0.05 mg (the covariance update ``P - K S K^T`` lost definiteness).  Truth here
is the simulator's: the static pose, or the motion's own angles.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest

from accmocap import IDEAL, CapturePipeline, load_model, simulate
from accmocap.estimate import ModelBasedMethod
from accmocap.estimate.model_method import _cholesky_psd
from accmocap.report.metrics import angle_errors
from accmocap.simulate import StaticMotion
from accmocap import make_motion

Q_REST_RAD = np.radians([30.0, 20.0, 60.0])
NOISE_SD_G = (5e-3, 1e-3, 2e-4, 5e-5)
OFF = {"recover_frames": 0, "gap_frames": 0, "static_startup": False, "honest_sd": False}


@pytest.fixture(scope="module")
def arm():
    return load_model("arm")


@pytest.fixture(scope="module")
def rest(arm):
    return simulate(arm, StaticMotion(Q_REST_RAD), duration_s=0.5, rate_hz=100.0, errors=IDEAL, seed=0)


@pytest.fixture(scope="module")
def swing_1mg(arm):
    return simulate(arm, make_motion("arm-swing", arm), duration_s=5.0, rate_hz=100.0,
                    errors=replace(IDEAL, noise_mg=1.0), seed=0)


def _cov(model, sd_g):
    return {u: np.eye(3) * sd_g ** 2 for u in model.unit_names}


def _worst_rmse_deg(angles, truth):
    return max(e["rmse"] for e in angle_errors(angles, truth).values())


@pytest.mark.parametrize("sd_g", NOISE_SD_G)
def test_rest_is_exact_at_any_assumed_noise(arm, rest, sd_g):
    # exact data: the true pose explains every frame with zero residual, so every frame's
    # estimate must be the pose, to rounding (1e-3 deg is far below every sd involved)
    res = CapturePipeline(arm, method="model", noise_cov_g2=_cov(arm, sd_g)).run(rest.recording)
    err_deg = np.degrees(np.abs(res.angles.q_rad - rest.truth.q_rad))
    assert np.all(np.isfinite(err_deg))
    assert err_deg.max() < 1e-3, (sd_g, err_deg.max(axis=0))
    assert np.all(np.isfinite(res.angles.sd_rad)) and np.all(res.angles.sd_rad > 0)


@pytest.mark.parametrize("sd_g", (5e-3, 5e-5))
def test_rest_is_exact_without_the_static_startup(arm, rest, sd_g):
    # the filter itself, not the closed-form output that replaces it during the start-up bank
    meth = ModelBasedMethod(arm, noise_cov_g2=_cov(arm, sd_g), **OFF)
    rec = rest.recording
    out, state = meth.step(meth.init_state(), rec.time_s, rec.f_g, np.ones(rec.f_g.shape[:2], bool))
    assert np.degrees(np.abs(out.q_rad - Q_REST_RAD)).max() < 1e-3
    assert np.degrees(np.abs(state["x"][0, 3:6])).max() < 1e-3           # rates: at rest


def test_rest_with_the_noise_the_pipeline_estimates(arm):
    # no noise given: the pipeline estimates it from the recording's static stretches; a
    # noise-free recording long enough for that (1 s) gets the estimator's floor, 0.05 mg
    sim = simulate(arm, StaticMotion(Q_REST_RAD), duration_s=1.0, rate_hz=100.0, errors=IDEAL, seed=0)
    res = CapturePipeline(arm, method="model").run(sim.recording)
    noise = res.summary["noise"]["units"]
    assert all(u["source"] == "static" for u in noise.values())
    assert np.allclose([u["sd_mg"] for u in noise.values()], 0.05, rtol=1e-6)
    err_deg = np.degrees(np.abs(res.angles.q_rad - sim.truth.q_rad))
    assert err_deg.max() < 1e-3, err_deg.max(axis=0)


def test_quantised_unit_at_rest_with_the_estimated_floor(arm):
    # 12 bits over +-8 g (3.9 mg steps), no noise: at rest the readings never change, the
    # pipeline assumes the 0.05 mg floor, and the readings are off by up to half a step, which
    # no filter can undo.  The closed form (gravity method) sees the same readings; the model
    # method must stay as close (before the fix: 1.37 deg, against 0.07 deg for the closed form)
    sim = simulate(arm, StaticMotion(Q_REST_RAD), duration_s=2.0, rate_hz=100.0,
                   errors=replace(IDEAL, adc_bits=12, range_g=8.0), seed=0)
    err = {}
    for meth in ("gravity", "model"):
        res = CapturePipeline(arm, method=meth).run(sim.recording)
        assert np.allclose(res.summary["noise"]["units"]["ua_near"]["sd_mg"], 0.05, rtol=1e-6)
        err[meth] = np.degrees(np.abs(res.angles.q_rad - sim.truth.q_rad)).max()
    assert err["gravity"] < 0.1
    assert err["model"] < 2.0 * err["gravity"], err


@pytest.fixture(scope="module")
def swing_same_bandwidth_rmse(arm):
    """Worst-DOF RMSE (deg) of the arm swing, 5 s, units with sd (truly and assumed) for each sd of
    ``NOISE_SD_G``, the jerk PSD scaled with sd^2 from the default 2000 at 5 mg."""
    motion = make_motion("arm-swing", arm)
    rmse = {}
    for sd in NOISE_SD_G:
        sim = simulate(arm, motion, duration_s=5.0, rate_hz=100.0, errors=replace(IDEAL, noise_mg=sd * 1e3), seed=0)
        res = CapturePipeline(arm, method="model", noise_cov_g2=_cov(arm, sd),
                              jerk_psd=2.0e3 * (sd / 5e-3) ** 2).run(sim.recording)
        assert np.all(np.isfinite(res.angles.q_rad))
        rmse[sd] = _worst_rmse_deg(res.angles, sim.truth)
    return rmse


@pytest.mark.parametrize("k", range(1, len(NOISE_SD_G)))
def test_moving_smaller_noise_at_the_same_bandwidth_is_as_accurate(swing_same_bandwidth_rmse, k):
    # Units 5 -> 1 -> 0.2 -> 0.05 mg (truly, and assumed), the process noise scaled by the same
    # factor: a linear Kalman filter's gain would not change, its lag error would stay and its
    # noise error shrink with the noise, so it cannot get worse.  The model is nonlinear and R
    # shrinks up to 10^4-fold, so this checks that nothing but the noise level changed (start-up
    # bank, gates, rounding).  The same seed draws the same unit-variance noise, scaled.  Before
    # the fix: 0.177, 0.035, 0.039 deg, LinAlgError.
    rmse = swing_same_bandwidth_rmse
    smaller, larger = NOISE_SD_G[k], NOISE_SD_G[k - 1]
    assert rmse[smaller] <= rmse[larger], rmse


def test_moving_with_the_true_noise_assumed(arm, swing_1mg):
    # the true 1 mg assumed, default process noise: finite everywhere, and as accurate as the
    # noise allows (0.047 deg worst-DOF RMSE measured; 5 mg assumed: 0.037 deg, see the xfail below)
    rec = swing_1mg.recording
    res = CapturePipeline(arm, method="model", noise_cov_g2=_cov(arm, 1e-3)).run(rec)
    assert _worst_rmse_deg(res.angles, swing_1mg.truth) < 0.06


@pytest.mark.xfail(strict=True, reason="the default white-jerk PSD (2000 rad^2/s^5) is too large for this smooth "
                   "motion at 1 mg: the best PSD falls with the noise (80 at 1 mg), so 5 mg assumed smooths more "
                   "and wins (0.037 vs 0.047 deg); not a numerical fault, see docs/model-based.md")
def test_moving_true_noise_beats_a_larger_assumed_noise(arm, swing_1mg):
    rec = swing_1mg.recording
    res = {sd: CapturePipeline(arm, method="model", noise_cov_g2=_cov(arm, sd)).run(rec) for sd in (1e-3, 5e-3)}
    assert _worst_rmse_deg(res[1e-3].angles, swing_1mg.truth) <= _worst_rmse_deg(res[5e-3].angles, swing_1mg.truth)


def test_tiny_noise_on_moving_data_keeps_the_covariance_positive_definite(arm, swing_1mg):
    # 0.05 mg assumed on 1 mg data (the floor a quantised unit gets): overconfident, but it must
    # run; every filtered covariance must be a covariance
    rec = swing_1mg.recording
    meth = ModelBasedMethod(arm, noise_cov_g2=_cov(arm, 5e-5))
    record: list = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out, _ = meth.step(meth.init_state(), rec.time_s, rec.f_g, np.ones(rec.f_g.shape[:2], bool), record=record)
    assert np.all(np.isfinite(out.q_rad)) and np.all(np.isfinite(out.sd_rad))
    P = np.array([r[2] for r in record])
    assert np.allclose(P, np.swapaxes(P, 1, 2), rtol=0, atol=1e-12 * np.abs(P).max())
    assert np.linalg.eigvalsh(P)[:, 0].min() > 0


def test_cholesky_psd_repairs_a_rounding_indefinite_matrix():
    rng = np.random.default_rng(0)
    V = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    lam = np.array([1e2, 1.0, 1e-3, 1e-6, 1e-9, -1e-13])       # the last: rounding below zero
    P = (V * lam) @ V.T
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(P)
    L = _cholesky_psd(P[None])[0]
    assert np.allclose(L @ L.T, P, rtol=0, atol=1e-10 * lam.max())   # the floor is 1e-12 of the largest
    good = (V * np.abs(lam)) @ V.T                                     # positive definite: untouched
    assert np.array_equal(_cholesky_psd(good[None])[0], np.linalg.cholesky(good))
