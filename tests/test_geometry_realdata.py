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


def halves(shared, spec, where):
    sp = load_import_spec(spec)
    rec = import_recording(sp, [shared / where]).recording
    return split_half_agreement(load_model(str(sp.model_path())), rec)


def report(shared=None):
    from pathlib import Path
    shared = shared or Path(__file__).resolve().parents[1].parent / "shared" / "data"
    for spec, where in CHAINS:
        print(f"== {spec}")
        for r in halves(shared, spec, where):
            print(f"  {r['what']:16s} half1 {np.round(np.multiply(r['half1_m'], 1e3), 1)} mm, half2 "
                  f"{np.round(np.multiply(r['half2_m'], 1e3), 1)} mm, se {np.round(np.multiply(r['se_m'], 1e3), 1)} mm, "
                  f"z {np.round(r['z'], 1)}")


@pytest.mark.parametrize("spec, where", CHAINS, ids=[c[0] for c in CHAINS])
def test_split_halves_give_estimates_with_standard_errors(shared_data, spec, where):
    rows = halves(shared_data, spec, where)
    assert rows
    for r in rows:
        assert np.all(np.isfinite(r["half1_m"])) and np.all(np.isfinite(r["half2_m"]))
        assert np.all(np.asarray(r["se_m"]) > 0)


def test_diodem_halves_agree_within_their_standard_errors_on_the_whole(shared_data):
    """DIODEM (fast motion, rigid and foam units, gyroscopes): over every observable component of every
    unit position and joint centre, the median |difference| / combined standard error is below 2 (it
    would be ~0.67 for honest Gaussian errors).  Not every component agrees: see the issue note."""
    z = np.concatenate([np.asarray(r["z"], float) for r in halves(shared_data, "diodem", "ring_diodem/trial1")])
    z = z[np.isfinite(z)]
    assert np.median(z) < 2.0, np.median(z)


def test_repoimu_without_its_gyroscopes_is_refused_not_guessed(shared_data):
    """The accelerometer-only path on a real chain with a fixed base (the RepoIMU triple pendulum; the
    other two chains have free roots, which that path refuses): its gyroscope columns dropped.  Measured:
    the first fit's standard errors are below 0.2 m, but the iteration does not settle (its changes grow
    from ~6 mm to ~80 mm after 30 iterations): the accelerometer is sample-and-hold at ~25 Hz and the
    geometry is not published, so there is nothing to hold a result against.  What is asserted is only
    the contract: a CalibrationError naming the fix, not an estimate."""
    import dataclasses

    from accmocap.calibrate.geometry import calibrate_geometry
    from accmocap.errors import CalibrationError
    sp = load_import_spec("repoimu")
    rec = import_recording(sp, [shared_data / "repoimu_pendulum"]).recording
    rec = dataclasses.replace(rec, omega_radps=None, has_gyro=None)
    with pytest.raises(CalibrationError, match="accelerometers alone.*or add gyroscopes"):
        calibrate_geometry(load_model(str(sp.model_path())), rec, accel_options={"max_iter": 5})
