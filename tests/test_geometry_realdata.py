"""Geometry calibration on the real chains of ../shared/data: the estimates from the first and the second
half of a recording, compared with their standard errors (issue 13, item 6).  Print the table with
``PYTHONPATH=src python -c "import sys; sys.path.insert(0, 'tests'); import test_geometry_realdata as t; t.report()"``
"""

import numpy as np
import pytest

from accmocap import load_model
from accmocap.calibrate.geometry import split_half_agreement
from accmocap.io.importer import import_recording, load_import_spec

pytestmark = pytest.mark.realdata

CHAINS = [("repoimu", "repoimu_pendulum"), ("diodem", "ring_diodem/trial1"),
          ("openaxes", "openaxes_robot/synced_imu/circle-100")]


def halves(shared, spec, where, **options):
    sp = load_import_spec(spec)
    rec = import_recording(sp, [shared / where]).recording
    return split_half_agreement(load_model(str(sp.model_path())), rec, **options)


def report(shared=None, **options):
    """Print the halves table (``options``: :func:`calibrate_geometry`'s, e.g. ``priors=NO_PRIORS``)."""
    from pathlib import Path

    from accmocap.errors import CalibrationError
    shared = shared or Path(__file__).resolve().parents[1].parent / "shared" / "data"
    for spec, where in CHAINS:
        print(f"== {spec}")
        try:
            rows = halves(shared, spec, where, **options)
        except CalibrationError as e:
            print(f"  refused: {e}")
            continue
        for r in rows:
            print(f"  {r['what']:16s} half1 {np.round(np.multiply(r['half1_m'], 1e3), 1)} mm, half2 "
                  f"{np.round(np.multiply(r['half2_m'], 1e3), 1)} mm, se {np.round(np.multiply(r['se_m'], 1e3), 1)} mm, "
                  f"z {np.round(r['z'], 1)}")
        z = _z(rows)
        print(f"  {len(z)} components: median z {np.median(z):.2f}, within 1/2/3 se: "
              f"{int(np.sum(z < 1))}/{int(np.sum(z < 2))}/{int(np.sum(z < 3))}")


def _z(rows):
    z = np.concatenate([np.asarray(r["z"], float) for r in rows])
    return z[np.isfinite(z)]


@pytest.mark.parametrize("spec, where", CHAINS[:2], ids=[c[0] for c in CHAINS[:2]])
def test_split_halves_give_estimates_with_standard_errors(shared_data, spec, where):
    rows = halves(shared_data, spec, where)
    assert rows
    for r in rows:
        assert np.all(np.isfinite(r["half1_m"])) and np.all(np.isfinite(r["half2_m"]))
        assert np.all(np.asarray(r["se_m"]) > 0)


@pytest.mark.parametrize("spec, where", CHAINS[:2], ids=[c[0] for c in CHAINS[:2]])
def test_halves_agree_within_their_standard_errors(shared_data, spec, where):
    """RepoIMU (sample-and-hold pendulum, 10 observable components) and DIODEM (fast motion, rigid and
    foam units, 27): |difference| / standard error of the difference, per observable component.  Honest
    Gaussian errors give a median 0.67, 95 % within 2.  Measured (Newey-West standard errors, default
    priors): RepoIMU median 0.93, 9/10 within 2, all within 3; DIODEM median 0.71, 25/27 within 2, all
    within 3.  (The lag-1 standard errors these replaced: RepoIMU median 2.2, 5/10 within 2; DIODEM 0.76,
    19/27 within 2, 24/27 within 3.)"""
    z = _z(halves(shared_data, spec, where))
    assert np.median(z) < 1.2, np.median(z)
    assert np.mean(z < 2.0) >= 0.85, z
    assert np.all(z < 3.0), z


def test_openaxes_slow_circle_is_refused_with_one_line(shared_data):
    """OpenAXES (a circle at 100 mm/s: the wrist turns at ~0.15 rad/s): the lever arms are not excited
    (standard errors 0.1-1 m), and the gyroscope path says so with one line, as the accelerometer-only
    path does with max_sd_m, instead of returning estimates that are noise."""
    from accmocap.calibrate.geometry import calibrate_geometry
    from accmocap.errors import CalibrationError
    spec, where = CHAINS[2]
    sp = load_import_spec(spec)
    rec = import_recording(sp, [shared_data / where]).recording
    with pytest.raises(CalibrationError, match=r"does not excite the lever arms enough on any joint \(wrist: "
                                               r"standard error .* mm on .*max_sd_m=20 mm.*record faster motion"):
        calibrate_geometry(load_model(str(sp.model_path())), rec)


def test_repoimu_without_its_gyroscopes_is_refused_not_guessed(shared_data, compiled):
    """The accelerometer-only path on a real chain with a fixed base (the RepoIMU triple pendulum; the
    other two chains have free roots, which that path refuses): its gyroscope columns dropped.  Measured:
    the fixed-point stage does not settle (changes of 125, 38, 36, 38 mm; run on, ~6 mm to ~80 mm after 30
    iterations), and the refinement ends at a whitened-innovation variance of 56 (1 where the filter's
    model fits): the accelerometer is sample-and-hold at ~25 Hz, a mismatch the filter does not describe,
    and the geometry is not published, so there is nothing to hold a result against.  Since the tempered
    start (session 14) the whole recording takes 240 s and ends at a variance of 34.8 (one tempering stage
    at 64 times the noise: the misfit stays, so tempering stops); its first 60 s, used here, at 45.4 in
    about 100 s.  What is asserted is only the contract: a CalibrationError naming the fix, not an
    estimate."""
    import dataclasses

    from accmocap.calibrate.geometry import calibrate_geometry
    from accmocap.errors import CalibrationError
    sp = load_import_spec("repoimu")
    rec = import_recording(sp, [shared_data / "repoimu_pendulum"]).recording
    rec = dataclasses.replace(rec, omega_radps=None, has_gyro=None)
    first = rec.time_s <= rec.time_s[0] + 60.0                   # the first minute (time; see the docstring)
    rec = dataclasses.replace(rec, time_s=rec.time_s[first], f_g=rec.f_g[first])
    with pytest.raises(CalibrationError, match="accelerometers alone.*or add gyroscopes"):
        calibrate_geometry(load_model(str(sp.model_path())), rec)
