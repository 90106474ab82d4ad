"""Single-unit honesty on real data (BROAD, ../shared/data/broad): the raw accelerometer's inclination
against the optical truth is good at rest and bad in fast translation."""

import numpy as np
import pytest

from accmocap.errors import InputFileError
from accmocap.experiments.broad import inclination_error_deg, run_broad, true_up_sensor


def test_true_up_convention():
    # identity: sensor z is up; a 90 deg turn about sensor x (w, x = cos45, sin45) tips sensor +y up... in ENU
    up = true_up_sensor(np.array([[1.0, 0, 0, 0], [np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0]]))
    assert np.allclose(up[0], [0, 0, 1])
    assert np.allclose(up[1], [0, 1, 0], atol=1e-12)      # R = Rx(90): third row (0, sin, cos) = (0, 1, 0)
    assert np.allclose(inclination_error_deg(np.array([[0, 0, 2.0]]), np.array([[0, 1.0, 1.0]])), 45.0)


def test_broad_rest_small_fast_translation_large(shared_data, tmp_path):
    res = run_broad(shared_data / "broad", tmp_path, trials=["02", "15"], stride=4, echo=lambda *a: None)
    assert (tmp_path / "broad.json").exists()
    tr = res["trials"]
    slow, fast = tr["02_undisturbed_slow_rotation_B"]["estimators"], tr["15_undisturbed_fast_translation_A"]["estimators"]
    for est in (slow, fast):
        rest = est["raw"]["rest"]
        assert rest["samples"] > 1000
        assert 0.2 < rest["rms_deg"] < 0.8           # README: about 0.4-0.5 deg RMS at rest
    assert fast["raw"]["motion"]["rms_deg"] > 20.0   # README: tens of degrees in fast translation
    assert fast["raw"]["motion"]["p95_deg"] > 60.0
    assert slow["raw"]["motion"]["rms_deg"] < fast["raw"]["motion"]["rms_deg"] / 5
    # the gravity capture method on a one-unit model is the raw estimator
    assert fast["method:gravity"]["motion"]["rms_deg"] == pytest.approx(fast["raw"]["motion"]["rms_deg"], rel=1e-6)
    assert "dual" in res["not_applicable_to_one_unit"]


def test_broad_missing_folder(tmp_path):
    with pytest.raises(InputFileError, match="does not exist"):
        run_broad(tmp_path / "nope", None, echo=lambda *a: None)
