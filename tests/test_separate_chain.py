"""The dual-unit chain method (seed eq. 46-51) as a capture method: accuracy against the simulator's
truth, the done-when figures of issue 5, uncertainty against Monte-Carlo error, streaming = batch."""

from dataclasses import replace

import numpy as np
import pytest

from accmocap import IDEAL, CapturePipeline, Recording, capture, load_model, make_motion, simulate
from accmocap.angles import FLAG_MOTION, FLAG_NO_DATA, FLAG_UNIT_EXCLUDED
from accmocap.capture.methods import METHODS
from accmocap.report.metrics import angle_errors


GEOMETRY_EXACT = dict(mounting_sd_deg=0.0, position_sd_mm=0.0)


def test_geometry_priors_cover_position_and_mounting_errors():
    """Units 5 mm off their stated positions and strapped on +-2 deg off, arm swing: the noise-only sd
    covers few errors; with the mounting (2 deg) and position (5 mm) priors it covers most."""
    m = load_model("arm")
    errs = replace(IDEAL, noise_mg=3.0, attach_deg=2.0, position_error_mm=5.0)
    sim = simulate(m, make_motion("arm-swing", m), duration_s=10.0, rate_hz=100.0, errors=errs, seed=7)
    cov = {}
    for key, opts in (("exact", GEOMETRY_EXACT), ("priors", {})):
        a = capture(m, sim.recording, method="dual", **opts).angles
        err = np.angle(np.exp(1j * (a.q_rad - sim.truth.q_rad)))
        ok = np.isfinite(err) & np.isfinite(a.sd_rad)
        cov[key] = float(np.mean(np.abs(err[ok]) <= 1.96 * a.sd_rad[ok]))
    assert cov["exact"] < 0.7 and cov["priors"] > 0.88, cov


@pytest.fixture(scope="module")
def arm_swing():
    m = load_model("arm")
    sim = simulate(m, make_motion("arm-swing", m), duration_s=10.0, rate_hz=100.0,
                   errors=replace(IDEAL, noise_mg=5.0), seed=3)
    return m, sim


def test_registered_with_rank_below_gravity():
    # the trust family and the real chains put gravity (with its honest sd) ahead (docs/trust.md)
    assert METHODS["dual"][3] == 10 and METHODS["gravity"][3] > METHODS["dual"][3]
    m = load_model("arm")
    assert METHODS["dual"][2](m) and not METHODS["rigid"][2](m)     # two units per segment: dual, not rigid


def test_ideal_arm_swing_is_exact_per_sample():
    m = load_model("arm")
    sim = simulate(m, make_motion("arm-swing", m), duration_s=4.0, rate_hz=100.0, errors=IDEAL)
    res = capture(m, sim.recording, method="dual", track_jerk_g_ps3=None)
    assert np.max(np.abs(res.angles.q_rad - sim.truth.q_rad)) < 1e-9
    grav = capture(m, sim.recording, method="gravity")
    assert np.max(np.abs(grav.angles.q_rad - sim.truth.q_rad)) > np.radians(10)   # motion really is large


def test_done_when_arm_swing_5mg(arm_swing):
    """Issue 5: every joint angle below 1 deg RMSE with the dual chain; gravity only above 3 deg on some DOF."""
    m, sim = arm_swing
    dual = angle_errors(capture(m, sim.recording, method="dual").angles, sim.truth)
    grav = angle_errors(capture(m, sim.recording, method="gravity").angles, sim.truth)
    assert all(dual[d]["rmse"] < 1.0 for d in m.dof_names), dual
    assert max(grav[d]["rmse"] for d in m.dof_names) > 3.0, grav


def test_sd_matches_monte_carlo_error(arm_swing):
    """Per sample (no tracking) the predicted sd is the propagated k/(k-1) noise: compare with the error
    (the simulation has noise only, so the mounting and position priors are switched off)."""
    m, sim = arm_swing
    a = capture(m, sim.recording, method="dual", track_jerk_g_ps3=None, noise_cov_g2=None, **GEOMETRY_EXACT).angles
    err = a.q_rad - sim.truth.q_rad
    z = err / a.sd_rad
    ok = np.isfinite(z).all(axis=1) & (np.abs(np.degrees(a.sd_rad)) < 3).all(axis=1)   # away from the singularity
    ratio = np.sqrt(np.mean(z[ok] ** 2, axis=0))
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio
    # a smaller stated noise gives a proportionally smaller sd
    b = capture(m, sim.recording, method="dual", track_jerk_g_ps3=None, **GEOMETRY_EXACT,
                noise_cov_g2={u: (0.0025 ** 2) * np.eye(3) for u in m.unit_names}).angles
    assert np.allclose(b.sd_rad, a.sd_rad / 2, rtol=1e-6)


@pytest.mark.parametrize("opts", [{}, {"track_jerk_g_ps3": None}])
def test_chunked_equals_batch(arm_swing, opts):
    m, sim = arm_swing
    pipe = CapturePipeline(m, method="dual", **opts)
    rec = sim.recording.slice(0, 300)
    whole = pipe.run(rec).angles
    for size in (7, 64):
        parts = pipe.run(rec, chunk_size=size).angles
        assert np.max(np.abs(parts.q_rad - whole.q_rad)) <= 1e-12
        assert np.max(np.abs(parts.sd_rad - whole.sd_rad)) <= 1e-12
    ones = pipe.run(rec.slice(0, 40), chunk_size=1).angles
    ref = pipe.run(rec.slice(0, 40)).angles
    assert np.max(np.abs(ones.q_rad - ref.q_rad)) <= 1e-12
    assert np.max(np.abs(ones.sd_rad - ref.sd_rad)) <= 1e-10


def test_missing_units_are_flagged_and_held(arm_swing):
    m, sim = arm_swing
    f = sim.recording.f_g[:200].copy()
    f[50:60, m.unit_names.index("fa_far")] = np.nan          # one of the forearm pair: separation lost
    f[100:110, m.unit_names.index("fa_near")] = np.nan
    f[100:110, m.unit_names.index("fa_far")] = np.nan        # both: nothing to solve the elbow from
    rec = Recording(sim.recording.time_s[:200], f, m.unit_names)
    a = capture(m, rec, method="dual").angles
    fl = a.extra["elbow_flags"]
    assert np.all(fl[50:60] & FLAG_UNIT_EXCLUDED) and np.all(fl[50:60] & FLAG_MOTION)
    assert np.all(fl[100:110] & FLAG_NO_DATA)
    assert not np.any(fl[:50] & (FLAG_UNIT_EXCLUDED | FLAG_MOTION | FLAG_NO_DATA))
    assert np.all(np.isfinite(a.q_rad))
    assert np.all(a.q_rad[100:110, 2] == a.q_rad[99, 2])       # held
    assert np.all(np.isnan(a.sd_rad[100:110, 2]))
    assert not np.any(a.extra["shoulder_flags"][50:60] & FLAG_UNIT_EXCLUDED)


def test_fig10_and_fig12_experiments(tmp_path):
    from accmocap.experiments.fig10 import run_fig10
    from accmocap.experiments.fig12 import run_fig12
    r10 = run_fig10(tmp_path, duration_s=3.0, echo=lambda *a: None)
    t = r10["angle_errors"]
    assert t["dual, per sample (eq. 32)"]["rmse_deg"] < 1.0
    assert t["unit A as gravity"]["rmse_deg"] > 5.0 and t["unit B as gravity"]["rmse_deg"] > 5.0
    assert (tmp_path / "fig10.png").stat().st_size > 10_000
    r12 = run_fig12(tmp_path, duration_s=4.0, echo=lambda *a: None)
    assert (tmp_path / "fig12.png").exists() and (tmp_path / "fig12.json").exists()
    assert set(r12["angle_errors_deg"]) >= {"gravity", "dual"}


def test_split_anywhere_equals_batch_including_empty_chunks(arm_swing):
    from hypothesis import given, settings, strategies as st
    m, sim = arm_swing
    rec = sim.recording.slice(0, 120)
    valid = np.ones((len(rec), len(m.units)), bool)
    valid[30:40, 1] = False                     # a unit missing across a split, too
    meth = METHODS["dual"][0](m)
    whole, _ = meth.step(meth.init_state(), rec.time_s, rec.f_g, valid)

    @settings(max_examples=25, deadline=None)
    @given(st.lists(st.integers(0, 120), min_size=1, max_size=4))
    def check(cuts):
        edges = [0] + sorted(cuts) + [120]
        state, qs, sds = meth.init_state(), [], []
        for a, b in zip(edges, edges[1:]):
            out, state = meth.step(state, rec.time_s[a:b], rec.f_g[a:b], valid[a:b])
            qs.append(out.q_rad)
            sds.append(out.sd_rad)
        assert np.max(np.abs(np.concatenate(qs) - whole.q_rad)) <= 1e-12
        assert np.nanmax(np.abs(np.concatenate(sds) - whole.sd_rad)) <= 1e-10

    check()


def test_two_dof_child_branches_by_continuity_and_flags():
    from accmocap.angles import FLAG_AMBIGUOUS
    from accmocap.model.body import BodyModel
    joints = [{"name": "shoulder", "parent": "world", "segment": "upper", "origin": [0, 0, 0], "axes": "zx",
               "limits": [[-60, 180], [-90, 90]]},
              {"name": "wrist", "parent": "upper", "segment": "hand", "origin": [0, -0.3, 0], "axes": "zx",
               "limits": [[-180, 180], [-180, 180]]}]
    units = [{"name": "u1", "segment": "upper", "position": [0, -0.1, 0]},
             {"name": "u2", "segment": "upper", "position": [0, -0.25, 0]},
             {"name": "h1", "segment": "hand", "position": [0, -0.05, 0]},
             {"name": "h2", "segment": "hand", "position": [0, -0.15, 0]}]
    m = BodyModel.build("chain2", joints, units)
    sim = simulate(m, make_motion("swing", m), duration_s=3.0, rate_hz=100.0, errors=IDEAL)
    a = capture(m, sim.recording, method="dual", track_jerk_g_ps3=None).angles
    assert np.all(a.extra["wrist_flags"] & FLAG_AMBIGUOUS)           # both branches inside the wide limits
    assert np.max(np.abs(a.q_rad - sim.truth.q_rad)) < 1e-9           # continuity kept the true branch


def test_accelerating_base_is_flagged():
    """A root joint is solved with 'up' in the world; a base that accelerates breaks that, and the
    separated root vector's size (1 g for a fixed base) shows it."""
    from accmocap.simulate.motions import SinusoidMotion

    class Shaken(SinusoidMotion):
        def root(self, t_s):
            t = np.atleast_1d(np.asarray(t_s, float))
            w = 2 * np.pi * 1.5
            p = np.zeros((len(t), 3))
            p[:, 0] = 0.1 * np.sin(w * t)
            a = np.zeros((len(t), 3))
            a[:, 0] = -0.1 * w ** 2 * np.sin(w * t)            # up to 0.9 g forward/back
            return p, a

    m = load_model("arm")
    base = make_motion("arm-swing", m)
    mot = Shaken(base.mean_rad, base.amp_rad, base.freq_hz, base.phase_rad)
    sim = simulate(m, mot, duration_s=2.0, rate_hz=100.0, errors=IDEAL)
    a = capture(m, sim.recording, method="dual", track_jerk_g_ps3=None).angles
    fl = a.extra["shoulder_flags"]
    acc = np.abs(mot.root(sim.recording.time_s)[1][:, 0]) / 9.80665
    # a horizontal base acceleration a changes the size only to sqrt(1 + a^2): seen from about 0.45 g on
    assert np.all(fl[acc > 0.55] & FLAG_MOTION) and (fl & FLAG_MOTION).any()
    fixed = capture(m, simulate(m, base, duration_s=2.0, rate_hz=100.0, errors=replace(IDEAL, noise_mg=5.0)).recording,
                    method="dual").angles
    assert not np.any(fixed.extra["shoulder_flags"] & FLAG_MOTION)


@pytest.mark.parametrize("method", ["gravity", "dual"])
def test_run_blocks_equal_one_step_over_everything(method):
    """``run`` steps through a long recording in blocks of BLOCK_FRAMES (for the CPU cache); the result
    is the one a single step over the whole recording gives, with gaps and saturation inside."""
    from accmocap.capture.pipeline import BLOCK_FRAMES
    arm = load_model("arm")
    n = 2 * BLOCK_FRAMES + 123
    rec = simulate(arm, make_motion("arm-swing", arm), duration_s=n / 100.0, rate_hz=100.0,
                   errors=replace(IDEAL, noise_mg=5.0), seed=3).recording
    assert len(rec) == n
    rec.f_g[BLOCK_FRAMES - 5:BLOCK_FRAMES + 5, 1] = np.nan        # a gap across a block boundary
    noise = {u: np.eye(3) * 0.005 ** 2 for u in arm.unit_names}
    pipe = CapturePipeline(arm, method=method, noise_cov_g2=noise, range_g=2.0)
    blocked = pipe.run(rec).angles
    status = pipe.unit_status(rec.f_g)
    one, _ = pipe._step(pipe.init_state(), rec, None, status)
    np.testing.assert_allclose(blocked.q_rad, one.q_rad, rtol=0, atol=1e-12)
    np.testing.assert_allclose(blocked.sd_rad, one.sd_rad, rtol=0, atol=1e-12)
    for k, col in one.extra.items():
        np.testing.assert_array_equal(blocked.extra[k], col, err_msg=k)
    assert (blocked.extra["ua_far_status"][BLOCK_FRAMES - 5:BLOCK_FRAMES + 5] > 0).all()
