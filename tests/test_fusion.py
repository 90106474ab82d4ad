"""Fusion of redundant units (seed section III): the variance bound, honest sd, exclusions,
singularities, noise estimation and batch = streaming."""

import pickle

import numpy as np
import pytest

from accmocap import CapturePipeline, ErrorModel, Recording, load_model, make_motion, simulate
from accmocap.angles import FLAG_NO_DATA, FLAG_SINGULAR, FLAG_UNIT_EXCLUDED
from accmocap.methods.gravity import GravityMethod
from accmocap.experiments.table1 import PAPER_TABLE1_DEG2, run_table1
from accmocap.fuse import (VAR_CAP_RAD2, FusionError, NoiseModelError, estimate_noise_cov, find_static, fuse_segment,
                           fuse_information)
from accmocap.kinematics import sensor_model
from accmocap.model.body import BodyModel

# the gravity method's sd from the noise alone (no motion variance, no mounting prior): these tests check
# the noise propagation against its analytic bound; the motion and mounting terms are tested in
# tests/test_gravity_sd.py
NOISE_ONLY = dict(motion_tau_s=0.0, mounting_sd_deg=0.0)


# ---------------------------------------------------------------------------- helpers
def _link(k):
    """link2dof (zx, limits alpha [-90, 90]) with k units, each turned differently on the segment."""
    rots = [np.eye(3), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], [[1, 0, 0], [0, 0, -1], [0, 1, 0]],
            [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]]
    units = [dict(name=f"u{i}", segment="link", position=[0.0, -0.1 * (i + 1), 0.0], rotation=rots[i])
             for i in range(k)]
    return BodyModel.build("link", [dict(name="joint", parent="world", segment="link", origin=[0, 0, 0], axes="zx",
                                         limits=[[-90, 90], [-180, 180]])], units)


def _random_cov(rng, lo_mg=2.0, hi_mg=8.0):
    """A full, anisotropic, correlated 3x3 covariance in g^2."""
    A = rng.normal(size=(3, 3))
    U, _ = np.linalg.qr(A)
    sd = rng.uniform(lo_mg, hi_mg, 3) * 1e-3
    return (U * sd ** 2) @ U.T


def _noisy_rest(model, poses_rad, n_per_pose, covs, rng):
    """Readings at rest (noise only, no bias): (N, K, 3) g, and the true angles (N, D)."""
    q = np.repeat(np.asarray(poses_rad, float), n_per_pose, axis=0)
    z = np.zeros_like(q)
    f = sensor_model(model, q, z, z).f_unit_g.copy()
    for k, u in enumerate(model.unit_names):
        f[:, k] += rng.standard_normal((len(q), 3)) @ np.linalg.cholesky(covs[u]).T
    return f, q


def _coverage(method, f, q_true):
    n = len(q_true)
    out, _ = method.step(method.init_state(), np.arange(n) * 0.01, f, np.ones(f.shape[:2], bool))
    err = (out.q_rad - q_true + np.pi) % (2 * np.pi) - np.pi
    return np.abs(err) <= 1.96 * out.sd_rad, out


# ---------------------------------------------------------------------------- Table 1 and the bound
@pytest.fixture(scope="module")
def table1_big():
    return run_table1(samples=40_000, seed=3)


def test_fused_variance_reaches_the_bound_for_independent_units(table1_big):
    """Fused variance within 5 % of 1/(1/vA + 1/vB) at each pose; 40 000 samples per pose give a relative
    MC standard error of sqrt(2/N) = 0.71 % per variance, so 5 % is 7 standard errors."""
    for r in table1_big["rows"]:
        assert r["rel_mc_se"] < 0.0075
        for key in ("var_fused_measurement", "var_fused_information"):
            assert abs(r[key] / r["bound_theory"] - 1) < 0.05, (r["pose_deg"], r["dof"], key, r)
            assert abs(r[key] / r["bound_empirical"] - 1) < 0.05, (r["pose_deg"], r["dof"], key, r)
        # the single units themselves follow the linearised seed formulas (independent of the fusion code)
        assert abs(r["var_A"] / r["var_A_theory"] - 1) < 0.04
        assert abs(r["var_B"] / r["var_B_theory"] - 1) < 0.04
        # the sd the method reports predicts the scatter
        assert abs(r["reported_var_fused_measurement"] / r["var_fused_measurement"] - 1) < 0.04


def test_noise_fit_resembles_the_paper_single_unit_variances(table1_big):
    """Three per-axis noise sds per unit, fitted (NNLS) to the paper's six single-unit variances, give
    back each of those within the fit's residual: theory/paper measured 0.48-1.32 (the worst is unit B's
    beta at 50 deg).  The ratio is deterministic (no sampling), so the bounds are the measured extremes
    with 5 % room for a change of the fit's solver."""
    ratios = [r[f"var_{u}_theory"] / r[f"paper_{u}"] for r in table1_big["rows"] for u in ("A", "B")]
    assert 0.45 < min(ratios) and max(ratios) < 1.40, ratios


def test_paper_fused_figures_are_below_the_independent_bound():
    """The published numbers themselves: every fused figure < 1/(1/vA+1/vB) (docs/fusion.md)."""
    for pose, (aa, ab, ba, bb, fa, fb) in PAPER_TABLE1_DEG2.items():
        assert fa < 1 / (1 / aa + 1 / ba)
        assert fb < 1 / (1 / ab + 1 / bb)
    assert abs(1 / (1 / 0.0655 + 1 / 0.0828) - 0.0366) < 1e-4          # the seed notes' worked figure


def test_fuse_information_is_seed_eq_18_19_by_hand():
    """Two scalar estimates: x = (x1/v1 + x2/v2)/(1/v1 + 1/v2), V = 1/(1/v1 + 1/v2); 2-D with full V."""
    x = np.array([[[1.0], [2.0]]])
    V = np.array([[[[1.0]], [[3.0]]]])
    xf, Vf, W = fuse_information(x, V, np.ones((1, 2), bool))
    assert xf[0, 0] == pytest.approx((1 / 1 + 2 / 3) / (1 + 1 / 3))
    assert Vf[0, 0, 0] == pytest.approx(0.75)
    V1 = np.array([[2.0, 0.5], [0.5, 1.0]])
    V2 = np.array([[1.0, -0.3], [-0.3, 3.0]])
    x1, x2 = np.array([0.1, 0.2]), np.array([0.3, -0.1])
    xf, Vf, _ = fuse_information(np.array([[x1, x2]]), np.array([[V1, V2]]), np.ones((1, 2), bool))
    I = np.linalg.inv(V1) + np.linalg.inv(V2)
    np.testing.assert_allclose(Vf[0], np.linalg.inv(I), rtol=1e-10)
    np.testing.assert_allclose(xf[0], np.linalg.solve(I, np.linalg.inv(V1) @ x1 + np.linalg.inv(V2) @ x2), rtol=1e-10)
    # an invalid estimate gets no weight
    xf, Vf, _ = fuse_information(np.array([[x1, x2]]), np.array([[V1, V2]]), np.array([[True, False]]))
    np.testing.assert_allclose(xf[0], x1, atol=1e-9)
    np.testing.assert_allclose(Vf[0], V1, rtol=1e-9)


# ---------------------------------------------------------------------------- honest sd
POSES_DEG = [(0.0, 0.0), (30.0, -40.0), (-60.0, 120.0), (84.0, 30.0)]     # the last: near the singularity


@pytest.mark.parametrize("mode", ["measurement", "information"])
@pytest.mark.parametrize("k", [1, 2, 4])
def test_reported_sd_is_honest_at_rest(k, mode, rng):
    """|error| <= 1.96 sd in 95 % +- 1.5 % of samples (20 000 per pose: binomial SE 0.15 %)."""
    model = _link(k)
    covs = {u: _random_cov(rng) for u in model.unit_names}
    f, q = _noisy_rest(model, np.radians(POSES_DEG), 20_000, covs, rng)
    m = GravityMethod(model, noise_cov_g2=covs, fusion=mode, **NOISE_ONLY)
    inside, out = _coverage(m, f, q)
    for p in range(len(POSES_DEG)):
        sel = slice(p * 20_000, (p + 1) * 20_000)
        cov = inside[sel].mean(axis=0)
        assert np.all(np.abs(cov - 0.95) < 0.015), (POSES_DEG[p], cov)
    near = slice(3 * 20_000, 4 * 20_000)
    assert np.mean(out.joint_flags[near, 0] & FLAG_SINGULAR > 0) > 0.99       # near-singular samples flagged
    assert np.median(out.sd_rad[near, 1]) > 5 * np.median(out.sd_rad[:20_000, 1])   # and their sd has grown


def test_chain_sd_includes_the_parent(rng):
    """Arm (shoulder zx -> elbow z): the elbow's sd carries the shoulder's; coverage honest for every DOF."""
    model = load_model("arm")
    covs = {u: _random_cov(rng) for u in model.unit_names}
    poses = np.radians([[10.0, 5.0, 20.0], [60.0, -30.0, 90.0], [120.0, 40.0, 150.0]])
    f, q = _noisy_rest(model, poses, 20_000, covs, rng)
    m = GravityMethod(model, noise_cov_g2=covs, **NOISE_ONLY)
    inside, out = _coverage(m, f, q)
    for p in range(len(poses)):
        cov = inside[p * 20_000:(p + 1) * 20_000].mean(axis=0)
        assert np.all(np.abs(cov - 0.95) < 0.015), (p, cov)
    # without the parent's share the elbow sd would be too small: the forearm alone gives less
    fa_only = GravityMethod(model, noise_cov_g2=covs, **NOISE_ONLY)
    res = fuse_segment(model.joints[1], np.tile([0.0, 1.0, 0.0], (3, 1)),
                       np.einsum("kij,nkj->nki", fa_only._R_su[2:], f[::20_000, 2:]), fa_only._Q_seg[2:],
                       np.ones((3, 2), bool))
    assert np.all(out.sd_rad[::20_000, 2] > res.sd_rad[:, 0] * 1.05)


def test_exact_singularity_gives_finite_capped_sd_and_a_flag(rng):
    model = _link(2)
    covs = {u: np.eye(3) * 25e-6 for u in model.unit_names}
    f, q = _noisy_rest(model, np.radians([[90.0, 0.0]]), 2000, covs, rng)
    f[0] = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]          # exactly singular readings (unit 1 is turned)
    for mode in ("measurement", "information"):
        m = GravityMethod(model, noise_cov_g2=covs, fusion=mode, **NOISE_ONLY)
        out, _ = m.step(m.init_state(), np.arange(2000) * 0.01, f, np.ones((2000, 2), bool))
        assert np.isfinite(out.q_rad).all() and np.isfinite(out.sd_rad).all()
        assert np.all(out.sd_rad <= np.sqrt(VAR_CAP_RAD2) + 1e-12)
        assert np.all(out.joint_flags[:, 0] & FLAG_SINGULAR > 0)
        assert np.median(out.sd_rad[:, 1]) > 0.5          # beta is not determined at alpha = 90 deg
        assert np.median(out.sd_rad[:, 0]) < 0.05         # alpha is


# ---------------------------------------------------------------------------- exclusions
def test_invalid_units_are_left_out_per_sample(rng):
    model = _link(2)
    covs = {u: _random_cov(rng) for u in model.unit_names}
    f, q = _noisy_rest(model, np.radians([[20.0, 10.0]]), 300, covs, rng)
    valid = np.ones((300, 2), bool)
    valid[100:200, 1] = False
    valid[250:, :] = False
    f[100:200, 1] = np.nan
    for mode in ("measurement", "information"):
        m = GravityMethod(model, noise_cov_g2=covs, fusion=mode, **NOISE_ONLY)
        out, _ = m.step(m.init_state(), np.arange(300) * 0.01, f, valid)
        one = GravityMethod(model.replace_units([model.to_dict()["units"][0]]), noise_cov_g2={"u0": covs["u0"]}, **NOISE_ONLY)
        ref, _ = one.step(one.init_state(), np.arange(300) * 0.01, f[:, :1], np.ones((300, 1), bool))
        np.testing.assert_allclose(out.q_rad[100:200], ref.q_rad[100:200], atol=1e-9)
        np.testing.assert_allclose(out.sd_rad[100:200], ref.sd_rad[100:200], rtol=1e-6)
        fl = out.joint_flags[:, 0]
        assert np.all(fl[100:200] & FLAG_UNIT_EXCLUDED) and not np.any(fl[:100] & FLAG_UNIT_EXCLUDED)
        assert np.all(fl[250:] & FLAG_NO_DATA)
        np.testing.assert_array_equal(out.q_rad[250:], np.repeat(out.q_rad[249:250], 50, axis=0))   # held
        np.testing.assert_allclose(out.sd_rad[250:], np.sqrt(VAR_CAP_RAD2))                        # no information
        assert np.isfinite(out.q_rad).all()


def test_pipeline_marks_saturated_unit_and_fuses_the_rest(rng):
    model = load_model("link2dof")
    f, q = _noisy_rest(model, np.radians([[40.0, 0.0]]), 400, {u: np.eye(3) * 1e-5 for u in model.unit_names}, rng)
    f[50:80, 1, 0] = 2.0                                  # unit B saturates (range 2 g)
    rec = Recording(np.arange(400) * 0.01, f, model.unit_names)
    res = CapturePipeline(model, method="gravity", range_g=2.0, **NOISE_ONLY).run(rec)
    st = res.angles.extra["B_status"]
    assert np.all(st[50:80] > 0) and np.all(st[:50] == 0)
    fl = res.angles.extra["joint_flags"]
    assert np.all(fl[50:80] & FLAG_UNIT_EXCLUDED) and not np.any(fl[:50] & FLAG_UNIT_EXCLUDED)
    assert np.all(np.abs(np.degrees(res.angles.q_rad[50:80, 0]) - 40.0) < 1.0)
    assert res.summary["units_excluded"]["B"]["saturated"] == 30


# ---------------------------------------------------------------------------- batch = streaming
@pytest.mark.parametrize("mode", ["measurement", "information"])
def test_batch_equals_streaming_with_carried_state(mode, rng):
    model = load_model("arm")
    sim = simulate(model, make_motion("arm-swing", model), duration_s=6.0, rate_hz=100.0, errors=ErrorModel(), seed=4)
    covs = {u: _random_cov(rng) for u in model.unit_names}
    pipe = CapturePipeline(model, method="gravity", noise_cov_g2=covs, fusion=mode, **NOISE_ONLY)
    batch = pipe.run(sim.recording).angles
    state = pipe.init_state()
    parts, start = [], 0
    for size in [1, 7, 50, 113, 2, 400]:
        tab, state = pipe.step(state, sim.recording.slice(start, start + size))
        state = pickle.loads(pickle.dumps(state))        # state is plain data (saved and restored)
        parts.append(tab)
        start += size
    tab, state = pipe.step(state, sim.recording.slice(start, len(sim.recording)))
    parts.append(tab)
    q = np.concatenate([p.q_rad for p in parts])
    sd = np.concatenate([p.sd_rad for p in parts])
    np.testing.assert_allclose(q, batch.q_rad, atol=1e-12, rtol=0)
    np.testing.assert_allclose(sd, batch.sd_rad, atol=1e-12, rtol=0)
    assert np.isfinite(sd[:, :2]).all() and (sd[:, :2] > 0).all()          # the sd is really there
    for key in batch.extra:
        np.testing.assert_array_equal(np.concatenate([p.extra[key] for p in parts]), batch.extra[key])


def test_state_is_plain_data():
    model = load_model("arm")
    m = GravityMethod(model, **NOISE_ONLY)
    out, st = m.step(m.init_state(), np.arange(3) * 0.01, np.tile([0, 1.0, 0], (3, 4, 1)), np.ones((3, 4), bool))
    for v in st.values():
        assert v is None or isinstance(v, (float, np.ndarray))


# ---------------------------------------------------------------------------- modes
def test_measurement_level_is_never_worse_and_equal_for_isotropic_noise(rng):
    """Gauss-Markov: the weighted mean of the 3-D readings is the BLUE of the vector, so its angles beat
    (or equal) any combination of the per-unit angles (seed eq. 18-19).  They coincide for isotropic Q."""
    model = _link(4)
    poses = np.radians([[15.0, 25.0], [-45.0, 100.0]])
    covs = {u: _random_cov(rng, 2.0, 12.0) for u in model.unit_names}
    f, q = _noisy_rest(model, poses, 20_000, covs, rng)
    out = {}
    for mode in ("measurement", "information"):
        m = GravityMethod(model, noise_cov_g2=covs, fusion=mode, **NOISE_ONLY)
        out[mode], _ = m.step(m.init_state(), np.arange(len(q)) * 0.01, f, np.ones(f.shape[:2], bool))
    sd_m, sd_i = out["measurement"].sd_rad, out["information"].sd_rad
    assert np.all(sd_m <= sd_i * 1.02)                           # per sample, up to the noise of the Jacobians
    for p in range(2):
        sel = slice(p * 20_000, (p + 1) * 20_000)
        assert np.all(np.median(sd_m[sel], axis=0) <= np.median(sd_i[sel], axis=0) * 1.001)
    assert np.mean(sd_i / sd_m) > 1.01                           # anisotropic, turned units: a real gain
    for p in range(2):
        sel = slice(p * 20_000, (p + 1) * 20_000)
        var = {k: np.var(o.q_rad[sel] - q[sel], axis=0) for k, o in out.items()}
        assert np.all(var["measurement"] <= var["information"] * 1.03)
    iso = {u: np.eye(3) * rng.uniform(2e-3, 8e-3) ** 2 for u in model.unit_names}
    f, q = _noisy_rest(model, poses, 2000, iso, rng)
    a = GravityMethod(model, noise_cov_g2=iso, fusion="measurement", **NOISE_ONLY)
    b = GravityMethod(model, noise_cov_g2=iso, fusion="information", **NOISE_ONLY)
    oa, _ = a.step(a.init_state(), np.arange(4000) * 0.01, f, np.ones((4000, 4), bool))
    ob, _ = b.step(b.init_state(), np.arange(4000) * 0.01, f, np.ones((4000, 4), bool))
    assert np.max(np.abs(oa.q_rad - ob.q_rad) / oa.sd_rad) < 0.05      # same to first order
    np.testing.assert_allclose(oa.sd_rad, ob.sd_rad, rtol=0.01)


def test_unit_reference_covariance_is_the_projected_reading_noise(rng):
    """Root 2-DOF joint: u_seg = the reading's direction, so its covariance is (I - uu^T) Q (I - uu^T) / |f|^2."""
    model = _link(1)
    Q = _random_cov(rng)
    f, _ = _noisy_rest(model, np.radians([[25.0, -35.0]]), 5, {"u0": Q}, rng)
    res = fuse_segment(model.joints[0], np.tile([0, 1.0, 0], (5, 1)), f, Q[None], np.ones((5, 1), bool))
    S = f[:, 0] / np.linalg.norm(f[:, 0], axis=1, keepdims=True)
    Pm = np.eye(3) - np.einsum("ni,nj->nij", S, S)
    expect = Pm @ Q @ Pm / (np.linalg.norm(f[:, 0], axis=1) ** 2)[:, None, None]
    np.testing.assert_allclose(res.u_seg, S, atol=1e-9)
    np.testing.assert_allclose(res.cov_u_seg, expect, atol=1e-3 * Q.max())


# ---------------------------------------------------------------------------- noise estimation
def test_noise_covariance_estimated_from_static_stretches(rng):
    model = load_model("link2dof")
    covs = {"A": _random_cov(rng), "B": _random_cov(rng, 3, 6)}
    # 20 s rest at 3 poses, separated by 4 s swings
    poses = np.radians([[0, 0], [30, 20], [-40, 60]])
    fs, static_truth = [], []
    for i, p in enumerate(poses):
        f, _ = _noisy_rest(model, p[None], 2000, covs, rng)
        fs.append(f)
        static_truth.append(np.ones(2000, bool))
        if i < 2:
            mot = make_motion("swing", model)
            sim = simulate(model, mot, duration_s=4.0, rate_hz=100.0, seed=i)
            fs.append(sim.recording.f_g + rng.normal(scale=4e-3, size=sim.recording.f_g.shape))
            static_truth.append(np.zeros(400, bool))
    f = np.concatenate(fs)
    t = np.arange(len(f)) * 0.01
    truth = np.concatenate(static_truth)
    mask = find_static(t, f)
    assert np.mean(mask[~truth]) < 0.02                      # motion is not taken for rest
    assert np.mean(mask[truth]) > 0.9                        # most of the rest is found
    est = estimate_noise_cov(t, f, ["A", "B"])
    for u in ("A", "B"):
        assert est.source[u] == "static" and est.static_samples[u] > 5000
        sd_true = np.sqrt(np.diag(covs[u]))
        np.testing.assert_allclose(np.sqrt(np.diag(est.cov_g2[u])), sd_true, rtol=0.05)
        corr = est.cov_g2[u] / np.outer(sd_true, sd_true)
        np.testing.assert_allclose(corr, covs[u] / np.outer(sd_true, sd_true), atol=0.06)
    # given intervals: the same from the first rest only
    est2 = estimate_noise_cov(t, f, ["A", "B"], intervals_s=[(0.0, 19.9)])
    assert est2.source["A"] == "intervals" and abs(est2.static_samples["A"] - 1991) <= 1
    np.testing.assert_allclose(np.sqrt(np.diag(est2.cov_g2["A"])), np.sqrt(np.diag(covs["A"])), rtol=0.06)


def test_no_static_stretch_falls_back_to_default_and_says_so():
    model = load_model("arm")
    sim = simulate(model, make_motion("arm-swing", model), duration_s=5.0, rate_hz=100.0, errors=ErrorModel(), seed=1)
    res = CapturePipeline(model, method="gravity", **NOISE_ONLY).run(sim.recording)
    noise = res.summary["noise"]
    assert noise["source"] == "default"
    assert all(u["sd_mg"] == [5.0, 5.0, 5.0] for u in noise["units"].values())
    assert any("default" in n for n in noise["notes"])


def test_pipeline_estimates_noise_when_none_given_and_reports_it(rng):
    model = load_model("link2dof")
    covs = {"A": np.diag([3e-3, 4e-3, 6e-3]) ** 2, "B": np.diag([7e-3, 2e-3, 3e-3]) ** 2}
    f, _ = _noisy_rest(model, np.radians([[20.0, 0.0]]), 3000, covs, rng)
    rec = Recording(np.arange(3000) * 0.01, f, model.unit_names)
    res = CapturePipeline(model, method="gravity", **NOISE_ONLY).run(rec)
    n = res.summary["noise"]
    assert n["source"] == "static"
    np.testing.assert_allclose(n["units"]["B"]["sd_mg"], [7, 2, 3], rtol=0.06)
    assert n["units"]["A"]["static_samples"] > 2500
    # batch with the estimate = streaming given the same Q
    est_full = estimate_noise_cov(rec.time_s, f, ["A", "B"]).cov_g2
    pipe = CapturePipeline(model, method="gravity", noise_cov_g2=est_full, **NOISE_ONLY)
    tab, _ = pipe.step(pipe.init_state(), rec)
    np.testing.assert_allclose(tab.sd_rad, res.angles.sd_rad, atol=1e-12)


def test_calibration_noise_is_used(rng):
    class Cal:
        def apply_intrinsics(self, f_g, names):
            return f_g

        def apply_mounting(self, model):
            return model

        def noise_cov_g2(self, names):
            return {n: np.eye(3) * (2e-3) ** 2 for n in names}

    model = load_model("link2dof")
    f, _ = _noisy_rest(model, np.radians([[0.0, 0.0]]), 500, {u: np.eye(3) * 1e-4 for u in model.unit_names}, rng)
    res = CapturePipeline(model, method="gravity", calibration=Cal(), **NOISE_ONLY).run(Recording(np.arange(500) * 0.01, f, ["A", "B"]))
    assert res.summary["noise"]["source"] == "calibration"
    assert res.summary["noise"]["units"]["A"]["sd_mg"] == pytest.approx([2.0, 2.0, 2.0])
    # alpha sd from 2 mg per axis and two units: 2e-3 / sqrt(2) rad
    assert np.median(res.angles.sd_rad[:, 0]) == pytest.approx(2e-3 / np.sqrt(2), rel=0.02)


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("bad,match", [
    ({"A": np.eye(2)}, "shape"),
    ({"Z": np.eye(3)}, "unknown unit"),
    ({"A": [[1, 2, 0], [0, 1, 0], [0, 0, 1]]}, "symmetric"),
    ({"A": -np.eye(3)}, "negative eigenvalue"),
    ([1, 2], "dict"),
])
def test_bad_noise_cov_is_rejected(bad, match):
    with pytest.raises(NoiseModelError, match=match):
        GravityMethod(load_model("link2dof"), noise_cov_g2=bad)


def test_bad_fusion_mode_and_interval():
    with pytest.raises(FusionError, match="choose one of measurement, information"):
        GravityMethod(load_model("link2dof"), fusion="average")
    with pytest.raises(NoiseModelError, match="stop must be after the start"):
        estimate_noise_cov(np.arange(10.0), np.zeros((10, 1, 3)), ["A"], intervals_s=[(5, 2)])


def test_cli_table1_writes_csv_and_json(tmp_path):
    from accmocap.cli import main
    assert main(["experiment", "table1", "--out", str(tmp_path), "--samples", "200"]) == 0
    text = (tmp_path / "table1.csv").read_text().splitlines()
    assert len(text) == 7 and "bound_theory_deg2" in text[0]
    import json
    data = json.loads((tmp_path / "table1.json").read_text())
    assert data["samples_per_pose"] == 200 and len(data["rows"]) == 6


def test_static_detection_on_real_data_against_labels(shared_data):
    """Real recording (imucal_ferraris/example_ferraris_session.csv: one uncalibrated IMU, six labelled
    static poses and three labelled turns, 102.4 Hz): the automatic detector finds most of every
    labelled rest, none of the turns, and its noise estimate matches the one from the labelled rests."""
    import json
    folder = shared_data / "imucal_ferraris"
    d = np.genfromtxt(folder / "example_ferraris_session.csv", delimiter=",", names=True)
    f = (np.column_stack([d["acc_x"], d["acc_y"], d["acc_z"]]) / 9.80665)[:, None]      # m/s^2 -> g
    t = np.arange(len(f)) / 102.4
    sections = json.loads((folder / "example_ferraris_session_list.json").read_text())
    mask = find_static(t, f)[:, 0]
    rests = []
    for name, s in sections.items():
        frac = mask[s["start"]:s["end"]].mean()
        if name.endswith("_rot"):
            assert frac == 0.0, name
        else:
            assert frac > 0.8, (name, frac)
            rests.append((s["start"] / 102.4, (s["end"] - 1) / 102.4))
    auto = estimate_noise_cov(t, f, ["imu"]).cov_g2["imu"]
    labelled = estimate_noise_cov(t, f, ["imu"], intervals_s=rests).cov_g2["imu"]
    np.testing.assert_allclose(np.sqrt(np.diag(auto)), np.sqrt(np.diag(labelled)), rtol=0.08)
    assert np.all(np.sqrt(np.diag(auto)) < 5e-3)          # a few mg: a real MEMS unit at rest


def test_any_split_equals_batch_property():
    """Hypothesis: for random chunk boundaries (and missing samples), streaming = batch bit for bit."""
    from hypothesis import given, settings, strategies as st

    model = load_model("arm")
    sim = simulate(model, make_motion("arm-swing", model), duration_s=2.0, rate_hz=100.0, errors=ErrorModel(), seed=9)
    f = sim.recording.f_g.copy()
    f[30:40, 1] = np.nan                                  # a unit drops out for a while
    rec = Recording(sim.recording.time_s, f, model.unit_names)
    pipe = CapturePipeline(model, method="gravity", noise_cov_g2={u: np.eye(3) * 3e-5 for u in model.unit_names}, **NOISE_ONLY)
    batch, _ = pipe.step(pipe.init_state(), rec)

    @settings(max_examples=25, deadline=None)
    @given(st.lists(st.integers(min_value=1, max_value=len(rec) - 1), max_size=6, unique=True))
    def check(cuts):
        edges = [0] + sorted(cuts) + [len(rec)]
        state, qs, sds = pipe.init_state(), [], []
        for a, b in zip(edges, edges[1:]):
            tab, state = pipe.step(state, rec.slice(a, b))
            qs.append(tab.q_rad)
            sds.append(tab.sd_rad)
        assert np.array_equal(np.concatenate(qs), batch.q_rad)
        assert np.array_equal(np.concatenate(sds), batch.sd_rad)

    check()


def test_cli_capture_reports_the_noise_it_found(tmp_path, capsys):
    import json
    from accmocap.cli import main
    assert main(["simulate", "link2dof", "--motion", "table1", "--duration", "12", "--out", str(tmp_path / "s")]) == 0
    assert main(["capture", "link2dof", str(tmp_path / "s" / "recording.csv"), "--out", str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    assert "unit noise (static)" in out and "static samples" in out
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    for u in ("A", "B"):
        sd = summary["noise"]["units"][u]["sd_mg"]
        assert all(4.5 < x < 5.6 for x in sd)            # simulated: 5 mg white + 12-bit quantisation (0.7 mg)
    header = (tmp_path / "c" / "angles.csv").read_text().splitlines()[0]
    assert "joint_1_sd" in header and "joint_2_sd" in header


@pytest.mark.parametrize("hold", [500, 512, 537])
def test_instant_pose_changes_are_not_pooled_as_one_stretch(rng, hold):
    """Rest poses joined by instant jumps (the table1 protocol): a jump inside, or exactly between, the
    half windows of the detector must split the stretches; pooling across a jump would add the pose
    change (tens of mg) to the noise estimate.  Truth: the simulated noise covariance; every sample
    except those next to a jump is at rest, so nearly all are found."""
    model = load_model("link2dof")
    covs = {"A": np.diag([3e-3, 4e-3, 5e-3]) ** 2, "B": np.diag([5e-3, 2e-3, 3e-3]) ** 2}
    poses = np.radians([[0, 0], [30, 20], [-40, 60], [10, -30], [60, 10]])
    f, _ = _noisy_rest(model, poses, hold, covs, rng)
    t = np.arange(len(f)) * 0.01
    est = estimate_noise_cov(t, f, ["A", "B"])
    for u in ("A", "B"):
        assert est.source[u] == "static"
        assert est.static_samples[u] > 0.85 * len(f)
        np.testing.assert_allclose(np.sqrt(np.diag(est.cov_g2[u])), np.sqrt(np.diag(covs[u])), rtol=0.06)
    from accmocap.fuse.noise import _find_static
    mask, starts = _find_static(t, f)
    np.testing.assert_array_equal(mask, find_static(t, f))
    for k in range(1, len(poses)):   # at each jump: a sample next to it is not static, or a new stretch starts
        j = k * hold
        for u in range(2):
            assert (~mask[j - 1:j + 1, u]).any() or starts[j, u], (j, u)
