"""A free root's translation (issue 13 item 5): the model-based method estimates it from the units,
the closed-form methods report NaN.

The filter's translation is, by design (docs/model-based.md, "Free root translation"), the true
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
from accmocap.simulate.motions import Motion, SinusoidMotion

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
position = [0.1, 0.05, 0.12]

[[units]]
name = "p2"
segment = "pelvis"
position = [-0.12, 0.0, -0.1]

[[units]]
name = "t1"
segment = "thigh"
position = [0.04, -0.2, 0.05]

[[units]]
name = "s1"
segment = "shank"
position = [0.04, -0.2, 0.0]
'''

AMP_M = np.array([0.05, 0.07, 0.04])      # pelvis sway x, bob y (vertical), sway z: metres
FREQ_HZ = np.array([0.9, 1.8, 0.9])       # a walk: the bob at twice the sway's frequency
PHASE = np.array([0.0, 0.5, 1.5])
NOISE = ErrorModel(noise_mg=5, bias_mg=2, scale_pct=0.2, misalign_deg=0.2, range_g=8, adc_bits=12)
"""Calibrated low-cost units (the "realistic" condition of docs/model-based.md without the wobble)."""


class Walk(Motion):
    """Joint sinusoids plus a sinusoidal translation of the free root (analytic position and acceleration)."""

    default_duration_s = 20.0

    def __init__(self):
        self.inner = SinusoidMotion(np.radians([0, 5, 3, 20, 5, -30]), np.radians([0, 5, 4, 20, 5, 25]),
                                    np.array([0.3, 0.9, 0.7, 0.9, 0.6, 0.9]), np.array([0, 1, 2, 0.5, 1.5, 2.5]))
        self.w = 2 * np.pi * FREQ_HZ

    @property
    def ndof(self):
        return self.inner.ndof

    def evaluate(self, t_s):
        return self.inner.evaluate(t_s)

    def root(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, float))[:, None]
        s = np.sin(self.w * t + PHASE)
        return AMP_M * s, -AMP_M * self.w ** 2 * s


def _model():
    return model_from_toml(MODEL)


def _noise(m):
    return {u: np.eye(3) * 0.005 ** 2 for u in m.unit_names}


def _translation(table, m, sd=False):
    return np.column_stack([table.extra[c + ("_sd" if sd else "")] for c in m.translation_names])


@pytest.fixture(scope="module")
def walk_capture():
    m = _model()
    motion = Walk()
    sim = simulate(m, motion, duration_s=20.0, rate_hz=100.0, errors=NOISE, seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # the unobservable heading of the pelvis is announced
        res = capture(m, sim.recording, method="model", noise_cov_g2=_noise(m))
    return m, motion, sim, res


def test_translation_tracks_the_truth_through_its_documented_filter_with_an_honest_sd(walk_capture):
    m, motion, sim, res = walk_capture
    t = sim.recording.time_s
    est, sd = _translation(res.angles, m), _translation(res.angles, m, sd=True)
    assert np.isfinite(est).all() and (sd > 0).all()
    p_true, a_true = motion.root(t)
    tau = 1.0                                            # translation_tau_s, the default
    G = ([tau, 0.0], np.polymul([tau, 1.0], np.polymul([1.0, 1 / tau], [1.0, 1 / tau])))
    h = np.column_stack([signal.lsim(G, a_true[:, k], t)[1] for k in range(3)])
    late = t >= 5 * tau                                  # the filter's start-up (bank, lock) is over
    err = est[late] - h[late]
    cover = (np.abs(err) <= 1.96 * sd[late]).mean(axis=0)
    # measured 0.95, 1.00, 0.95 (x, y, z).  A loose band: 0.80 leaves room for the errors' strong
    # correlation in time (a few independent stretches per second), and the sd is not trivially wide:
    # the vertical one (the bob, seen in the magnitude of every reading) stays well below its amplitude
    assert (cover >= 0.80).all(), cover
    assert sd[late, 1].mean() < 0.3 * AMP_M[1]
    # the oscillation itself, against the raw truth: the vertical bob is tracked (RMSE measured 1.4 cm
    # on a 7 cm, 4.9 cm RMS, bob: mostly the filter's gain and phase at 1.8 Hz, docs/model-based.md)
    b, a = signal.butter(4, 0.25, "highpass", fs=100.0)
    e_hp = signal.filtfilt(b, a, est - p_true, axis=0)[late]
    rmse = np.sqrt((e_hp ** 2).mean(axis=0))
    assert rmse[1] < 0.35 * AMP_M[1], rmse
    # the horizontal sway is confounded with a tilt of the whole body (the equivalence principle): not
    # tracked here (measured 4 cm RMSE on 4-5 cm amplitudes), and its sd says so (about 10 cm)
    assert (sd[late][:, [0, 2]].mean(axis=0) > rmse[[0, 2]]).all()


def test_closed_form_methods_report_nan_and_no_sd_column(walk_capture):
    m, _, sim, _ = walk_capture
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


def test_the_translation_states_leave_the_angles_as_the_moving_root_filter_has_them(walk_capture):
    """m, v, p enter no reading: the angles (and root acceleration) are those of the filter with
    moving_root=True and no translation, to rounding."""
    m, _, sim, res = walk_capture
    rec = sim.recording.slice(0, 300)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = capture(m, rec, method="model", noise_cov_g2=_noise(m)).angles
        b = capture(m, rec, method="model", noise_cov_g2=_noise(m), estimate_translation=False,
                    moving_root=True).angles
    np.testing.assert_allclose(a.q_rad, b.q_rad, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(a.sd_rad, b.sd_rad, atol=1e-9, equal_nan=True)


@pytest.mark.parametrize("method", ["model", "hybrid"])
def test_chunked_run_equals_the_whole_run(walk_capture, method):
    m, _, sim, _ = walk_capture
    rec = sim.recording.slice(0, 240)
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


def test_the_smoother_reports_the_translation_too(walk_capture):
    m, _, sim, _ = walk_capture
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = CapturePipeline(m, method="model", noise_cov_g2=_noise(m), smooth=True).run(sim.recording.slice(0, 150))
    assert np.isfinite(_translation(res.angles, m)).all() and (_translation(res.angles, m, sd=True) > 0).all()


@pytest.mark.parametrize("option, value", [("translation_tau_s", 0.0), ("translation_tau_s", -1.0),
                                           ("translation_tau_s", float("nan")), ("translation_tau_s", "1"),
                                           ("translation_tau_s", True), ("estimate_translation", "yes")])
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
