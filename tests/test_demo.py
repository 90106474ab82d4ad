"""`accmocap demo`: the report's files, and its metrics recomputed from the files it wrote."""

import json

import numpy as np
import pytest

from accmocap import load_model, read_angles_csv
from accmocap.cli import main


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--out", str(out)]) == 0
    return out


def test_demo_writes_the_report(demo_dir):
    for name in ("metrics.json", "angles.png", "stick.png", "index.html", "simulation/recording.csv",
                 "simulation/truth.csv", "simulation/errors.json"):
        assert (demo_dir / name).is_file(), name
    for png in ("angles.png", "stick.png"):
        assert (demo_dir / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (demo_dir / png).stat().st_size > 10_000
    html = (demo_dir / "index.html").read_text()
    assert 'src="angles.png"' in html and 'src="stick.png"' in html and "RMSE" in html


def test_demo_metrics_match_its_files(demo_dir):
    report = json.loads((demo_dir / "metrics.json").read_text())
    arm = load_model("arm")
    assert report["model"] == "arm" and report["motion"] == "arm-swing"
    truth = read_angles_csv(demo_dir / "simulation" / "truth.csv", arm)
    for method, per in report["rmse_deg"].items():
        assert set(per) == set(arm.dof_names)
        est = read_angles_csv(demo_dir / f"angles_{method}.csv", arm)
        err = np.degrees(est.q_rad - truth.q_rad)
        for k, dof in enumerate(arm.dof_names):
            assert per[dof]["rmse"] == pytest.approx(np.sqrt(np.mean(err[:, k] ** 2)), abs=1e-4)
            assert per[dof]["max"] == pytest.approx(np.abs(err[:, k]).max(), abs=1e-4)
    # the seed's Fig. 12 point: the forearm, swung 0-180 deg, is far off when motion is ignored
    g = report["rmse_deg"]["gravity"]
    assert g["elbow_1"]["rmse"] > 5 * g["shoulder_2"]["rmse"]


def test_angle_errors_are_wrapped():
    """An estimate of 179 deg against a truth of -179 deg (unwrapped: 181) is 2 deg off, not 358."""
    from accmocap import AnglesTable
    from accmocap.report.metrics import angle_errors
    t = np.arange(4.0)
    truth = AnglesTable(t, np.radians([[170.0], [181.0], [190.0], [200.0]]), ["hinge_1"])
    est = AnglesTable(t, np.radians([[171.0], [179.0], [-171.0], [-160.0]]), ["hinge_1"])
    e = angle_errors(est, truth)["hinge_1"]
    np.testing.assert_allclose(e["max"], 2.0, atol=1e-9)
    np.testing.assert_allclose(e["rmse"], np.sqrt((1 + 4 + 1 + 0) / 4), atol=1e-9)
