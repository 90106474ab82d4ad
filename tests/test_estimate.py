"""The model-based estimator (capture method ``model``) and its lean sensor model."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from accmocap.angles import FLAG_SINGULAR, FLAG_UNIT_EXCLUDED
from accmocap.capture import METHODS, CapturePipeline, default_method
from accmocap.estimate import EstimatorError, ModelBasedMethod, SpecificForceModel
from accmocap.kinematics import sensor_model
from accmocap.model import BodyModel, load_model
from accmocap.report.metrics import angle_errors
from accmocap.simulate import IDEAL, SinusoidMotion, simulate
from accmocap import make_motion

NOISE_ONLY = replace(IDEAL, noise_mg=5.0)


def _rmse(result, sim, start=0):
    err = np.degrees(result.angles.q_rad[start:] - sim.truth.q_rad[start:])
    return np.sqrt(np.mean(err ** 2, axis=0))


class RootSwayMotion(SinusoidMotion):
    """A sinusoid motion whose root accelerates (0.1-0.3 g per axis)."""

    def root(self, t):
        t = np.atleast_1d(t)[:, None]
        A = np.array([2.0, 3.0, 1.0])
        w = 2 * np.pi * np.array([1.3, 1.9, 0.7])
        return -A / w ** 2 * np.sin(w * t), A * np.sin(w * t)


def _chain3():
    """A 3-joint chain with a 3-DOF joint, units off the segment axes and rotated."""
    joints = [{"name": "j1", "parent": "world", "segment": "a", "origin": [0, 0, 0], "axes": "zx"},
              {"name": "j2", "parent": "a", "segment": "b", "origin": [0.02, -0.3, 0.01], "axes": "zyx"},
              {"name": "j3", "parent": "b", "segment": "c", "origin": [0.0, -0.25, 0.03], "axes": "y"}]
    R = Rotation.from_rotvec([[0.3, -0.2, 0.5], [1.0, 0.1, -0.4], [0.0, 2.0, 0.3], [-0.7, 0.2, 0.1]]).as_matrix()
    units = [{"name": "u1", "segment": "a", "position": [0.03, -0.1, 0.02], "rotation": R[0].tolist()},
             {"name": "u2", "segment": "b", "position": [-0.02, -0.12, 0.04], "rotation": R[1].tolist()},
             {"name": "u3", "segment": "b", "position": [0.05, -0.2, -0.01], "rotation": R[2].tolist()},
             {"name": "u4", "segment": "c", "position": [0.01, -0.08, 0.0], "rotation": R[3].tolist()}]
    return BodyModel.build("chain3", joints, units)


@pytest.mark.parametrize("name", ["arm", "pendulum", "link2dof", "chain3"])
def test_specific_force_model_matches_sensor_model(name):
    model = _chain3() if name == "chain3" else load_model(name)
    rng = np.random.default_rng(3)
    n = 17
    q, qd, qdd = rng.normal(0, 2.0, (3, n, model.ndof))
    root_a = rng.normal(0, 3.0, (n, 3))
    fast = SpecificForceModel(model)
    for ra in (None, root_a):
        ref = sensor_model(model, q, qd, qdd, ra).f_unit_g
        np.testing.assert_allclose(fast(q, qd, qdd, ra), ref, rtol=0, atol=1e-12)


def test_registered_and_default():
    assert "model" in METHODS
    # accelerometer-only: gravity with its honest sd is the default (docs/trust.md: the evidence)
    assert default_method(load_model("arm")) == "gravity"
    assert default_method(load_model("pendulum")) == "gravity"
    # a segment without units: only the model-based method applies
    no_unit = load_model("arm").replace_units([u for u in load_model("arm").to_dict()["units"]
                                               if u["segment"] != "forearm"])
    assert default_method(no_unit) == "model"


@pytest.fixture(scope="module")
def arm_swing():
    model = load_model("arm")
    sim = simulate(model, make_motion("arm-swing", model), duration_s=4.0, rate_hz=100.0, errors=NOISE_ONLY, seed=1)
    return model, sim


def test_arm_swing_noise_only_below_half_degree(arm_swing):
    model, sim = arm_swing
    res = CapturePipeline(model, method="model").run(sim.recording)
    errs = angle_errors(res.angles, sim.truth)
    for dof, e in errs.items():
        assert e["rmse"] < 0.5, (dof, e)            # measured 0.10-0.19 deg
    grav = angle_errors(CapturePipeline(model, method="gravity").run(sim.recording).angles, sim.truth)
    assert max(e["rmse"] for e in grav.values()) > 3.0      # the motion the estimator had to separate


def test_sd_is_consistent_with_errors(arm_swing):
    model, sim = arm_swing
    res = CapturePipeline(model, method="model").run(sim.recording)
    err = np.abs(res.angles.q_rad - sim.truth.q_rad)
    inside = (err < 2 * res.angles.sd_rad).mean(axis=0)
    # Gaussian: 95.4 % inside 2 sd; measured 0.915-0.988 over the three DOFs (400 strongly correlated
    # samples: a handful of independent ones, so a few per cent either way is sampling, not a bias)
    assert np.all(inside > 0.90) and np.all(inside <= 1.0), inside


def test_chunked_equals_batch(arm_swing):
    model, sim = arm_swing
    rec = sim.recording.slice(0, 150)
    pipe = CapturePipeline(model, method="model")
    batch = pipe.run(rec).angles
    for size in (1, 37):
        chunked = pipe.run(rec, chunk_size=size).angles
        np.testing.assert_allclose(chunked.q_rad, batch.q_rad, rtol=0, atol=1e-12)
        np.testing.assert_allclose(chunked.sd_rad, batch.sd_rad, rtol=0, atol=1e-12)
        for k in batch.extra:
            np.testing.assert_array_equal(chunked.extra[k], batch.extra[k])


def test_invalid_units_are_left_out(arm_swing):
    model, sim = arm_swing
    meth = ModelBasedMethod(model)
    t, f = sim.recording.time_s[:200], sim.recording.f_g[:200].copy()
    valid = np.ones(f.shape[:2], bool)
    valid[50:120, 1] = False           # ua_far out for 0.7 s
    valid[80:90, 3] = False            # fa_far out for 0.1 s
    out1, _ = meth.step(meth.init_state(), t, f, valid)
    f2 = f.copy()
    f2[~valid] = 7.5                   # garbage where invalid: must not matter at all
    out2, _ = meth.step(meth.init_state(), t, f2, valid)
    np.testing.assert_array_equal(out1.q_rad, out2.q_rad)
    ua, fa = 0, 1                      # joint indices: shoulder (upper arm units), elbow (forearm units)
    assert np.all(out1.joint_flags[50:120, ua] & FLAG_UNIT_EXCLUDED)
    assert not np.any(out1.joint_flags[:50, ua] & FLAG_UNIT_EXCLUDED)
    assert np.all(out1.joint_flags[80:90, fa] & FLAG_UNIT_EXCLUDED)
    err = np.degrees(np.abs(out1.q_rad - sim.truth.q_rad[:200]))
    assert err[50:120].max() < 2.0      # still tracked with the remaining units


def test_moving_root():
    model = load_model("arm")
    a = make_motion("arm-swing", model)
    motion = RootSwayMotion(a.mean_rad, a.amp_rad, a.freq_hz, a.phase_rad)
    sim = simulate(model, motion, duration_s=4.0, rate_hz=100.0, errors=NOISE_ONLY, seed=2)
    with_root = _rmse(CapturePipeline(model, method="model", moving_root=True).run(sim.recording), sim)
    without = _rmse(CapturePipeline(model, method="model").run(sim.recording), sim)
    assert with_root.max() < 2.5, with_root          # measured 0.66, 0.87, 0.19 deg
    assert without.max() > 5.0, without              # a fixed-root model cannot explain the readings
    # the centred root prior (a body that stays near a centre) fits this zero-mean sway too, a little
    # less well than the random walk here (measured 1.59, 0.95, 0.19 deg)
    centred = _rmse(CapturePipeline(model, method="model", moving_root=True, root_prior="centred").run(sim.recording),
                    sim)
    assert centred.max() < 2.5, centred


def test_one_unit_per_segment_off_axis():
    arm = load_model("arm")
    one = arm.replace_units([
        {"name": "ua", "segment": "upper_arm", "position": [0.04, -0.2, 0.03],
         "rotation": [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]},
        {"name": "fa", "segment": "forearm", "position": [-0.02, -0.15, 0.04]}])
    sim = simulate(one, make_motion("arm-swing", one), duration_s=4.0, rate_hz=100.0, errors=NOISE_ONLY, seed=2)
    res = CapturePipeline(one, method="model").run(sim.recording)
    rmse = _rmse(res, sim, start=100)                 # after a 1 s start-up from a moving first frame
    assert rmse.max() < 1.0, rmse
    grav = _rmse(CapturePipeline(one, method="gravity").run(sim.recording), sim, start=100)
    assert grav.max() > 10.0


def test_unobservable_dof_reported_nan_with_growing_sd():
    yaw = BodyModel.build("yaw", [{"name": "hip", "parent": "world", "segment": "thigh", "origin": [0, 0, 0],
                                   "axes": "yz"}],
                          [{"name": "u", "segment": "thigh", "position": [0.05, -0.3, 0.0]},
                           {"name": "v", "segment": "thigh", "position": [0.0, -0.1, 0.02]}])
    sim = simulate(yaw, make_motion("static:20,30", yaw), duration_s=1.0, errors=NOISE_ONLY, seed=0)
    with pytest.warns(Warning, match="hip_1"):   # said when the method is made (run makes it again)
        pipe = CapturePipeline(yaw, method="model")
        res = pipe.run(sim.recording)
    assert np.all(np.isnan(res.angles.q_rad[:, 0]))
    assert np.all(np.degrees(res.angles.sd_rad[:, 0]) > 90)
    assert np.all(res.angles.extra["hip_flags"] & FLAG_SINGULAR)
    assert abs(np.degrees(res.angles.q_rad[-1, 1]) - 30.0) < 0.5


def test_noise_option_scales_sd(arm_swing):
    model, sim = arm_swing
    rec = sim.recording.slice(0, 100)
    base = CapturePipeline(model, method="model").run(rec).angles.sd_rad[-1]
    big = {u: (0.02 ** 2) * np.eye(3) for u in model.unit_names}
    noisy = CapturePipeline(model, method="model", noise_cov_g2=big).run(rec).angles.sd_rad[-1]
    assert np.all(noisy > 1.5 * base)


@pytest.mark.parametrize("cov, match", [
    ({"nope": np.eye(3)}, "does not have"),
    ({"ua_near": np.eye(2)}, r"\(3, 3\)"),
    ({"ua_near": -np.eye(3)}, "positive definite"),
    ([1, 2], "must be a dict"),
])
def test_noise_option_errors(cov, match):
    with pytest.raises(EstimatorError, match=match):
        ModelBasedMethod(load_model("arm"), noise_cov_g2=cov)


def test_bad_jerk_option():
    with pytest.raises(EstimatorError, match="jerk_psd"):
        ModelBasedMethod(load_model("arm"), jerk_psd=-1)


def test_estimate_bias_recovers_unit_biases():
    model = load_model("arm")
    sim = simulate(model, make_motion("arm-swing", model), duration_s=5.0,
                   errors=replace(IDEAL, noise_mg=5.0, bias_mg=30.0), seed=2)
    rec = sim.recording
    valid = np.ones(rec.f_g.shape[:2], bool)
    rmse = {}
    for eb in (False, True):
        meth = ModelBasedMethod(model, estimate_bias=eb)
        out, state = meth.step(meth.init_state(), rec.time_s, rec.f_g, valid)
        err = np.degrees(out.q_rad[100:] - sim.truth.q_rad[100:])
        rmse[eb] = np.sqrt(np.mean(err ** 2, axis=0))
    true_bias = np.array([e.bias_g for e in sim.errors])
    est_bias = state["x"][0, meth._b0:].reshape(-1, 3)
    assert np.abs(est_bias - true_bias).max() < 0.006          # measured 0.9 mg of up to 27 mg
    # measured 0.23 vs 1.7 deg (seed-dependent): estimating the biases must cut the worst error several-fold
    assert rmse[True].max() < 0.6 and rmse[False].max() > 1.0 and rmse[False].max() > 4 * rmse[True].max(), rmse


def test_rts_smoother_improves_offline_and_ends_on_the_filter(arm_swing):
    model, sim = arm_swing
    rec = sim.recording
    valid = np.ones(rec.f_g.shape[:2], bool)
    meth = ModelBasedMethod(model)
    filt, _ = meth.step(meth.init_state(), rec.time_s, rec.f_g, valid)
    smooth = meth.smooth(rec.time_s, rec.f_g, valid)
    np.testing.assert_array_equal(smooth.q_rad[-1], filt.q_rad[-1])          # RTS: the last frame is the filter's
    k = meth.policy.startup_frames - 1       # frames of the start-up bank keep their filtered values
    np.testing.assert_array_equal(smooth.q_rad[:k], filt.q_rad[:k])
    rf = np.sqrt(np.mean((filt.q_rad - sim.truth.q_rad) ** 2, axis=0))
    rs = np.sqrt(np.mean((smooth.q_rad - sim.truth.q_rad) ** 2, axis=0))
    assert np.all(rs < rf) and np.all(smooth.sd_rad[100:-1] < filt.sd_rad[100:-1])


def test_auto_leaves_large_models_to_the_closed_form_methods():
    """The model-based filter's cost grows with the cube of its state: on the 27-DOF fullbody `auto` still
    picks the closed-form chain method, while `model` is available there on request (MODEL_MAX_DOF, lifted
    to 30 by its compiled kernels)."""
    from accmocap.capture.methods import MODEL_MAX_DOF, METHODS, default_method
    body = load_model("fullbody")
    assert body.ndof <= MODEL_MAX_DOF and default_method(body) == "gravity"
    assert METHODS["model"][2](body)
