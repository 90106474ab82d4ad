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
    """20 s of motion 'swing' (every DOF +-30 deg at 0.3-0.6 Hz), from the wrong model; cached per seed."""
    if seed not in SWING:
        sim = _sim("swing", seed)
        assert sim.recording.omega_radps is None
        SWING[seed] = calibrate_geometry(_wrong(), sim.recording, accel_options={"max_sd_m": 0.05})
    return SWING[seed]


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


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_without_gyroscopes_the_standard_errors_cover_the_error(seed):
    """Every observable component within 3 of its standard errors.  Measured (mm, |err| / se, seeds 1-3):
    errors 0.1-14.5, |err|/se at most 0.9; the norm-equality fit's own standard errors (rates held fixed)
    cover them 3-7 times too tightly (seed 2: fa_far y -2.9 mm against 0.4 mm), which is why they are
    carried through the fixed point (docs/calibration.md)."""
    res = _fit(seed)
    assert res.report["path"] == PATH_ACCEL
    for what, err, se in _errors(res):
        ok = np.isfinite(err)
        assert np.all(se[ok] > 0), what
        assert np.all(np.abs(err[ok]) < 3 * se[ok]), (what, err, se)


def test_without_gyroscopes_within_5_mm_where_the_standard_errors_say_so():
    """The issue's 5 mm: every observable component whose standard error is under 2 mm is within 5 mm
    (2.5 se); on seed 2 every component is within 5 mm (measured: 4.6 mm at most, the elbow's y)."""
    checked = 0
    for seed in (1, 2, 3):
        for what, err, se in _errors(_fit(seed)):
            ok = np.isfinite(err) & (se < 2e-3)
            checked += int(ok.sum())
            assert np.all(np.abs(err[ok]) < 5e-3), (seed, what, err, se)
    assert checked >= 10
    worst = max(np.nanmax(np.abs(err)) for _, err, _ in _errors(_fit(2)))
    assert worst < 5e-3, worst


def test_the_file_records_the_path(tmp_path):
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
