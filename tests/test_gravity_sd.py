"""The gravity method's sd with its motion and mounting terms (issue 11: never falsely confident),
and the ``hybrid`` method.  Every check is against the simulator's truth, not the code's own sd."""

from __future__ import annotations

import numpy as np
import pytest

from accmocap import CapturePipeline, ErrorModel, PiecewiseStaticMotion, load_model, make_motion, simulate
from accmocap.angles import FLAG_DISAGREE
from accmocap.errors import MethodError
from accmocap.methods.gravity import GravityMethod
from accmocap.model.body import BodyModel
from accmocap.simulate import IDEAL

ARM = load_model("arm")


def _coverage(q, sd, truth):
    err = np.angle(np.exp(1j * (q - truth)))
    ok = np.isfinite(err) & np.isfinite(sd)
    return float(np.mean(np.abs(err[ok]) <= 1.96 * sd[ok]))


def _rmse_deg(q, truth):
    err = np.degrees(np.angle(np.exp(1j * (q - truth))))
    return np.sqrt(np.nanmean(err ** 2, axis=0))


@pytest.fixture(scope="module")
def swing():
    """The arm swing with noise only: gravity's error is the motion acceleration it takes for tilt."""
    errs = ErrorModel(noise_mg=3.0, bias_mg=0, scale_pct=0, misalign_deg=0, attach_deg=0, range_g=0, adc_bits=0)
    return simulate(ARM, make_motion("arm-swing", ARM), duration_s=10.0, rate_hz=100.0, errors=errs, seed=4)


def test_motion_term_makes_the_sd_cover_the_motion_error(swing):
    noise = {u: np.eye(3) * 3e-3 ** 2 for u in ARM.unit_names}
    plain = CapturePipeline(ARM, method="gravity", noise_cov_g2=noise, motion_tau_s=0.0,
                            mounting_sd_deg=0.0).run(swing.recording)
    honest = CapturePipeline(ARM, method="gravity", noise_cov_g2=noise, mounting_sd_deg=0.0).run(swing.recording)
    assert np.array_equal(plain.angles.q_rad, honest.angles.q_rad)          # the angles do not change
    assert _rmse_deg(plain.angles.q_rad, swing.truth.q_rad).max() > 5.0      # the motion error is real
    assert _coverage(plain.angles.q_rad, plain.angles.sd_rad, swing.truth.q_rad) < 0.5
    assert _coverage(honest.angles.q_rad, honest.angles.sd_rad, swing.truth.q_rad) > 0.9


def test_at_rest_with_noise_only_the_motion_term_adds_almost_nothing():
    poses = np.radians([[20.0, 10.0, 40.0], [70.0, -30.0, 90.0]])
    errs = ErrorModel(noise_mg=4.0, bias_mg=0, scale_pct=0, misalign_deg=0, attach_deg=0, range_g=0, adc_bits=0)
    sim = simulate(ARM, PiecewiseStaticMotion(poses, 5.0), rate_hz=100.0, errors=errs, seed=2)
    noise = {u: np.eye(3) * 4e-3 ** 2 for u in ARM.unit_names}
    a = CapturePipeline(ARM, method="gravity", noise_cov_g2=noise, motion_tau_s=0.0, mounting_sd_deg=0.0).run(sim.recording)
    b = CapturePipeline(ARM, method="gravity", noise_cov_g2=noise, mounting_sd_deg=0.0).run(sim.recording)
    ratio = np.median(b.angles.sd_rad / a.angles.sd_rad, axis=0)
    assert np.all(ratio >= 1.0) and np.all(ratio < 1.3), ratio


def test_mounting_prior_covers_mounting_errors():
    """Units strapped on up to +-3 deg off (uniform per axis, sd 1.7 deg), at rest, 24 poses x 3 seeds:
    noise alone covers few errors; the 2 deg mounting prior covers about 95 %.  The rotational term is
    off in both: the simulator's poses jump without any acceleration, every 0.5 s, and the term reads
    each jump as a rotation (its low-pass rings for about half a second), which would hide the prior."""
    rng = np.random.default_rng(0)
    poses = np.radians(rng.uniform(-60, 60, (24, 3)))
    errs = ErrorModel(noise_mg=2.0, bias_mg=0, scale_pct=0, misalign_deg=0, attach_deg=3.0, range_g=0, adc_bits=0)
    covs = {"plain": [], "prior": []}
    for seed in range(3):
        sim = simulate(ARM, PiecewiseStaticMotion(poses, 0.5), rate_hz=50.0, errors=errs, seed=seed)
        for key, opts in (("plain", dict(mounting_sd_deg=0.0, rotation_cutoff_hz=0.0)),
                          ("prior", dict(rotation_cutoff_hz=0.0))):
            r = CapturePipeline(ARM, method="gravity", **opts).run(sim.recording)
            covs[key].append(_coverage(r.angles.q_rad, r.angles.sd_rad, sim.truth.q_rad))
    assert np.mean(covs["plain"]) < 0.6, covs
    assert 0.88 < np.mean(covs["prior"]) < 0.995, covs


def test_chunked_equals_whole_bit_for_bit(swing):
    m = GravityMethod(ARM)
    t, f = swing.recording.time_s, swing.recording.f_g
    valid = np.ones(f.shape[:2], bool)
    whole, _ = m.step(m.init_state(), t, f, valid)
    st, parts = m.init_state(), []
    cuts = [0, 1, 2, 7, 100, 333, 334, len(t)]
    for a, b in zip(cuts[:-1], cuts[1:]):
        out, st = m.step(st, t[a:b], f[a:b], valid[a:b])
        parts.append(out.sd_rad)
    assert np.array_equal(np.concatenate(parts), whole.sd_rad)


@pytest.mark.parametrize("opt, value", [("motion_tau_s", -1.0), ("mounting_sd_deg", float("nan")),
                                        ("rotation_cutoff_hz", -2.0)])
def test_bad_options_are_refused_by_name(opt, value):
    with pytest.raises(MethodError, match=opt):
        GravityMethod(ARM, **{opt: value})


def test_hybrid_takes_the_filter_in_a_fast_swing_and_gravity_at_rest(swing):
    grav = CapturePipeline(ARM, method="gravity").run(swing.recording)
    hyb = CapturePipeline(ARM, method="hybrid").run(swing.recording)
    # the motion gravity cannot see: the filter explains it, and is far more accurate
    assert _rmse_deg(hyb.angles.q_rad, swing.truth.q_rad).max() < 0.5 * _rmse_deg(grav.angles.q_rad,
                                                                                  swing.truth.q_rad).max()
    poses = np.radians([[20.0, 10.0, 40.0], [70.0, -30.0, 90.0]])
    sim = simulate(ARM, PiecewiseStaticMotion(poses, 3.0), rate_hz=100.0,
                   errors=ErrorModel(noise_mg=3.0, bias_mg=0, scale_pct=0, misalign_deg=0, range_g=0, adc_bits=0), seed=1)
    g = CapturePipeline(ARM, method="gravity").run(sim.recording)
    h = CapturePipeline(ARM, method="hybrid").run(sim.recording)
    same = np.all(h.angles.q_rad == g.angles.q_rad, axis=1)
    assert same.mean() > 0.95                # at rest nothing is left for the filter to explain


def test_hybrid_flags_where_the_filter_and_gravity_disagree(swing):
    """A filter told the wrong geometry (an upper arm twice as long) disagrees with gravity somewhere in
    the swing; those joints say so, and the output there is gravity's."""
    d = ARM.to_dict()
    for j in d["joints"]:
        if j["name"] == "elbow":
            j["origin"] = [2 * x for x in j["origin"]]
    wrong = BodyModel.build("arm_wrong", d["joints"], d["units"])
    h = CapturePipeline(wrong, method="hybrid").run(swing.recording)
    g = CapturePipeline(wrong, method="gravity").run(swing.recording)
    fl = np.stack([h.angles.extra[f"{j.name}_flags"] for j in wrong.joints], 1)
    dis = (fl & FLAG_DISAGREE).any(axis=1)
    assert dis.any()
    assert np.array_equal(h.angles.q_rad[dis], g.angles.q_rad[dis])


def test_hybrid_chunked_equals_whole(swing):
    from accmocap.capture.methods import make_method
    m = make_method("hybrid", ARM)
    t, f = swing.recording.time_s[:300], swing.recording.f_g[:300]
    valid = np.ones(f.shape[:2], bool)
    whole, _ = m.step(m.init_state(), t, f, valid)
    st, parts = m.init_state(), []
    for a, b in ((0, 1), (1, 50), (50, 51), (51, 300)):
        out, st = m.step(st, t[a:b], f[a:b], valid[a:b])
        parts.append(out.q_rad)
    assert np.array_equal(np.concatenate(parts), whole.q_rad, equal_nan=True)


def test_ideal_static_readings_give_the_truth():
    poses = np.radians([[30.0, 20.0, 50.0]])
    sim = simulate(ARM, PiecewiseStaticMotion(poses, 1.0), rate_hz=100.0, errors=IDEAL, seed=0)
    r = CapturePipeline(ARM, method="gravity").run(sim.recording)
    assert np.max(np.abs(r.angles.q_rad - sim.truth.q_rad)) < 1e-9


def _hinge_swing(freq_hz, noise_mg=3.0, seed=3):
    """One hinge about a horizontal axis, its unit 0.3 m below: a pendulum swung at ``freq_hz``."""
    from accmocap.simulate.motions import SinusoidMotion
    m = BodyModel.build("hinge", [{"name": "j", "parent": "world", "segment": "s", "axes": "x", "origin": [0, 0, 0]}],
                        [{"name": "u", "segment": "s", "position": [0, -0.3, 0]}])
    errs = ErrorModel(noise_mg=noise_mg, bias_mg=0, scale_pct=0, misalign_deg=0, attach_deg=0, range_g=0, adc_bits=0)
    motion = SinusoidMotion(np.radians([0.0]), np.radians([30.0]), [freq_hz], [0.0], default_duration_s=10.0)
    return m, simulate(m, motion, duration_s=10.0, rate_hz=100.0, errors=errs, seed=seed)


def test_rotation_term_covers_the_tangential_acceleration():
    """A hinge swung at 0.5 Hz: its tangential acceleration lies across gravity, so ``|f| - 1`` does not
    show it and the sd without the rotational term covers under half the errors.  With it the sd is
    about the error's size (a sinusoidal error of rms s stays within 1.41 s, so nearly all are inside
    +-1.96 sd), and not much wider: its median is below twice the RMSE (the truth's errors decide)."""
    m, sim = _hinge_swing(0.5)
    noise = {"u": np.eye(3) * 3e-3 ** 2}
    cov, sd = {}, {}
    for key, opts in (("without", dict(rotation_cutoff_hz=0.0)), ("with", {})):
        r = CapturePipeline(m, method="gravity", noise_cov_g2=noise, mounting_sd_deg=0.0, **opts).run(sim.recording)
        cov[key] = _coverage(r.angles.q_rad, r.angles.sd_rad, sim.truth.q_rad)
        sd[key] = float(np.degrees(np.median(r.angles.sd_rad)))
    rmse = _rmse_deg(r.angles.q_rad, sim.truth.q_rad).max()
    assert rmse > 3.0                                                       # the motion error is real
    assert cov["without"] < 0.6 and cov["with"] > 0.9, cov
    assert sd["with"] < 2.0 * rmse, (sd, rmse)


def test_rotation_filter_noise_gain_matches_monte_carlo():
    """The white-noise gain the rotational term subtracts (``sum h^2``) against the variance of white
    noise run through the same filter (2e5 samples: the estimate's relative sd is about 1 %)."""
    from scipy.signal import sosfilt
    from accmocap.methods.gravity import _rotation_filter
    sos, _, gain2 = _rotation_filter(0.01, 2.0)
    x = np.random.default_rng(0).standard_normal(200_000)
    y = sosfilt(sos, x)[5000:]
    assert abs(np.var(y) / gain2 - 1.0) < 0.05


def test_rotation_filter_start_gives_zero_on_a_constant_direction():
    """At rest on one pose with ideal readings the rotational term adds nothing (the filter starts at
    rest on the first direction), so the sd is the noise's and the mounting prior's alone."""
    poses = np.radians([[30.0, 20.0, 50.0]])
    sim = simulate(ARM, PiecewiseStaticMotion(poses, 2.0), rate_hz=100.0, errors=IDEAL, seed=0)
    a = CapturePipeline(ARM, method="gravity", rotation_cutoff_hz=0.0).run(sim.recording)
    b = CapturePipeline(ARM, method="gravity").run(sim.recording)
    assert np.allclose(a.angles.sd_rad, b.angles.sd_rad, rtol=1e-9, atol=0)
