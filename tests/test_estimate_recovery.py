"""The model-based estimator at discontinuities: pose jumps, time gaps, the start-up at rest."""

from dataclasses import replace

import numpy as np
import pytest

from accmocap.angles import FLAG_AMBIGUOUS, FLAG_SINGULAR
from accmocap.capture import CapturePipeline
from accmocap.estimate import EstimatorError, ModelBasedMethod
from accmocap.experiments.fig6 import FIXTURE_POSES_DEG
from accmocap.io.tables import Recording
from accmocap.model import load_model
from accmocap.simulate import IDEAL, PiecewiseStaticMotion, SinusoidMotion, StaticMotion, simulate
from accmocap import make_motion

NOISE_ONLY = replace(IDEAL, noise_mg=5.0)
JUMP_POSES_DEG = [[30, 20], [-40, 60], [10, -30], [45, 120]]


def _wrapped_deg(a_rad, b_rad):
    return np.abs((np.degrees(a_rad - b_rad) + 180.0) % 360.0 - 180.0)


def _run(model, rec, **options):
    meth = ModelBasedMethod(model, **options)
    valid = np.ones(rec.f_g.shape[:2], bool)
    return meth.step(meth.init_state(), rec.time_s, rec.f_g, valid)


@pytest.mark.parametrize("poses", [JUMP_POSES_DEG, FIXTURE_POSES_DEG], ids=["4 poses", "fig6 fixture poses"])
def test_recovers_from_instant_pose_jumps(poses):
    model = load_model("link2dof")
    hold = 1.5
    sim = simulate(model, PiecewiseStaticMotion(np.radians(poses), hold), rate_hz=100.0, errors=NOISE_ONLY, seed=0)
    out, state = _run(model, sim.recording)
    err = _wrapped_deg(out.q_rad, sim.truth.q_rad)
    per = int(hold * 100)
    for p in range(len(poses)):
        settled = err[p * per + per // 2:(p + 1) * per]      # the second half of every hold
        assert settled.max() < 2.0, (p, poses[p], settled.max())   # before the fix: 180 deg off on one pose
    # every jump restarted the filter, and the restarted frames say so
    flags = out.joint_flags[:, 0]
    for p in range(1, len(poses)):
        after = flags[p * per:p * per + 30]
        assert np.any(after & FLAG_AMBIGUOUS), p
    assert not np.any(flags[:per] & FLAG_AMBIGUOUS)          # the first start-up is not a restart
    assert state["restarts"] >= len(poses) - 1


def test_restarts_after_a_long_gap():
    arm = load_model("arm")
    sim = simulate(arm, make_motion("arm-swing", arm), duration_s=8.0, rate_hz=100.0, errors=NOISE_ONLY, seed=1)
    rec = sim.recording
    keep = np.r_[0:317, 517:800]                              # 2 s of frames dropped during the swing
    gap = Recording(rec.time_s[keep], rec.f_g[keep], rec.unit_names)
    res = CapturePipeline(arm, method="model").run(gap)
    err = _wrapped_deg(res.angles.q_rad, sim.truth.q_rad[keep])
    assert err[317 + 100:].max() < 2.0, err[317 + 100:].max(axis=0)   # before the fix: 180 deg off
    assert res.angles.extra["shoulder_flags"][317] & FLAG_AMBIGUOUS
    assert not np.any(res.angles.extra["shoulder_flags"][:317] & FLAG_AMBIGUOUS)


def test_short_gap_is_bridged_without_restart():
    arm = load_model("arm")
    sim = simulate(arm, make_motion("arm-swing", arm), duration_s=4.0, rate_hz=100.0, errors=NOISE_ONLY, seed=1)
    rec = sim.recording
    keep = np.r_[0:200, 210:400]                              # 0.1 s dropped: the prediction bridges it
    out, state = _run(arm, Recording(rec.time_s[keep], rec.f_g[keep], rec.unit_names))
    assert state["restarts"] == 0
    assert _wrapped_deg(out.q_rad, sim.truth.q_rad[keep])[200:].max() < 1.5


def test_chunked_equals_batch_through_restarts():
    model = load_model("link2dof")
    sim = simulate(model, PiecewiseStaticMotion(np.radians(JUMP_POSES_DEG), 0.8), rate_hz=100.0,
                   errors=NOISE_ONLY, seed=0)
    rec = sim.recording
    keep = np.r_[0:150, 200:len(rec)]                         # a gap as well
    rec = Recording(rec.time_s[keep], rec.f_g[keep], rec.unit_names)
    pipe = CapturePipeline(model, method="model")
    batch = pipe.run(rec).angles
    assert np.any(batch.extra["joint_flags"] & FLAG_AMBIGUOUS)
    for size in (1, 23):
        chunked = pipe.run(rec, chunk_size=size).angles
        np.testing.assert_allclose(chunked.q_rad, batch.q_rad, rtol=0, atol=1e-12)
        np.testing.assert_allclose(chunked.sd_rad, batch.sd_rad, rtol=0, atol=1e-12)
        for k in batch.extra:
            np.testing.assert_array_equal(chunked.extra[k], batch.extra[k])


def test_smoother_runs_through_restarts():
    model = load_model("link2dof")
    sim = simulate(model, PiecewiseStaticMotion(np.radians(JUMP_POSES_DEG), 1.5), rate_hz=100.0,
                   errors=NOISE_ONLY, seed=0)
    rec = sim.recording
    meth = ModelBasedMethod(model)
    sm = meth.smooth(rec.time_s, rec.f_g)
    err = _wrapped_deg(sm.q_rad, sim.truth.q_rad)
    for p in range(len(JUMP_POSES_DEG)):
        assert err[p * 150 + 75:(p + 1) * 150].max() < 2.0, p


def test_startup_at_rest_is_the_closed_form_solution():
    arm = load_model("arm")
    q_true = np.radians([30.0, 20.0, 60.0])
    sim = simulate(arm, StaticMotion(q_true), duration_s=0.5, rate_hz=100.0, errors=IDEAL, seed=0)
    res = CapturePipeline(arm, method="model").run(sim.recording)
    err = np.degrees(np.abs(res.angles.q_rad - q_true))
    assert err[:25].max() < 1e-6, err[:25].max(axis=0)       # before: 2.75 deg on the first frames
    assert err.max() < 0.1


def test_startup_sd_covers_a_moving_first_frame():
    """The first frame of a fast motion: one frame cannot tell the rate, and the sd must say so."""
    arm = load_model("arm")
    motion = SinusoidMotion(np.radians([20.0, 10.0, 70.0]), np.radians([15.0, 10.0, 50.0]),
                            np.array([0.6, 0.9, 0.8]), np.array([0.0, 0.0, 0.0]))
    qd0 = np.degrees(motion.evaluate(np.zeros(1))[1][0])
    assert abs(qd0[2]) > 200                                  # the elbow starts at > 200 deg/s
    errs, sds = [], []
    for seed in range(3):
        sim = simulate(arm, motion, duration_s=0.3, rate_hz=100.0, errors=NOISE_ONLY, seed=seed)
        out, _ = _run(arm, sim.recording)
        errs.append(np.degrees(np.abs(out.q_rad[0] - sim.truth.q_rad[0])))
        sds.append(np.degrees(out.sd_rad[0]))
    errs, sds = np.array(errs), np.array(sds)
    assert np.all(errs < 3 * sds), (errs, sds)                # before: 5-6 sd off


def test_recovery_option_errors():
    arm = load_model("arm")
    with pytest.raises(EstimatorError, match="recover_frames"):
        ModelBasedMethod(arm, recover_frames=-1)
    with pytest.raises(EstimatorError, match="recover_p"):
        ModelBasedMethod(arm, recover_p=2.0)
    with pytest.raises(EstimatorError, match="gap_frames"):
        ModelBasedMethod(arm, gap_frames=-3)


def test_recovery_off_keeps_the_old_behaviour():
    model = load_model("link2dof")
    sim = simulate(model, PiecewiseStaticMotion(np.radians(JUMP_POSES_DEG), 1.5), rate_hz=100.0,
                   errors=NOISE_ONLY, seed=0)
    out, state = _run(model, sim.recording, recover_frames=0, gap_frames=0, lockloss_frames=0)   # every restart trigger off
    assert state["restarts"] == 0
    assert not np.any(out.joint_flags & FLAG_AMBIGUOUS)
    assert np.any(out.joint_flags & FLAG_SINGULAR)            # the jumps still show as large sd


def test_checks_script_reports_the_start_at_rest(capsys):
    from accmocap.experiments import checks
    checks.static_start()
    lines = capsys.readouterr().out.splitlines()
    off = [ln for ln in lines if " off:" in ln][0]
    on = [ln for ln in lines if " on :" in ln][0]
    assert "first 25 frames 0.0000 deg" in on
    # with the features off it was 2.75 deg until the first frame became a MAP update and the
    # cubature innovation was taken about h(x) (tests/test_estimate_lownoise.py): exact now too
    assert float(off.split("first 25 frames ")[1].split(" deg")[0]) < 1e-3
