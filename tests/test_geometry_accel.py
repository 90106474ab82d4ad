"""Geometry calibration from accelerometers alone (issue 13, item 6: "accelerometer-only where the motion
allows it"): joint centres and lever arms against the simulator's true geometry (independent: the model
the readings were made from), starting from a model whose geometry is 3-4 cm off."""

import json
import warnings

import numpy as np
import pytest

from accmocap import BodyModel, ErrorModel, load_model, make_motion, simulate
from accmocap.calibrate.geometry import PATH_ACCEL, calibrate_geometry
from accmocap.errors import CalibrationError
from accmocap.io.calibration import write_calibration

# noise only (5 mg, 12-bit over +-5 g), after an intrinsic calibration (tests/test_geometry.py says why)
ACC = ErrorModel(bias_mg=0.0, scale_pct=0.0, misalign_deg=0.0)
TRUE = load_model("arm")


def _wrong():
    """The user's arm model: lever arms 4 cm off, elbow 3 cm off (as in tests/test_geometry.py's CLI test)."""
    d = TRUE.to_dict()
    d["joints"][1]["origin"] = [0.0, -0.27, 0.0]
    for u in d["units"]:
        u["position"] = [0.0, u["position"][1] + 0.04, 0.0]
    return BodyModel.build("arm_wrong", d["joints"], d["units"], d["gravity"])


def _sim(motion, seed, duration_s=20.0):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(TRUE, make_motion(motion, TRUE), duration_s=duration_s, rate_hz=100.0, seed=seed,
                        errors=ACC)


def _observable(err, joint):
    """Across a hinge's axis only (a hinge's centre can sit anywhere on its axis)."""
    if joint.ndof == 1:
        a = joint.axis_vectors[0]
        err = err - (err @ a) * a
    return err


SWING = {}


def _fit(seed):
    """60 s of motion 'swing' (every DOF +-30 deg at 0.3-0.6 Hz: peak rates 1-2 rad/s), from the wrong
    model, default options; cached per seed."""
    if seed not in SWING:
        sim = _sim("swing", seed, duration_s=60.0)
        assert sim.recording.omega_radps is None
        SWING[seed] = calibrate_geometry(_wrong(), sim.recording)
    return SWING[seed]


def report(seeds=(1, 2, 3), duration_s=60.0, refine=True):
    """Print errors and standard errors (mm) per seed: ``PYTHONPATH=src python -c "import sys;
    sys.path.insert(0, 'tests'); import test_geometry_accel as t; t.report()"``; ``refine=False``: the
    fixed-point iteration alone (run to 0.2 mm, as before the refinement)."""
    for seed in seeds:
        try:
            res = calibrate_geometry(_wrong(), _sim("swing", seed, duration_s=duration_s).recording,
                                     accel_options={"refine": refine})
        except CalibrationError as e:
            print(f"seed {seed}, {duration_s:g} s: refused: {e}")
            continue
        ref = res.report.get("refinement")
        print(f"seed {seed}, {duration_s:g} s: {res.report['iterations']} iterations, "
              + (f"refinement {len(ref['steps_m'])} steps, {ref['evaluations']} filter runs, innovation variance "
                 f"{ref['innovation_variance']:.3f}" if ref else
                 f"sd inflation up to {res.report['sd_inflation_max']:.1f}"))
        for what, err, se in _errors(res):
            print(f"  {what:8s} error {np.round(err * 1e3, 2)} mm, sd {np.round(se * 1e3, 2)} mm, "
                  f"|err|/sd {np.round(np.abs(err) / se, 2)}")


def _errors(res):
    """(what, observable error (3,), standard error (3,)) per unit position and the elbow centre, metres;
    the components along the elbow's axis (z, for the forearm units and the elbow) left out (NaN)."""
    out = []
    for u in TRUE.units:
        j = TRUE.joint_of_segment(u.segment)
        err = _observable(res.units[u.name].position_m - u.position_m, j)
        if j.ndof == 1:
            err[2] = np.nan
        out.append((u.name, err, np.asarray(res.units[u.name].std_errors["position_m"])))
    r = res.report["joints"]["elbow"]
    err = np.asarray(r["origin_m"]) - TRUE.joint("elbow").origin_m
    err[2] = np.nan
    out.append(("elbow", err, np.asarray(r["origin_sd_m"])))
    return out


# one seed in the suite (each fit takes about 30 s with numba); the others pass the same checks (report())
@pytest.mark.parametrize("seed", [2])
def test_without_gyroscopes_lever_arms_and_joint_centre_within_5_mm_and_the_standard_errors_cover_them(seed, compiled):
    """Measured (mm), 60 s, seeds 1-5: unit positions within 0.4-1.0 mm and the elbow centre within
    0.5-1.6 mm (the issue's 5 mm, asserted on every observable component); seed 2's elbow centre was
    8.9 mm off before the refinement (the fixed point alone).  Every observable component within 3.5
    standard errors (measured at most 2.5; 3.5 leaves room for 12 components drawn from a normal with
    honest errors).  Only the arm preset: on a chain with one unit per segment the 5 mm is not reached
    in general (docs/calibration.md, "Without gyroscopes")."""
    res = _fit(seed)
    assert res.report["path"] == PATH_ACCEL
    assert res.report["refinement"]["converged"]
    for what, err, se in _errors(res):
        ok = np.isfinite(err)
        assert np.all(se[ok] > 0), what
        assert np.all(np.abs(err[ok]) < 5e-3), (what, err)
        assert np.all(np.abs(err[ok]) < 3.5 * se[ok]), (what, err, se)


def test_the_file_records_the_path(tmp_path, compiled):
    res = _fit(2)
    write_calibration(tmp_path / "g.json", res, model="arm_wrong")
    data = json.loads((tmp_path / "g.json").read_text())
    assert data["report"]["path"] == PATH_ACCEL and "elbow" in data["joints"]
    assert data["report"]["iterations"] >= 2


def test_quasi_static_recording_is_refused_with_the_fix_named():
    m = TRUE
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = simulate(m, make_motion("static:20,5,40", m), duration_s=10.0, rate_hz=100.0, seed=0, errors=ACC)
    with pytest.raises(CalibrationError, match=r"does not excite the lever arms.*record faster motion.*add gyroscopes"):
        calibrate_geometry(m, sim.recording)


def test_a_free_root_is_refused():
    d = TRUE.to_dict()
    d["joints"][0].update(free=True, axes="zxy", limits=[[-60, 180], [-90, 90], [-90, 90]])
    m = BodyModel.build("arm_free", d["joints"], d["units"], d["gravity"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = simulate(m, make_motion("static", m), duration_s=1.0, rate_hz=50.0, seed=0, errors=ACC)
    with pytest.raises(CalibrationError, match="free root"):
        calibrate_geometry(m, sim.recording)


def test_smooth_states_are_the_smoothers_and_track_the_true_rates():
    """ModelBasedMethod.smooth_states: its angles are smooth()'s, and its rates and accelerations follow
    the simulator's (independent) truth: measured rms errors 0.6-0.8 deg/s and 5-24 deg/s^2 on 8 s of
    'swing' (accelerations 70-300 deg/s^2 rms); asserted 3 deg/s and 40 deg/s^2."""
    from accmocap.estimate.model_method import ModelBasedMethod
    motion = make_motion("swing", TRUE)
    sim = _sim("swing", 4, duration_s=8.0)
    rec = sim.recording
    meth = ModelBasedMethod(TRUE, warn_unobservable=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (q, qd, qdd), (sq, sqd, sqdd) = meth.smooth_states(rec.time_s, rec.f_g)
        ref = meth.smooth(rec.time_s, rec.f_g)
    np.testing.assert_allclose(q, ref.q_rad, atol=1e-12)
    np.testing.assert_allclose(sq, ref.sd_rad, atol=1e-12)
    _, qd_t, qdd_t = motion.evaluate(rec.time_s)
    inner = slice(100, -100)                 # the start-up bank's frames keep their filtered values
    assert np.degrees(np.sqrt(np.mean((qd - qd_t)[inner] ** 2, axis=0))).max() < 3.0
    assert np.degrees(np.sqrt(np.mean((qdd - qdd_t)[inner] ** 2, axis=0))).max() < 40.0
    assert np.all(sqd > 0) and np.all(sqdd > 0)


def test_refinement_parameters_leave_out_exactly_the_hinge_axis():
    """The refinement's directions (_refine_parameters): moving the geometry along the elbow's axis (its
    centre and the forearm's units together) leaves every reading the same (Newton-Euler, independent of
    the basis), and each kept direction moves the readings; the basis is orthonormal."""
    from accmocap.calibrate.geometry import _geometry_vector, _refine_parameters, _with_geometry
    from accmocap.kinematics.forward import sensor_model
    idx, Q = _refine_parameters(TRUE)
    k = len(TRUE.units)
    assert len(idx) == 3 * k + 3 and Q.shape == (len(idx), len(idx) - 1)      # the elbow's origin, one hinge
    np.testing.assert_allclose(Q.T @ Q, np.eye(Q.shape[1]), atol=1e-12)
    rng = np.random.default_rng(0)
    q, qd, qdd = (rng.normal(0, s, (50, TRUE.ndof)) for s in (0.6, 2.0, 10.0))
    x = _geometry_vector(TRUE)
    f0 = sensor_model(TRUE, q, qd, qdd).f_unit_g
    null = np.zeros(len(idx))
    null[[3 * TRUE.units[2].index + 2, 3 * TRUE.units[3].index + 2]] = -1.0    # forearm units' z
    null[-1] = 1.0                                                            # the elbow's z
    np.testing.assert_allclose(Q.T @ null, 0.0, atol=1e-12)
    xn = x.copy()
    xn[idx] += 0.05 * null
    np.testing.assert_allclose(sensor_model(_with_geometry(TRUE, xn), q, qd, qdd).f_unit_g, f0, atol=1e-12)
    for c in range(Q.shape[1]):
        xc = x.copy()
        xc[idx] += 0.01 * Q[:, c]
        assert np.max(np.abs(sensor_model(_with_geometry(TRUE, xc), q, qd, qdd).f_unit_g - f0)) > 1e-4


def test_cli_shows_the_progress_of_each_iteration_and_step(tmp_path, capsys, compiled):
    """``calibrate --geometry`` on a recording without gyroscope columns prints one line per fixed-point
    iteration and per refinement step to stderr (the fit takes seconds to minutes), numbered on, and the
    numbers of iterations in the file's report agree with them."""
    from accmocap.cli import main
    from accmocap.io.tables import write_recording_csv
    (tmp_path / "arm_wrong.toml").write_text(_wrong().to_toml())
    write_recording_csv(tmp_path / "rec.csv", _sim("swing", 3, duration_s=20.0).recording)
    rc = main(["calibrate", str(tmp_path / "arm_wrong.toml"), str(tmp_path / "rec.csv"), "--geometry",
               "--out", str(tmp_path / "g.json")])
    err = capsys.readouterr().err
    assert rc == 0, err
    lines = [ln for ln in err.splitlines() if ln.startswith("geometry from accelerometers alone: iteration")]
    rep = json.loads((tmp_path / "g.json").read_text())["report"]
    assert [int(ln.split()[5].rstrip(",")) for ln in lines] == list(
        range(1, rep["iterations"] + len(rep["refinement"]["steps_m"]) + 1))
    assert float(lines[-1].split()[-2]) == pytest.approx(1e3 * rep["refinement"]["steps_m"][-1], abs=0.006)


def test_predictions_are_the_filters_one_step_predictions_and_cover_the_true_angles():
    """ModelBasedMethod.predictions (the refinement's innovations come from it): none during the start-up
    bank, one for every later frame of a clean recording; the predicted angles against the simulator's
    (independent) truth have normalised squared errors of mean 0.2-3 (the predicted covariance is
    neither blind nor wildly wide; measured 0.70-0.90 per DOF), and the whitened innovations at the true
    geometry have a variance of about 1 (measured 0.72: the white-jerk prior is a little wide)."""
    from accmocap.calibrate.geometry import ESTIMATOR_DEFAULTS
    from accmocap.estimate.model_method import ModelBasedMethod
    from accmocap.kinematics.forward import sensor_model
    sim = _sim("swing", 4, duration_s=8.0)
    rec = sim.recording
    meth = ModelBasedMethod(TRUE, **ESTIMATOR_DEFAULTS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        xp, Pp, has = meth.predictions(rec.time_s, rec.f_g)
    d = TRUE.ndof
    assert not has[:5].any() and has[100:].all()
    q_t, _, _ = make_motion("swing", TRUE).evaluate(rec.time_s)
    z2 = (xp[100:, :d] - q_t[100:]) ** 2 / np.diagonal(Pp[100:], axis1=1, axis2=2)[:, :d]
    assert np.all((0.2 < z2.mean(axis=0)) & (z2.mean(axis=0) < 3.0)), z2.mean(axis=0)
    h = sensor_model(TRUE, xp[100:, :d], xp[100:, d:2 * d], xp[100:, 2 * d:]).f_unit_g.reshape(len(xp) - 100, -1)
    e = rec.f_g[100:].reshape(len(h), -1) - h
    H = np.empty(h.shape + (3 * d,))
    for c in range(3 * d):
        x2 = xp[100:].copy()
        x2[:, c] += 1e-6
        H[:, :, c] = (sensor_model(TRUE, x2[:, :d], x2[:, d:2 * d], x2[:, 2 * d:]).f_unit_g.reshape(len(h), -1) - h) / 1e-6
    S = np.einsum("nij,njk,nlk->nil", H, Pp[100:, :3 * d, :3 * d], H) + np.eye(h.shape[1]) * 0.005 ** 2
    nis = np.einsum("ni,ni->n", e, np.linalg.solve(S, e[..., None])[..., 0]) / h.shape[1]
    assert 0.5 < nis.mean() < 1.5, nis.mean()


def test_tempering_widens_the_noise_to_the_misfit_then_returns_to_the_filters_own():
    """_tempered_start on a stand-in for the filter's innovations whose answer is known: residuals linear
    in the geometry plus unit white noise, whitened by the square root of the noise scale the filter runs
    with, so that at the filter's own noise a geometry 3 cm off has a whitened variance in the thousands.  The
    tempered stages must reach the true geometry (to the noise's precision), widen the noise above 1
    while doing so, and end where the filter's own noise fits."""
    from accmocap.calibrate.geometry import (REFINE_MAX_INNOVATION_VARIANCE, _geometry_vector, _refine_parameters,
                                             _tempered_start)
    model = TRUE
    rng = np.random.default_rng(3)
    idx, Q = _refine_parameters(model)
    x_true = _geometry_vector(model)
    A = rng.normal(size=(4000, len(idx))) * 2e3 / np.sqrt(len(idx))   # whitened innovations per metre
    e = rng.normal(size=4000)
    seen = []

    def residuals(xg, weights=None, noise_scale=1.0):
        seen.append(noise_scale)
        d = (xg - x_true)[idx]
        return (A @ (Q @ (Q.T @ d)) + e) / np.sqrt(noise_scale), 1, weights if weights is not None else (None, None)

    x0 = x_true.copy()
    x0[idx] += Q @ (Q.T @ rng.uniform(-0.03, 0.03, len(idx)))
    r0 = residuals(x0)[0]
    s2 = float(r0 @ r0) / len(r0)
    assert s2 > 100 * REFINE_MAX_INNOVATION_VARIANCE
    steps = []
    x, stages = _tempered_start(model, x0, residuals, s2, progress=lambda k, change: steps.append(change))
    assert steps and all(c > 0 for c in steps)                      # each Gauss-Newton step is reported
    assert stages and stages[0]["noise_scale"] > 10 and max(seen) > 10
    r = residuals(x)[0]
    assert float(r @ r) / len(r) <= REFINE_MAX_INNOVATION_VARIANCE            # at the filter's own noise
    assert np.max(np.abs((x - x_true)[idx])) < 1e-3                 # from 30 mm off to within 1 mm


def test_one_unit_per_segment_from_3_cm_off_is_tempered_and_recovered_within_5_mm(compiled):
    """The chain3 model (2-DOF hip, 2-DOF knee, hinge ankle, ONE unit per segment), 60 s of 'swing',
    every unit and joint started up to 3 cm off (seed 3 of benchmarks/geometry_accel_models.py): from
    there the filter with its own noise loses the chain on about a quarter of the frames (whitened
    variance 233; 0.44 at the true geometry), the fixed point runs further away, and before the tempered
    start this recording was refused.  Now: started from the model's geometry (the higher likelihood),
    tempered, then refined, every observable component within 5 mm of the simulator's geometry and
    within 3 standard errors (measured: 1.5 mm, 1.2 sd; about 50 s with numba)."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from geometry_accel_models import ACC as ACC3, observable, wrong
    from test_geometry import CHAIN
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = simulate(CHAIN, make_motion("swing", CHAIN), duration_s=60.0, rate_hz=100.0, seed=3, errors=ACC3)
    res = calibrate_geometry(wrong(CHAIN, np.random.default_rng(3)), sim.recording)
    ref = res.report["refinement"]
    assert ref["start"] == "the model's geometry" and ref["tempering"] and ref["converged"]
    assert ref["innovation_variance"] < 1.0
    for u in CHAIN.units:
        err = observable(res.units[u.name].position_m - u.position_m, CHAIN.joint_of_segment(u.segment))
        sd = np.asarray(res.units[u.name].std_errors["position_m"])
        assert np.all(np.abs(err) < 5e-3) and np.all(np.abs(err) <= 3 * sd), (u.name, err, sd)
    for j in CHAIN.joints[1:]:
        r = res.report["joints"][j.name]
        err = observable(np.asarray(r["origin_m"]) - j.origin_m, j)
        sd = np.asarray(r["origin_sd_m"])
        assert np.all(np.abs(err) < 5e-3) and np.all(np.abs(err) <= 3 * sd + 1e-12), (j.name, err, sd)
