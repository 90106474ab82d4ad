"""The model-based method with gyroscopes (estimate/model_method.py, "Gyroscopes" in docs/model-based.md):
the gyroscope measurement model through the kinematics, bias states, vertical DOFs with an honest sd."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from accmocap import ErrorModel, load_model, make_motion, simulate
from accmocap.angles.solve import FLAG_SINGULAR
from accmocap.capture.pipeline import CapturePipeline
from accmocap.estimate import ModelBasedMethod
from accmocap.estimate.fastmodel import SpecificForceModel
from accmocap.estimate.params import EstimatorError
from accmocap.kinematics.forward import forward_kinematics
from accmocap.model.body import BodyModel
from accmocap.simulate.gyro import GyroErrorModel

ACC = ErrorModel(bias_mg=0, scale_pct=0, misalign_deg=0)   # calibrated accelerometer: noise and ADC only


class _Sines:
    """q_i = A_i sin(2 pi f_i t) + c_i, analytic derivatives."""

    def __init__(self, amp, freq, offset):
        self.a, self.f, self.c = (np.asarray(x, float) for x in (amp, freq, offset))
        self.ndof, self.default_duration_s = len(self.a), 30.0

    def root(self, t):
        return None

    def evaluate(self, t):
        t = np.atleast_1d(np.asarray(t, float))[:, None]
        w = 2 * np.pi * self.f
        return (self.a * np.sin(w * t) + self.c, self.a * w * np.cos(w * t), -self.a * w * w * np.sin(w * t))


def _yaw_model():
    """A turntable about the vertical (y up) carrying an arm on a horizontal hinge: gravity cannot see the yaw."""
    return BodyModel.build("yaw_arm", [
        {"name": "yaw", "parent": "world", "segment": "base", "origin": [0, 0, 0], "axes": "y", "limits": [[-180, 180]]},
        {"name": "elbow", "parent": "base", "segment": "arm", "origin": [0.1, 0, 0], "axes": "z", "limits": [[-170, 170]]}],
        [{"name": "B", "segment": "base", "position": [0.05, 0, 0]},
         {"name": "A", "segment": "arm", "position": [0.2, 0, 0]}])


def _err_deg(q, q_true):
    return np.degrees((q - q_true + np.pi) % (2 * np.pi) - np.pi)


def _run(model, rec, **opts):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = ModelBasedMethod(model, **opts)
        return m.step(m.init_state(), rec.time_s, rec.f_g, np.ones(rec.f_g.shape[:2], bool),
                      omega_radps=rec.omega_radps)


@pytest.fixture(scope="module")
def arm_gyro():
    model = load_model("arm")
    sim = simulate(model, make_motion("arm-swing", model), duration_s=30, rate_hz=100, errors=ACC,
                   gyro=GyroErrorModel(), seed=1)
    return model, sim


@pytest.mark.parametrize("which", ["arm", "yaw"])
def test_gyro_reading_is_the_derivative_of_the_units_orientation(which):
    """omega_unit from the chain (SpecificForceModel.with_gyro) against central differences of the
    units' orientation from the forward kinematics at q(t +- h): R^T dR/dt = S(omega), 1e-6 rad/s."""
    model = load_model("arm") if which == "arm" else _yaw_model()
    motion = make_motion("arm-swing", model) if which == "arm" else _Sines([1.0, 0.8], [0.3, 0.7], [0.3, 0.2])
    t = np.linspace(0.3, 4.0, 23)
    h = 1e-5
    q, qd, qdd = motion.evaluate(t)
    _, w = SpecificForceModel(model).with_gyro(q, qd, qdd)
    Rs = []
    for dt in (-h, h):
        segs = forward_kinematics(model, motion.evaluate(t + dt)[0])
        Rs.append(np.stack([segs[u.segment].R_world_segment @ u.R_segment_unit for u in model.units], axis=1))
    R0 = np.stack([forward_kinematics(model, q)[u.segment].R_world_segment @ u.R_segment_unit
                   for u in model.units], axis=1)
    S = np.swapaxes(R0, -1, -2) @ (Rs[1] - Rs[0]) / (2 * h)              # (N, K, 3, 3) = S(omega_unit)
    fd = np.stack([S[..., 2, 1], S[..., 0, 2], S[..., 1, 0]], axis=-1)
    assert np.abs(w).max() > 1.0                                         # the test moves (rad/s)
    np.testing.assert_allclose(w, fd, rtol=0, atol=1e-6)


def test_gyroscopes_make_the_arm_more_accurate_with_an_honest_sd(arm_gyro):
    """Arm swing, 30 s at 100 Hz, uncalibrated gyroscopes (the simulator's defaults: bias up to 1 deg/s,
    1 % scale, 0.5 deg axis errors, 0.1 deg/s noise) against the simulator's truth, after 3 s."""
    model, sim = arm_gyro
    rec, tq = sim.recording, sim.truth.q_rad
    acc, _ = _run(model, rec, use_gyro=False)
    gyr, st = _run(model, rec)
    e_acc = _err_deg(acc.q_rad, tq)[300:]
    e_gyr = _err_deg(gyr.q_rad, tq)[300:]
    rms_acc = np.sqrt(np.mean(e_acc ** 2, axis=0))
    rms_gyr = np.sqrt(np.mean(e_gyr ** 2, axis=0))
    # measured (seed 1): accelerometers only 0.082 0.193 0.124 deg, with gyroscopes 0.050 0.092 0.095 deg
    assert np.all(rms_gyr < 0.9 * rms_acc), (rms_gyr, rms_acc)
    inside = (np.abs(e_gyr) < 2 * np.degrees(gyr.sd_rad[300:])).mean(axis=0)
    # Gaussian: 95.4 % inside 2 sd; measured 0.979-0.997 over the three DOFs (2700 strongly correlated
    # samples, a few dozen independent ones): below 0.9 the sd is too small
    assert np.all(inside > 0.90), inside
    assert list(st["gyro_units"]) == [0, 1, 2, 3]


def test_gyro_biases_are_estimated(arm_gyro):
    """The bias states converge toward the simulator's bias (constant part, up to 1 deg/s per axis):
    their error is smaller than the bias itself overall."""
    model, sim = arm_gyro
    _, st = _run(model, sim.recording)
    m = ModelBasedMethod(model)
    v = m._gyro_variant((0, 1, 2, 3))
    b_est = np.degrees(st["x"][0, v._g0:v._g1]).reshape(4, 3)
    b_true = np.degrees(np.array([g.bias_radps for g in sim.gyro_errors]))
    assert np.sqrt(np.mean((b_est - b_true) ** 2)) < 0.5 * np.sqrt(np.mean(b_true ** 2)), (b_est, b_true)


def test_vertical_dof_is_reported_with_a_growing_sd():
    """A turntable yaw (gravity cannot see it): without gyroscopes NaN; with them the rotation since the
    start, its sd growing with time as the bias drift allows, and covering its error."""
    model = _yaw_model()
    sim = simulate(model, _Sines([1.0, 0.8], [0.15, 0.4], [0.3, 0.2]), duration_s=60, rate_hz=100, errors=ACC,
                   gyro=GyroErrorModel(), seed=3)
    rec = sim.recording
    tq = sim.truth.q_rad.copy()
    tq[:, 0] -= tq[0, 0]                                   # the rotation since the start
    acc, _ = _run(model, rec, use_gyro=False)
    assert np.isnan(acc.q_rad[:, 0]).all()
    out, _ = _run(model, rec)
    assert np.isfinite(out.q_rad).all()
    sd = np.degrees(out.sd_rad[:, 0])
    e = _err_deg(out.q_rad[:, 0], tq[:, 0])
    # measured: mean sd 1.39, 5.00, 11.2, 22.5 deg over 0-5, 5-15, 15-30, 30-60 s (the floor of
    # gyro_heading_drift_dps = 0.5 deg/s from 3 s on; the filter's own 0.84 ... 2.97); error rms 0.52 ... 2.81 deg
    assert sd[1000:1500].mean() < sd[3000:3500].mean() < sd[5500:].mean()
    assert (np.abs(e) < 2 * sd).mean() > 0.9
    # the filter's own sd grows too, without the floor: 0.84 ... 2.97 deg
    own, _ = _run(model, rec, gyro_heading_drift_dps=0.0)
    sd_own = np.degrees(own.sd_rad[:, 0])
    assert sd_own[1000:1500].mean() < sd_own[3000:3500].mean() < sd_own[5500:].mean()
    assert (np.abs(_err_deg(own.q_rad[:, 0], tq[:, 0])) < 2 * sd_own).mean() > 0.9
    assert out.joint_flags[-1, 0] & FLAG_SINGULAR and not own.joint_flags[-1, 0] & FLAG_SINGULAR
    # with a large bias drift the sd passes singular_sd_deg and the joint is flagged
    loose, _ = _run(model, rec, gyro_bias_psd_dps2ps=1.0)
    assert np.degrees(loose.sd_rad[-1, 0]) > 5.0
    assert loose.joint_flags[-1, 0] & FLAG_SINGULAR


def test_free_root_with_gyroscopes():
    """The free-root walk of test_free_root.py (pelvis yzx free, hip, knee; calibrated low-cost
    accelerometers) with uncalibrated gyroscopes: the pelvis tilt and the translation are far more
    accurate, and the heading (about the vertical, NaN without gyroscopes) is reported with an sd
    that covers its error."""
    from test_free_root import NOISE, Walk, _model, _noise
    from accmocap import capture
    m = _model()
    sim = simulate(m, Walk(), duration_s=20.0, rate_hz=100.0, errors=NOISE, seed=1, gyro=GyroErrorModel())
    tq = sim.truth.q_rad.copy()
    tq[:, 0] -= tq[0, 0]
    p_true, _ = Walk().root(sim.recording.time_s)
    res = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for use in (False, True):
            res[use] = capture(m, sim.recording, method="model", noise_cov_g2=_noise(m), use_gyro=use).angles
    e = {u: _err_deg(r.q_rad, tq)[300:] for u, r in res.items()}
    rms = {u: np.sqrt(np.mean(v[:, 1:] ** 2, axis=0)) for u, v in e.items()}
    # measured: pelvis tilt 1.82, 2.21 deg without, 0.10, 0.18 with; hip and knee 0.48-0.79 -> 0.14-0.23
    assert np.all(rms[True] < 0.5 * rms[False]), rms
    assert np.isnan(res[False].q_rad[:, 0]).all() and np.isfinite(res[True].q_rad[:, 0]).all()
    # heading: rms 7.3 deg (the filter's own sd was 3.5 at 20 s; the drift floor makes it 10)
    inside = (np.abs(e[True][:, 0]) < 2 * np.degrees(res[True].sd_rad[300:, 0])).mean()
    assert inside > 0.9, inside
    tr = {u: np.column_stack([r.extra[c] for c in m.translation_names])[300:] for u, r in res.items()}
    p = p_true[300:] - p_true[300:].mean(axis=0)
    err_tr = {u: np.sqrt(np.mean((v - p) ** 2)) for u, v in tr.items()}
    # measured (rms over x, y, z, about the mean): 0.042 m without, 0.013 m with
    assert err_tr[True] < 0.6 * err_tr[False], err_tr


def test_chunked_equals_batch_with_gyroscopes_and_a_vertical_dof():
    model = _yaw_model()
    sim = simulate(model, _Sines([1.0, 0.8], [0.15, 0.4], [0.3, 0.2]), duration_s=3, rate_hz=100, errors=ACC,
                   gyro=GyroErrorModel(), seed=3)
    pipe = CapturePipeline(model, method="model", warn_unobservable=False)
    batch = pipe.run(sim.recording).angles
    chunked = pipe.run(sim.recording, chunk_size=37).angles
    np.testing.assert_allclose(chunked.q_rad, batch.q_rad, rtol=0, atol=1e-12)
    np.testing.assert_allclose(chunked.sd_rad, batch.sd_rad, rtol=0, atol=1e-12)
    assert np.isfinite(batch.q_rad).all()


def test_chunked_equals_batch_with_gyroscopes(arm_gyro):
    """The pipeline hands the gyroscope readings to the method in every chunk; chunks with the state
    carried over equal one chunk (1e-12), and the state is a plain dict of numpy arrays and numbers."""
    model, sim = arm_gyro
    rec = sim.recording.slice(0, 150)
    pipe = CapturePipeline(model, method="model")
    batch = pipe.run(rec).angles
    for size in (1, 37):
        chunked = pipe.run(rec, chunk_size=size).angles
        np.testing.assert_allclose(chunked.q_rad, batch.q_rad, rtol=0, atol=1e-12)
        np.testing.assert_allclose(chunked.sd_rad, batch.sd_rad, rtol=0, atol=1e-12)
    # the gyroscopes were used: the accelerometer-only run differs
    acc_only = CapturePipeline(model, method="model", use_gyro=False).run(rec).angles
    assert np.abs(acc_only.q_rad - batch.q_rad).max() > 1e-6
    _, st = _run(model, rec)
    for k, v in st.items():
        assert v is None or isinstance(v, (np.ndarray, int, float, bool, np.bool_, np.integer, np.floating)), (k, type(v))


def test_no_gyroscope_data_is_the_accelerometer_run_exactly(arm_gyro):
    """All-NaN gyroscope readings (no unit has one) give the accelerometer-only result bit for bit;
    NaN samples of one gyroscope leave that frame to its accelerometer (no NaN in the output)."""
    model, sim = arm_gyro
    rec = sim.recording.slice(0, 300)
    ref, _ = _run(model, rec, use_gyro=False)
    m = ModelBasedMethod(model)
    valid = np.ones(rec.f_g.shape[:2], bool)
    out, st = m.step(m.init_state(), rec.time_s, rec.f_g, valid, omega_radps=np.full(rec.f_g.shape, np.nan))
    np.testing.assert_array_equal(out.q_rad, ref.q_rad)
    np.testing.assert_array_equal(out.sd_rad, ref.sd_rad)
    assert "gyro_units" not in st
    om = rec.omega_radps.copy()
    om[100:200, 2] = np.nan
    out, _ = m.step(m.init_state(), rec.time_s, rec.f_g, valid, omega_radps=om)
    assert np.isfinite(out.q_rad).all() and np.isfinite(out.sd_rad).all()


def test_smoother_with_gyroscopes(arm_gyro):
    """The offline smoother takes the gyroscopes too and is at least as accurate as the filter."""
    model, sim = arm_gyro
    rec = sim.recording.slice(0, 1500)
    tq = sim.truth.q_rad[:1500]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = ModelBasedMethod(model)
        sm = m.smooth(rec.time_s, rec.f_g, omega_radps=rec.omega_radps)
        sm_acc = m.smooth(rec.time_s, rec.f_g)
    filt, _ = _run(model, rec)
    rms = lambda out: np.sqrt(np.mean(_err_deg(out.q_rad, tq)[300:] ** 2))   # noqa: E731
    assert rms(sm) <= rms(filt) and rms(sm) < rms(sm_acc), (rms(sm), rms(filt), rms(sm_acc))


@pytest.mark.parametrize("opt, value", [("gyro_noise_dps", -0.1), ("gyro_noise_dps", "x"), ("gyro_rate_error_pct", -1),
                                        ("init_gyro_bias_sd_dps", 0.0), ("gyro_bias_psd_dps2ps", np.nan),
                                        ("use_gyro", "yes"), ("estimate_gyro_bias", 1)])
def test_bad_gyro_options_name_the_option(opt, value):
    with pytest.raises(EstimatorError, match=opt):
        ModelBasedMethod(load_model("arm"), **{opt: value})


def test_bad_gyro_shape_names_the_argument():
    model = load_model("arm")
    m = ModelBasedMethod(model)
    with pytest.raises(EstimatorError, match="omega_radps"):
        m.step(m.init_state(), np.arange(3) * 0.01, np.zeros((3, 4, 3)), np.ones((3, 4), bool),
               omega_radps=np.zeros((3, 2, 3)))
