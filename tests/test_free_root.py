"""A free root's translation (issue 13 item 5): the model-based method estimates it from the units,
the closed-form methods report NaN.

The filter's translation is, by design (docs/model-based.md, "Free root translation"), the root
acceleration through a leaky double integration: where the filter's acceleration is right, the true
translation seen through the third-order high-pass ``H(s) = (tau s / (tau s + 1))^3`` started at the
first frame (equivalently: the true root acceleration through ``tau s / ((tau s + 1)(s + 1/tau)^2)``
from zero).  The checks are against the simulator's truth: that filtered truth, computed here with
scipy's ``lsim`` on the analytic root acceleration (independent of the filter's discretisation), for
the sd's coverage; and the raw truth, high-pass filtered with a zero-phase Butterworth, for how well
the oscillation itself is tracked."""

import warnings

import numpy as np
import pytest
from scipy import signal

from accmocap import capture, model_from_toml, simulate
from accmocap.capture.pipeline import CapturePipeline
from accmocap.errors import MethodError
from accmocap.estimate import ModelBasedMethod
from accmocap.simulate.errors import ErrorModel
from accmocap.simulate.motions import Motion

MODEL = '''
[[joints]]
name = "pelvis"
parent = "world"
segment = "pelvis"
origin = [0.0, 1.0, 0.0]
axes = "yzx"
limits = [[-180, 180], [-90, 90], [-180, 180]]
free = true

[[joints]]
name = "hip"
parent = "pelvis"
segment = "thigh"
origin = [0.1, -0.1, 0.0]
axes = "zx"
limits = [[-120, 120], [-60, 60]]

[[joints]]
name = "knee"
parent = "thigh"
segment = "shank"
origin = [0.0, -0.42, 0.0]
axes = "z"
limits = [[-150, 10]]

[[units]]
name = "p1"
segment = "pelvis"
position = [0.02, 0.0, 0.16]

[[units]]
name = "p2"
segment = "pelvis"
position = [0.02, 0.0, -0.16]

[[units]]
name = "p3"
segment = "pelvis"
position = [-0.12, 0.08, 0.0]

[[units]]
name = "t1"
segment = "thigh"
position = [0.04, -0.2, 0.05]

[[units]]
name = "s1"
segment = "shank"
position = [0.04, -0.2, 0.0]
'''

AMP_M = np.array([0.04, 0.05, 0.03])      # pelvis sway x, bob y (vertical), sway z: metres
FREQ_HZ = np.array([0.6, 1.2, 0.6])       # a walk: the bob at twice the sway's frequency
PHASE = np.array([0.0, 0.5, 1.5])
NOISE = ErrorModel(noise_mg=5, bias_mg=2, scale_pct=0.2, misalign_deg=0.2, range_g=8, adc_bits=12)
"""Calibrated low-cost units (the "realistic" condition of docs/model-based.md without the wobble)."""


def _ramp(t, t0=1.0, t1=3.0):
    """A quintic smoothstep from 0 (t <= t0) to 1 (t >= t1) and its first two derivatives: the
    recording starts at rest, as a capture does (the moving-root filter's start-up is the weak part,
    docs/model-based.md), and the walk fades in."""
    u = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    inside = (t > t0) & (t < t1)
    e = u ** 3 * (10 - 15 * u + 6 * u * u)
    de = np.where(inside, 30 * u * u * (1 - u) ** 2 / (t1 - t0), 0.0)
    dde = np.where(inside, 60 * u * (1 - u) * (1 - 2 * u) / (t1 - t0) ** 2, 0.0)
    return e, de, dde


def _faded(t, amp, w, ph):
    """``e(t) amp sin(w t + ph)`` and its first two derivatives (analytic), t (N, 1)."""
    e, de, dde = _ramp(t)
    s, c = amp * np.sin(w * t + ph), amp * w * np.cos(w * t + ph)
    return e * s, de * s + e * c, dde * s + 2 * de * c - e * w * w * s


class Walk(Motion):
    """Joint sinusoids plus a sinusoidal translation of the free root (analytic position and
    acceleration), faded in after a second at rest."""

    default_duration_s = 20.0
    MEAN = np.radians([0, 5, 3, 20, 5, -30])
    AMP = np.radians([0, 5, 4, 20, 5, 25])
    W = 2 * np.pi * np.array([0.3, 0.9, 0.7, 0.9, 0.6, 0.9])
    PH = np.array([0, 1, 2, 0.5, 1.5, 2.5])

    @property
    def ndof(self):
        return len(self.MEAN)

    def evaluate(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, float))[:, None]
        q, qd, qdd = _faded(t, self.AMP, self.W, self.PH)
        return self.MEAN + q, qd, qdd

    def root(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, float))[:, None]
        p, _, a = _faded(t, AMP_M, 2 * np.pi * FREQ_HZ, PHASE)
        return p, a


def _model():
    return model_from_toml(MODEL)


def _noise(m):
    return {u: np.eye(3) * 0.005 ** 2 for u in m.unit_names}


def _translation(table, m, sd=False):
    return np.column_stack([table.extra[c + ("_sd" if sd else "")] for c in m.translation_names])


SEEDS = (1, 3)
"""Two of the four seeds measured for docs/model-based.md: 3 is the worst on every figure asserted."""


@pytest.fixture(scope="module", params=SEEDS)
def walk_capture(request):
    m = _model()
    motion = Walk()
    sim = simulate(m, motion, duration_s=20.0, rate_hz=100.0, errors=NOISE, seed=request.param)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # the unobservable heading of the pelvis is announced
        res = capture(m, sim.recording, method="model", noise_cov_g2=_noise(m))
    return m, motion, sim, res


@pytest.fixture(scope="module")
def walk_sim():
    m = _model()
    return m, simulate(m, Walk(), duration_s=6.0, rate_hz=100.0, errors=NOISE, seed=1)


def test_translation_tracks_the_truth_through_its_documented_filter_with_an_honest_sd(walk_capture):
    m, motion, sim, res = walk_capture
    t = sim.recording.time_s
    est, sd = _translation(res.angles, m), _translation(res.angles, m, sd=True)
    assert np.isfinite(est).all() and (sd > 0).all()
    p_true, a_true = motion.root(t)
    tau = 2.0                                            # translation_tau_s, the default
    G = ([tau, 0.0], np.polymul([tau, 1.0], np.polymul([1.0, 1 / tau], [1.0, 1 / tau])))
    h = np.column_stack([signal.lsim(G, a_true[:, k], t)[1] for k in range(3)])
    late = t >= 3.0                                      # the walk has faded in
    err = est[late] - h[late]
    cover = (np.abs(err) <= 1.96 * sd[late]).mean(axis=0)
    # measured (x, y, z): seed 1 0.97, 1.00, 1.00; seed 3 0.82, 1.00, 0.96.  A loose band: the
    # horizontal errors are slow (a tilt of the body taken for an acceleration), so 17 s hold only a
    # few independent stretches; and the sd is not trivially wide: the vertical one (the bob, seen in
    # the magnitude of every reading) stays well below the bob's amplitude (measured 2.0 cm of 5)
    assert (cover >= 0.75).all(), cover
    assert sd[late, 1].mean() < 0.5 * AMP_M[1]
    # the oscillation itself, against the raw truth: the vertical bob is tracked (RMSE of the
    # high-passed error measured 0.35 cm on a 5 cm bob, 3.5 cm RMS: mostly the leak's gain and phase)
    b, a = signal.butter(4, 0.25, "highpass", fs=100.0)
    e_hp = signal.filtfilt(b, a, est - p_true, axis=0)[late]
    rmse = np.sqrt((e_hp ** 2).mean(axis=0))
    assert rmse[1] < 0.2 * AMP_M[1], rmse
    # the horizontal sway is not tracked (measured 1.6-4.6 cm on 3-4 cm amplitudes: the equivalence
    # of a horizontal acceleration and a tilt); what the prior buys is the pelvis tilt (measured
    # 1.2-2.6 deg RMSE; 7-23 deg, or lost, with the root acceleration a random walk)
    q_err = np.degrees(res.angles.q_rad - sim.truth.q_rad)[late][:, 1:3]
    assert np.sqrt((q_err ** 2).mean(axis=0)).max() < 5.0


def test_closed_form_methods_report_nan_and_no_sd_column(walk_sim):
    m, sim = walk_sim
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = capture(m, sim.recording.slice(0, 200), method="gravity")
    for c in m.translation_names:
        assert np.isnan(res.angles.extra[c]).all()
        assert c + "_sd" not in res.angles.extra
    # and the model method without the translation (estimate_translation=False): NaN as before
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = capture(m, sim.recording.slice(0, 60), method="model", noise_cov_g2=_noise(m),
                      estimate_translation=False)
    assert np.isnan(_translation(res.angles, m)).all()


@pytest.mark.parametrize("method", ["model", "hybrid"])
def test_chunked_run_equals_the_whole_run(walk_sim, method):
    m, sim = walk_sim
    rec = sim.recording.slice(0, 400)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipe = CapturePipeline(m, method=method, noise_cov_g2=_noise(m))
        whole = pipe.run(rec).angles
        parts = pipe.run(rec, chunk_size=37).angles
    for c in m.translation_names + [c + "_sd" for c in m.translation_names]:
        assert np.isfinite(whole.extra[c]).all()
        np.testing.assert_allclose(parts.extra[c], whole.extra[c], rtol=0, atol=1e-12)
    np.testing.assert_allclose(parts.q_rad, whole.q_rad, rtol=0, atol=1e-12, equal_nan=True)
    # the state stays a plain dict of numpy arrays and numbers
    state = pipe.init_state()
    _, state = pipe.step(state, rec.slice(0, 40))
    for k, v in state["method"].items() if method == "model" else state["method"]["m"].items():
        assert v is None or isinstance(v, (np.ndarray, int, float, bool, np.floating, np.integer, dict)), (k, type(v))


def test_the_smoother_reports_the_translation_too(walk_sim):
    m, sim = walk_sim
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = CapturePipeline(m, method="model", noise_cov_g2=_noise(m), smooth=True).run(sim.recording.slice(0, 150))
    assert np.isfinite(_translation(res.angles, m)).all() and (_translation(res.angles, m, sd=True) > 0).all()


@pytest.mark.parametrize("option, value", [("translation_tau_s", 0.0), ("translation_tau_s", -1.0),
                                           ("translation_tau_s", float("nan")), ("translation_tau_s", "1"),
                                           ("translation_tau_s", True), ("translation_sd_m", 0.0),
                                           ("root_return_tau_s", float("inf")), ("root_accel_tau_s", -0.1),
                                           ("estimate_translation", "yes")])
def test_bad_option_values_raise_a_method_error_naming_the_option(option, value):
    m = _model()
    with pytest.raises(MethodError, match=option) as info:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ModelBasedMethod(m, **{option: value})
    assert info.value.option == option
    with pytest.raises(MethodError, match=option):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            CapturePipeline(m, method="hybrid", **{option: value})


def test_a_restart_keeps_the_translation_and_chunks_still_equal_the_whole_run(walk_sim):
    """A 1 s gap restarts the filter (the prediction knows less than the start-up prior); the translation
    goes on from its own mean and covariance (not back to zero), and a chunked run still equals the whole."""
    from accmocap.io.tables import Recording
    m, sim = walk_sim
    r = sim.recording
    keep = np.r_[0:300, 400:600]
    rec = Recording(r.time_s[keep], r.f_g[keep], list(r.unit_names))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pipe = CapturePipeline(m, method="model", noise_cov_g2=_noise(m))
        whole = pipe.run(rec)
        parts = pipe.run(rec, chunk_size=41).angles
    assert whole.summary["resets"] >= 1
    tr, sd = _translation(whole.angles, m), _translation(whole.angles, m, sd=True)
    assert np.isfinite(tr).all() and (sd > 0).all()
    # carried over: the first frame after the gap starts from the prediction across it, not from zero
    # with the start-up's tiny variance
    assert (sd[300] > 10 * np.sqrt(1e-8)).all()
    for c in m.translation_names + [c + "_sd" for c in m.translation_names]:
        np.testing.assert_allclose(parts.extra[c], whole.angles.extra[c], rtol=0, atol=1e-12)
