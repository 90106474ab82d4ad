"""Geometry calibration (issue 13, item 6): joint centres and lever arms from free motion, against the
simulator's true geometry (independent: the model the readings were made from)."""

import json
import warnings

import numpy as np
import pytest

from accmocap import BodyModel, ErrorModel, load_model, make_motion, simulate
from accmocap.calibrate.geometry import calibrate_geometry
from accmocap.cli import main
from accmocap.errors import CalibrationError
from accmocap.io.calibration import load_calibrations
from accmocap.io.tables import write_recording_csv
from accmocap.simulate.gyro import GyroErrorModel

CHAIN = BodyModel.build("chain3", [
    {"name": "hip", "parent": "world", "segment": "thigh", "origin": [0, 0, 0], "axes": "zx",
     "limits": [[-90, 90], [-90, 90]]},
    {"name": "knee", "parent": "thigh", "segment": "shank", "origin": [0.01, -0.40, 0.02], "axes": "zx",
     "limits": [[-90, 90], [-90, 90]]},
    {"name": "ankle", "parent": "shank", "segment": "foot", "origin": [0.0, -0.38, -0.01], "axes": "z",
     "limits": [[-90, 90]]}],
    [{"name": "t", "segment": "thigh", "position": [0.03, -0.2, 0.05]},
     {"name": "s", "segment": "shank", "position": [-0.02, -0.15, 0.04]},
     {"name": "f", "segment": "foot", "position": [0.06, -0.04, 0.0]}])


# Units after an intrinsic calibration: accelerometer noise 5 mg, 12-bit ADC over +-5 g; gyroscope noise
# 0.1 deg/s, bias up to 1 deg/s with its random walk, accelerometer-gyroscope misalignment 0.5 deg. Scale,
# misalignment and accelerometer bias are left out: uncalibrated (20 mg bias, 2 % scale) they bias the lever
# arms of units t and s by 37-74 mm on the chain3 model (seeds 1-3; the centripetal accelerations, ~0.2 m/s^2, are of the
# size of a 20 mg bias), so geometry is calibrated after the intrinsics.
ACC = ErrorModel(bias_mg=0.0, scale_pct=0.0, misalign_deg=0.0)
GYRO = GyroErrorModel(scale_pct=0.0, misalign_deg=0.0, g_sens_dps_per_g=0.0)


def _sim(model, seed, duration_s=20.0):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(model, make_motion("swing", model), duration_s=duration_s, rate_hz=100.0, seed=seed,
                        errors=ACC, gyro=GYRO)


@pytest.mark.parametrize("model", [load_model("arm"), CHAIN], ids=["arm", "chain3"])
@pytest.mark.parametrize("seed", [1, 2])
def test_recovers_joint_centres_and_lever_arms_within_5_mm(model, seed):
    """Sensor errors ACC and GYRO above. 5 mm: the issue's target; the errors seen are 0.2-2.5 mm."""
    sim = _sim(model, seed)
    res = calibrate_geometry(model, sim.recording)

    def observable(err, joint):
        """A hinge's centre can sit anywhere on its axis (every point of the axis belongs to both segments):
        only the error across the axis is defined."""
        if joint.ndof == 1:
            a = joint.axis_vectors[0]          # the same vector in the parent and (at any angle) the child
            err = err - (err @ a) * a
        return np.abs(err).max()

    for u in model.units:
        j = model.joint_of_segment(u.segment)
        err = observable(res.units[u.name].position_m - u.position_m, j)
        assert err < 5e-3, (u.name, err)
        assert np.all(np.asarray(res.units[u.name].std_errors["position_m"]) > 0)
    for j in model.joints[1:]:
        r = res.report["joints"][j.name]
        err = observable(np.asarray(r["origin_m"]) - j.origin_m, j)
        assert err < 5e-3, (j.name, r["origin_m"])
    # a hinge: its axis direction is found unobservable and said so; 2-DOF joints are fully observed
    for j in model.joints:
        assert (res.report["joints"][j.name]["axial"] is None) == (j.ndof == 1 and j.parent != "world")


def test_cli_writes_the_calibration_file_and_capture_applies_it(tmp_path, capsys):
    true = load_model("arm")
    sim = _sim(true, 3, duration_s=12.0)
    write_recording_csv(tmp_path / "rec.csv", sim.recording)
    # the user's model has wrong geometry (lever arms 3-4 cm off, elbow 3 cm off)
    d = true.to_dict()
    d["joints"][1]["origin"] = [0.0, -0.27, 0.0]
    for u in d["units"]:
        u["position"] = [0.0, u["position"][1] + 0.04, 0.0]
    wrong = BodyModel.build("arm_wrong", d["joints"], d["units"], d["gravity"])
    (tmp_path / "wrong.toml").write_text(wrong.to_toml())
    assert main(["calibrate", str(tmp_path / "wrong.toml"), str(tmp_path / "rec.csv"), "--geometry",
                 "--out", str(tmp_path / "geom.json")]) == 0
    out = capsys.readouterr().out
    assert "joint elbow: origin" in out and "unit fa_far: position" in out
    data = json.loads((tmp_path / "geom.json").read_text())
    assert data["format"] == "accmocap-calibration" and "elbow" in data["joints"]
    assert set(data["units"]) == set(true.unit_names)
    cal = load_calibrations([tmp_path / "geom.json"], wrong)
    fixed = cal.apply_mounting(wrong)
    for u in true.units:
        assert np.abs(fixed.unit(u.name).position_m - u.position_m).max() < 5e-3
    assert np.abs(fixed.joint("elbow").origin_m - true.joint("elbow").origin_m).max() < 5e-3
    assert main(["capture", str(tmp_path / "wrong.toml"), str(tmp_path / "rec.csv"), "--calibration",
                 str(tmp_path / "geom.json"), "--out", str(tmp_path / "cap")]) == 0


def test_without_gyroscope_the_accelerometer_only_path_is_taken():
    """Without gyroscope columns the accelerometer-only path runs (its accuracy and refusals:
    tests/test_geometry_accel.py): on 2 s of motion it says that it ran and that 2 s do not pin the
    elbow down (standard error 50 mm measured)."""
    from accmocap.errors import CalibrationError
    m = load_model("arm")
    sim = simulate(m, make_motion("swing", m), duration_s=2.0, rate_hz=50.0, seed=0)
    with pytest.raises(CalibrationError, match=r"geometry from accelerometers alone: the motion does not excite"):
        calibrate_geometry(m, sim.recording)


def test_with_gyroscopes_the_report_names_the_path():
    res = calibrate_geometry(CHAIN, _sim(CHAIN, 1, duration_s=5.0).recording)
    assert res.report["path"] == "gyroscope"


# ---- standard errors (gyroscope path): Newey-West sandwich and the intrinsic errors marginalised ----

from dataclasses import replace as _replace  # noqa: E402

from accmocap.calibrate.geometry import (NO_PRIORS, IntrinsicPriors, _calibrate_geometry,  # noqa: E402
                                         long_run_covariance)
from accmocap.errors import ObservabilityWarning  # noqa: E402
from accmocap.kinematics.forward import G0_MPS2  # noqa: E402


def test_long_run_covariance_matches_the_ar1_closed_form():
    """An AR(1) series ``g_t = rho g_{t-1} + e_t`` (unit innovations) has long-run variance
    ``1 / (1 - rho)^2`` per sample (25 at rho = 0.8); white noise 1.  Measured: within 3 % and 1 %."""
    from scipy.signal import lfilter
    rng = np.random.default_rng(0)
    e = rng.normal(size=(40000, 2))
    S, L = long_run_covariance(lfilter([1.0], [1.0, -0.8], e, axis=0))
    np.testing.assert_allclose(np.diag(S) / len(e), 25.0, rtol=0.08)
    assert 20 < L < 400
    S, L = long_run_covariance(e)
    np.testing.assert_allclose(np.diag(S) / len(e), 1.0, rtol=0.03)
    assert L <= 5
    assert abs(S[0, 1]) / len(e) < 0.03


PRIORS = IntrinsicPriors()
_R3 = np.sqrt(3.0)       # the simulator draws uniformly in +-a: sd a / sqrt(3)
ACC_PRIOR = ErrorModel(bias_mg=_R3 * PRIORS.acc_bias_mg, scale_pct=_R3 * PRIORS.acc_scale_pct, misalign_deg=0.0)
GYRO_PRIOR = GyroErrorModel(bias_dps=_R3 * PRIORS.gyro_bias_dps, scale_pct=_R3 * PRIORS.gyro_scale_pct,
                            misalign_deg=0.0, g_sens_dps_per_g=0.0)


def _z_values(model, res):
    """|error| / standard error of every observable component (unit positions, child joint centres)."""
    zs = []
    for u in model.units:
        j = model.joint_of_segment(u.segment)
        ok = np.abs(j.axis_vectors[0]) < 0.9 if j.ndof == 1 else np.ones(3, bool)
        err = res.units[u.name].position_m - u.position_m
        zs += list(np.abs(err[ok]) / np.asarray(res.units[u.name].std_errors["position_m"])[ok])
    for j in model.joints[1:]:
        r = res.report["joints"][j.name]
        ok = np.abs(j.axis_vectors[0]) < 0.9 if j.ndof == 1 else np.ones(3, bool)
        err = np.asarray(r["origin_m"]) - j.origin_m
        zs += list(np.abs(err[ok]) / np.asarray(r["origin_sd_m"])[ok])
    return zs


@pytest.mark.parametrize("case", ["intrinsic errors of the priors' size", "noise only, no priors"])
def test_standard_errors_cover_the_errors_over_seeds(case):
    """Monte Carlo (the independent check): seeds 1-3, models arm and chain3, 20 s of 'swing'; |error| /
    standard error over the 75 observable components.  Honest Gaussian errors give a median 0.67 and 95 %
    within 2.  Measured: with intrinsic errors drawn at the priors' size (errors up to 28 mm), median 0.77,
    all within 2 (max 1.9); noise only with NO_PRIORS, median 0.70, max 3.1 (6 seeds: 95 % within 2).
    The lag-1 standard errors this replaced gave a median of 2.8 (17 % within 1) in the first case."""
    with_priors = case.startswith("intrinsic")
    zs = []
    for model in (load_model("arm"), CHAIN):
        for seed in (1, 2, 3):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sim = (simulate(model, make_motion("swing", model), duration_s=20.0, rate_hz=100.0, seed=seed,
                                errors=ACC_PRIOR, gyro=GYRO_PRIOR) if with_priors else _sim(model, seed))
            zs += _z_values(model, calibrate_geometry(model, sim.recording,
                                                      priors=PRIORS if with_priors else NO_PRIORS))
    zs = np.asarray(zs)
    assert 0.45 < np.median(zs) < 1.0, np.median(zs)
    assert np.mean(zs < 2.0) >= 0.88, np.mean(zs < 2.0)
    assert zs.max() < 4.0, zs.max()


@pytest.mark.parametrize("source, axis", [("acc_bias", 0), ("acc_scale", 2), ("gyro_bias", 1), ("gyro_scale", 0)])
def test_intrinsic_sensitivity_matches_refits(source, axis):
    """The covariance's intrinsic part is ``D Sigma D^T``, ``D`` the estimates' sensitivity to each unit's
    intrinsic errors (central differences of the residuals, then the fit's Gauss-Newton Jacobian:
    ``D = -(J^T J)^+ J^T dr/dtheta``).  Checked against fitting again with the error put into one unit's
    readings, +-1 prior sd (unit s of chain3, the parent of one joint and the child of another): every
    unit position's and joint centre's sensitivity, against the largest.  Measured: accelerometer bias
    and scale 0.2 % and 0.1 % (asserted 5 %), gyroscope bias and scale 16 % and 4 % (asserted 20 %; the
    Gauss-Newton form leaves out the residuals' curvature, as the Gauss-Newton covariance does, and the
    hinge's nearest-point rule turns with the data; a gyroscope error of the prior's size moves the
    geometry by micrometres)."""
    rec = _sim(CHAIN, 1).recording
    _, parts = _calibrate_geometry(CHAIN, rec)
    k = CHAIN.unit("s").index
    q = 3 * ("acc_bias", "acc_scale", "gyro_bias", "gyro_scale").index(source) + axis
    h = PRIORS.sd_vector()[q]
    fits = []
    for sgn in (1.0, -1.0):
        f, w = rec.f_g.copy(), rec.omega_radps.copy()
        if source == "acc_bias":
            f[:, k, axis] += sgn * h / G0_MPS2
        elif source == "acc_scale":
            f[:, k, axis] *= 1 + sgn * h
        elif source == "gyro_bias":
            w[:, k, axis] += sgn * h
        else:
            w[:, k, axis] *= 1 + sgn * h
        fits.append(calibrate_geometry(CHAIN, _replace(rec, f_g=f, omega_radps=w)))
    got, want = [], []
    for u in CHAIN.units:
        want.append((fits[0].units[u.name].position_m - fits[1].units[u.name].position_m) / (2 * h))
        got.append(parts[f"unit {u.name}"][1][:, 12 * k + q])
    for j in CHAIN.joints[1:]:
        want.append(np.subtract(fits[0].report["joints"][j.name]["origin_m"],
                                fits[1].report["joints"][j.name]["origin_m"]) / (2 * h))
        got.append(parts[f"joint {j.name}"][1][:, 12 * k + q])
    got, want = np.asarray(got), np.asarray(want)
    assert np.abs(want).max() > 0
    tol = 0.05 if source.startswith("acc") else 0.2
    assert np.abs(got - want).max() < tol * np.abs(want).max(), (got, want)


def test_gyroscope_path_refuses_motion_that_does_not_excite_the_lever_arms():
    """As the accelerometer-only path does with max_sd_m (20 mm): a quasi-static recording with
    gyroscopes is refused with one line naming the fix."""
    m = load_model("arm")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = simulate(m, make_motion("static:20,5,40", m), duration_s=10.0, rate_hz=100.0, seed=0, errors=ACC,
                       gyro=GYRO)
    with pytest.raises(CalibrationError, match=r"does not excite the lever arms enough on any joint.*"
                                               r"max_sd_m=20 mm.*record faster motion") as e:
        calibrate_geometry(m, sim.recording)
    assert "\n" not in str(e.value)


def test_a_weak_joint_is_left_out_with_one_line_and_the_others_kept():
    """A joint whose worst standard error (across its axis for a hinge) exceeds max_sd_m is not
    estimated: its units keep the model's geometry (absent from the result), the joint's ``skipped``
    and an ObservabilityWarning say why; the other joints' fits are as without the limit (a child joint
    of the weak one places its centre from its parent units' model positions)."""
    rec = _sim(CHAIN, 2).recording
    full = calibrate_geometry(CHAIN, rec)
    worst = {jn: max(np.max(r["origin_sd_m"] or [0.0]),
                     *(np.max(full.units[u].std_errors["position_m"]) for u in r["units"][-1:]))
             for jn, r in full.report["joints"].items()}
    weak = max(worst, key=worst.get)
    limit = 0.5 * (worst[weak] + sorted(worst.values())[-2])
    with pytest.warns(ObservabilityWarning, match=f"joint {weak} not estimated: the motion does not excite"):
        res = calibrate_geometry(CHAIN, rec, max_sd_m=limit)
    assert res.report["joints"][weak]["weak"] and "skipped" in res.report["joints"][weak]
    assert CHAIN.joint(weak).segment not in {CHAIN.unit(u).segment for u in res.units}
    assert len(res.warnings) == 1
    for jn, r in res.report["joints"].items():
        if jn != weak:
            for u, o in r["lever_arms_m"].items():     # (the fit's start differs: 1e-6 m is its tolerance)
                np.testing.assert_allclose(o, full.report["joints"][jn]["lever_arms_m"][u], atol=1e-6)
            if CHAIN.joint(jn).parent != CHAIN.joint(weak).segment:
                np.testing.assert_allclose(r["origin_m"], full.report["joints"][jn]["origin_m"], atol=1e-6)


def test_cli_geometry_applies_intrinsics_first_and_takes_the_priors(tmp_path, capsys):
    """``calibrate --geometry --calibration INTR``: the intrinsics are applied before the fit (a 30 mg
    bias put into unit s's readings and taken out by the file gives the geometry of the clean
    readings); ``--prior-*`` set the priors (recorded in the file; all 0: the noise part alone)."""
    from accmocap.io.calibration import CalibrationResult, write_calibration
    from accmocap.model.unit_calibration import UnitCalibration
    (tmp_path / "chain3.toml").write_text(CHAIN.to_toml())
    rec = _sim(CHAIN, 1, duration_s=10.0).recording
    k = CHAIN.unit("s").index
    f = rec.f_g.copy()
    f[:, k, 0] += 0.03
    write_recording_csv(tmp_path / "rec.csv", _replace(rec, f_g=f))
    write_calibration(tmp_path / "intr.json", CalibrationResult("test", {"s": UnitCalibration(
        name="s", K=np.eye(3), bias_g=np.array([0.03, 0.0, 0.0]))}))
    base = [str(tmp_path / "chain3.toml"), str(tmp_path / "rec.csv"), "--geometry"]
    assert main(["calibrate", *base, "--out", str(tmp_path / "g0.json")]) == 0
    assert main(["calibrate", *base, "--calibration", str(tmp_path / "intr.json"), "--prior-acc-bias-mg", "0",
                 "--prior-acc-scale-pct", "0", "--prior-gyro-bias-dps", "0", "--prior-gyro-scale-pct", "0",
                 "--out", str(tmp_path / "g1.json")]) == 0
    capsys.readouterr()
    g0, g1 = (json.loads((tmp_path / n).read_text()) for n in ("g0.json", "g1.json"))
    clean = calibrate_geometry(CHAIN, rec, priors=NO_PRIORS)
    np.testing.assert_allclose(g1["units"]["s"]["position_m"], clean.units["s"].position_m, atol=2e-5)
    assert np.abs(np.subtract(g0["units"]["s"]["position_m"], clean.units["s"].position_m)).max() > 1e-3
    assert g1["report"]["intrinsic_priors"] == {"acc_bias_mg": 0.0, "acc_scale_pct": 0.0, "gyro_bias_dps": 0.0,
                                                "gyro_scale_pct": 0.0}
    assert g0["report"]["intrinsic_priors"]["acc_bias_mg"] == PRIORS.acc_bias_mg
    np.testing.assert_allclose(g1["units"]["s"]["std_errors"]["position_m"],
                               clean.units["s"].std_errors["position_m"], rtol=1e-3)


def test_nuisance_jacobian_matches_differences_of_the_whole_residual_vector():
    """The per-unit shortcut (only ``c_k`` changes) against central differences of
    lever_arm_residuals itself, for pairs and a fixed base; 1e-9 relative."""
    from accmocap.calibrate.geometry import _nuisance_jacobian, lever_arm_residuals
    rng = np.random.default_rng(3)
    N, K = 50, 3
    f = rng.normal(0, 3, (N, K, 3)) + [0, 9.8, 0]
    w, wd = rng.normal(0, 2, (N, K, 3)), rng.normal(0, 10, (N, K, 3))
    o = rng.normal(0, 0.2, (K, 3))
    sd = PRIORS.sd_vector()
    for pairs, fixed in (([(0, 1), (0, 2)], []), ([], [0, 1, 2]), ([(0, 2)], [1])):
        got = _nuisance_jacobian(f, w, wd, o, pairs, fixed, sd)
        want = np.zeros_like(got)
        for k in range(K):
            for q in range(12):
                src, a = divmod(q, 3)
                out = []
                for sgn in (1.0, -1.0):
                    f2, w2, wd2 = f.copy(), w.copy(), wd.copy()
                    if src == 0:
                        f2[:, k, a] += sgn * sd[q]
                    elif src == 1:
                        f2[:, k, a] *= 1 + sgn * sd[q]
                    elif src == 2:
                        w2[:, k, a] += sgn * sd[q]
                    else:
                        w2[:, k, a] *= 1 + sgn * sd[q]
                        wd2[:, k, a] *= 1 + sgn * sd[q]
                    out.append(lever_arm_residuals(f2, w2, wd2, o, pairs, fixed))
                want[:, 12 * k + q] = (out[0] - out[1]) / (2 * sd[q])
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
