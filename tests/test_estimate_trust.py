"""The model-based estimator on data that does not fit it: bad samples, noise larger than assumed,
lock loss, and the closed-form monitor (issue 11)."""

from dataclasses import replace

import numpy as np
import pytest

from accmocap.angles import FLAG_DISAGREE, FLAG_RESET
from accmocap.methods.gravity import MethodOutput
from accmocap.capture import METHODS, STATUS_IMPLAUSIBLE, STATUS_MISSING, CapturePipeline
from accmocap.estimate import ModelBasedMethod
from accmocap.io.tables import Recording
from accmocap.model import load_model
from accmocap.motions import make_motion
from accmocap.simulate import IDEAL, PiecewiseStaticMotion, StaticMotion, simulate

ARM = load_model("arm")
NOISE = replace(IDEAL, noise_mg=5.0)


def _err_deg(q, truth):
    return np.abs((np.degrees(q - truth) + 180.0) % 360.0 - 180.0)


@pytest.fixture(scope="module")
def swing():
    return simulate(ARM, make_motion("arm-swing", ARM), duration_s=4.0, rate_hz=100.0, errors=NOISE, seed=0)


@pytest.mark.parametrize("method", sorted(k for k, v in METHODS.items()          # accelerometer-only methods
                                            if v[2](ARM) and not getattr(v[0], "needs_gyro", False)))
def test_one_bad_sample_costs_only_the_samples_around_it(swing, method):
    """A 50 g spike, a 1e300 and a NaN in one axis of one unit at t = 1 s (issue 11's done-when):
    the sample is marked in the unit status, no row has a NaN or an absurd angle with flags 0, and
    from 0.5 s after it the error is back within 2x of the clean run's (RMSE per DOF over the rest
    of the recording; + 0.02 deg for the rounding of an identical run)."""
    if getattr(METHODS[method][0], "needs_gyro", False):
        pytest.skip("this method needs gyroscope readings; the arm swing has none")
    rec = swing.recording
    clean = CapturePipeline(ARM, method=method).run(rec).angles
    e_clean = _err_deg(clean.q_rad, swing.truth.q_rad)
    i0 = 100
    after = slice(i0 + 50, None)
    rmse_clean = np.sqrt(np.mean(e_clean[after] ** 2, axis=0))
    for unit in range(len(ARM.units)):
        for value, bit in ((50.0, STATUS_IMPLAUSIBLE), (1e300, STATUS_IMPLAUSIBLE), (np.nan, STATUS_MISSING)):
            f = rec.f_g.copy()
            f[i0, unit, 0] = value
            res = CapturePipeline(ARM, method=method).run(Recording(rec.time_s, f, rec.unit_names)).angles
            status = res.extra[f"{ARM.unit_names[unit]}_status"]
            assert status[i0] & bit and np.count_nonzero(status) == 1, (unit, value)
            flags = np.stack([res.extra[f"{j.name}_flags"] for j in ARM.joints], axis=1)
            unflagged = (flags == 0).all(axis=1)
            q = res.q_rad
            absurd = ~np.isfinite(q) | (np.abs(q) > 2 * np.pi)
            assert not np.any(absurd.any(axis=1) & unflagged), (unit, value)
            e = _err_deg(q, swing.truth.q_rad)
            rmse = np.sqrt(np.mean(e[after] ** 2, axis=0))
            assert np.all(rmse <= 2.0 * rmse_clean + 0.02), (unit, value, rmse, rmse_clean)


def test_implausible_readings_are_marked_and_counted():
    pipe = CapturePipeline(ARM, method="gravity")
    f = np.zeros((5, 4, 3))
    f[:, :, 1] = -1.0
    f[1, 0] = [25.0, 0.0, 0.0]              # 25 g: no limb segment does that
    f[2, 1] = [1e300, 0.0, 0.0]             # overflows when squared: still marked
    f[3, 2] = [np.nan, 0.0, -1.0]
    f[4, 3] = [12.0, 12.0, 12.0]            # 20.8 g as a norm, every axis below 20 g
    st = pipe.unit_status(f)
    assert st[1, 0] == STATUS_IMPLAUSIBLE and st[2, 1] == STATUS_IMPLAUSIBLE and st[4, 3] == STATUS_IMPLAUSIBLE
    assert st[3, 2] == STATUS_MISSING
    assert np.count_nonzero(st) == 4
    assert CapturePipeline(ARM, method="gravity", plausible_g=np.inf).unit_status(f)[1, 0] == 0
    rec = Recording(np.arange(5) * 0.01, f, ARM.unit_names)
    summary = CapturePipeline(ARM, method="gravity").run(rec).summary
    assert summary["units_excluded"]["ua_near"]["implausible"] == 1
    assert summary["units_excluded"]["fa_far"]["implausible"] == 1


def test_adapted_noise_matches_the_true_noise():
    """Units 4x noisier than assumed (20 mg true, 5 mg assumed): covariance matching must find the
    variance ratio 16 (the simulator's truth) within 35 % (the estimate is an exponential mean over
    5 s, i.e. of serially correlated residuals, and part of each unit's noise is absorbed by the
    state; measured 0.3-26 % off on the four units of this recording),
    and the sd must cover the errors (>= 90 % inside +-1.96 sd; assumed noise alone gave ~50 %)."""
    sim = simulate(ARM, make_motion("arm-swing", ARM), duration_s=10.0, rate_hz=100.0,
                   errors=replace(IDEAL, noise_mg=20.0), seed=2)
    rec = sim.recording
    valid = np.ones(rec.f_g.shape[:2], bool)
    cov = {u: np.eye(3) * 0.005 ** 2 for u in ARM.unit_names}
    out = {}
    for adapt in (True, False):
        meth = ModelBasedMethod(ARM, noise_cov_g2=cov, adapt_noise=adapt)
        o, st = meth.step(meth.init_state(), rec.time_s, rec.f_g, valid)
        e = np.abs((o.q_rad - sim.truth.q_rad + np.pi) % (2 * np.pi) - np.pi)
        out[adapt] = (st["alpha"], float(np.mean(e[200:] <= 1.96 * o.sd_rad[200:])))
    alpha, coverage = out[True]
    assert np.all(np.abs(alpha / 16.0 - 1.0) < 0.35), alpha
    assert coverage >= 0.90, out
    assert out[False][1] < coverage


def test_pose_jumps_reset_the_filter_and_the_summary_counts_them():
    """Instant pose jumps of the arm held still: each one is a lock loss, the filter restarts from
    the closed form (FLAG_RESET on those frames), the summary counts the resets, and each hold ends
    within 1 deg of the truth."""
    poses = np.radians([[30, 10, 60], [100, -20, 20], [10, 30, 120], [60, 0, 90]])
    hold = 2.0
    sim = simulate(ARM, PiecewiseStaticMotion(poses, hold), rate_hz=100.0, errors=NOISE, seed=0)
    res = CapturePipeline(ARM, method="model").run(sim.recording)   # the model method with its monitor
    assert res.summary["resets"] >= len(poses) - 1
    fl = res.angles.extra["shoulder_flags"]
    per = int(hold * 100)
    for p in range(1, len(poses)):
        assert np.any(fl[p * per:p * per + per // 2] & FLAG_RESET), p
    assert not np.any(fl[:per] & FLAG_RESET)                   # the first start-up is not a reset
    assert res.summary["joint_flags"]["shoulder"]["reset"] > 0
    e = _err_deg(res.angles.q_rad, sim.truth.q_rad)
    for p in range(len(poses)):
        assert e[(p + 1) * per - 20:(p + 1) * per].max() < 1.0, (p, e[(p + 1) * per - 20:(p + 1) * per].max(axis=0))


class _OffsetMonitor:
    """A stand-in closed-form method whose angles are the truth plus an offset (rad), sd 0.2 deg."""

    name = "offset"

    def __init__(self, truth, offset):
        self.truth, self.offset, self.i = truth, offset, 0

    def init_state(self):
        return {"i": 0}

    def step(self, state, time_s, f_g, valid):
        i = state["i"]
        q = self.truth[i:i + len(time_s)] + self.offset
        return MethodOutput(q, np.full(q.shape, np.radians(0.2)), np.zeros((len(q), 2), np.int64)), {"i": i + len(q)}


def test_a_disagreeing_monitor_is_flagged_and_widens_the_sd_but_a_consistent_filter_keeps_its_value():
    """The arm at rest (the filter is exact and consistent there); a monitor 10 deg off on the
    elbow.  Every frame after the start-up must carry FLAG_DISAGREE on the elbow, the elbow's sd
    must cover half the difference (>= 5 deg), and the value must stay the filter's (the same
    numbers as without a monitor), since the filter's innovations are consistent; the shoulder is
    untouched."""
    q0 = np.radians([40.0, 10.0, 70.0])
    sim = simulate(ARM, StaticMotion(q0), duration_s=2.0, rate_hz=100.0, errors=NOISE, seed=0)
    rec = sim.recording
    offset = np.radians([0.0, 0.0, 10.0])
    meth = ModelBasedMethod(ARM, monitor=_OffsetMonitor(sim.truth.q_rad, offset))
    out, _ = meth.step(meth.init_state(), rec.time_s, rec.f_g, np.ones(rec.f_g.shape[:2], bool))
    k = 30                                                       # after the start-up bank (25 frames)
    assert np.all(out.joint_flags[k:, 1] & FLAG_DISAGREE)
    assert not np.any(out.joint_flags[k:, 0] & FLAG_DISAGREE)
    assert np.all(np.degrees(out.sd_rad[k:, 2]) >= 5.0)
    plain = ModelBasedMethod(ARM)
    ref, _ = plain.step(plain.init_state(), rec.time_s, rec.f_g, np.ones(rec.f_g.shape[:2], bool))
    np.testing.assert_array_equal(out.q_rad[k:], ref.q_rad[k:])
    assert _err_deg(out.q_rad[k:], sim.truth.q_rad[k:]).max() < 1.0     # and that is right (measured 0.44)


def test_chunked_equals_unchunked_with_every_new_feature_on(swing):
    """Adapted noise, the robust update, the lock-loss window and the monitor are all state: a run
    in chunks of 7 frames with the state carried over must equal one step exactly (same operations
    in the same order), also across a spike and a NaN."""
    rec = swing.recording
    f = rec.f_g.copy()
    f[100, 1, 2] = 3.0                                            # in range: it reaches the filter
    f[200, 2, 0] = np.nan
    bad = Recording(rec.time_s, f, rec.unit_names)
    pipe = CapturePipeline(ARM, noise_cov_g2={u: np.eye(3) * 0.005 ** 2 for u in ARM.unit_names})
    whole = pipe.run(bad).angles
    chunked = pipe.run(bad, chunk_size=7).angles
    np.testing.assert_array_equal(whole.q_rad, chunked.q_rad)
    np.testing.assert_array_equal(whole.sd_rad, chunked.sd_rad)
    for c in whole.extra:
        np.testing.assert_array_equal(whole.extra[c], chunked.extra[c])
