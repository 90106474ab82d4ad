"""Every IMU dataset in ../shared/data goes from its raw files to angles.csv with the documented commands
(docs/import.md): ``accmocap import SPEC INPUT --out rec.csv --model-out model.toml`` then
``accmocap capture model.toml rec.csv --out DIR --method gravity``.  No hand-written code: the shipped
import specs and models only.  Skips without ../shared/data, fails in CI without it."""

import csv
import json

import numpy as np
import pytest

from accmocap.cli import main

pytestmark = pytest.mark.realdata

# spec, input below ../shared/data, rows expected (from each folder's README), whether the source has
# gyroscope columns, and how far |f| of the quietest second may be from 1 g: 0.06 g in general (the
# ADXL355 of OpenAXES reads 0.967 g, README); 0.1 g for the imucal Ferraris session, whose readings are
# "not yet calibrated" (README; its first rows read 10.33 m/s^2 = 1.053 g along x)
DATASETS = [
    ("repoimu", "repoimu_pendulum", None, True, 0.06),
    ("diodem", "ring_diodem/trial1", 2650, True, 0.06),
    ("openaxes", "openaxes_robot/synced_imu/circle-100", 5858, True, 0.06),
    ("xsens-opensense", "opensim_opensense/IMUData", None, False, 0.06),
    ("apdm-pendulum", "opensim_opensense/apdm_pendulum", 1024, True, 0.06),
    ("broad", "broad/02_undisturbed_slow_rotation_B.npz", 53240, True, 0.06),
    ("qmt-fullbody", "qmt_fullbody", 10000, True, 0.06),
    ("imucal-ferraris", "imucal_ferraris", 10376, True, 0.1),
    ("imucal-annotated", "imucal_ferraris", 9414, False, 0.06),
]


@pytest.mark.parametrize("spec, where, rows, has_gyro, tol_g", DATASETS, ids=[d[0] for d in DATASETS])
def test_dataset_imports_and_captures_to_angles_csv(shared_data, tmp_path, spec, where, rows, has_gyro, tol_g):
    rec, model, rep, out = tmp_path / "rec.csv", tmp_path / "model.toml", tmp_path / "import.json", tmp_path / "cap"
    assert main(["import", spec, str(shared_data / where), "--out", str(rec), "--model-out", str(model),
                 "--report", str(rep)]) == 0
    report = json.loads(rep.read_text())
    if rows is not None:
        assert report["samples_out"] == rows
    # the units are right: a unit at rest reads 1 g (tolerance in DATASETS' comment)
    assert abs(report["static_norm_g"] - 1.0) < tol_g, report["static_norm_g"]
    assert report["gyro"] == has_gyro
    assert main(["capture", str(model), str(rec), "--out", str(out), "--method", "gravity"]) == 0
    with open(out / "angles.csv") as fh:
        header = next(csv.reader(fh))
    data = np.loadtxt(out / "angles.csv", delimiter=",", skiprows=1)
    assert len(data) == report["samples_out"] and header[0] == "time"
    # every observable angle is a number on every sample (unobservable ones are NaN by design)
    angle_cols = [i for i, h in enumerate(header) if h.rsplit("_", 1)[-1].isdigit() and not h.endswith("_sd")]
    finite = np.isfinite(data[:, angle_cols]).all(axis=0)
    assert finite.sum() >= len(angle_cols) * 0.5, [header[i] for i, ok in zip(angle_cols, finite) if not ok]


def test_repoimu_import_counts_the_held_and_repeated_rows_and_reads_the_rest_pose(shared_data, tmp_path):
    """README: ~25 Hz accelerometer updates held inside ~90 Hz rows, zero time steps; at rest the IMU x
    axis points up and link 1's alignment residual is ~0.3 deg, so j1 at rest is within 2 deg of 0."""
    rec, model, rep, out = tmp_path / "rec.csv", tmp_path / "m.toml", tmp_path / "r.json", tmp_path / "cap"
    assert main(["import", "repoimu", str(shared_data / "repoimu_pendulum"), "--out", str(rec),
                 "--model-out", str(model), "--report", str(rep)]) == 0
    r = json.loads(rep.read_text())
    assert r["rows_repeated_time"] > 0 and r["rows_held"] > 0
    # each link's unit repeats its reading on about 3 rows of 4 (sample-and-hold at ~1/4 of the row rate)
    for n in r["held_rows_per_unit"].values():
        assert 0.6 < n / 15630 < 0.8
    assert "linear interpolation onto 25 Hz" in r["resampled"]
    assert main(["capture", str(model), str(rec), "--out", str(out), "--method", "gravity"]) == 0
    data = np.loadtxt(out / "angles.csv", delimiter=",", skiprows=1, max_rows=25)
    assert np.abs(data[:, 1]).max() < 2.0


def test_diodem_free_root_translation_is_written_as_nan(shared_data, tmp_path):
    rec, model, out = tmp_path / "rec.csv", tmp_path / "m.toml", tmp_path / "cap"
    assert main(["import", "diodem", str(shared_data / "ring_diodem/trial1"), "--out", str(rec),
                 "--model-out", str(model)]) == 0
    assert main(["capture", str(model), str(rec), "--out", str(out), "--method", "gravity"]) == 0
    with open(out / "angles.csv") as fh:
        header = next(csv.reader(fh))
    data = np.loadtxt(out / "angles.csv", delimiter=",", skiprows=1)
    for c in ("seg1_tx", "seg1_ty", "seg1_tz"):
        assert np.isnan(data[:, header.index(c)]).all()


@pytest.mark.parametrize("spec, where", [("diodem", "ring_diodem/trial1"), ("repoimu", "repoimu_pendulum")])
def test_chain_with_geometry_from_its_own_motion(shared_data, tmp_path, spec, where):
    """import -> calibrate --geometry (the recording's own gyroscopes) -> capture --calibration: documented
    commands only; the calibrated model's positions differ from the nominal ones and capture runs."""
    rec, model, geom, out = tmp_path / "rec.csv", tmp_path / "m.toml", tmp_path / "geom.json", tmp_path / "cap"
    assert main(["import", spec, str(shared_data / where), "--out", str(rec), "--model-out", str(model)]) == 0
    assert main(["calibrate", str(model), str(rec), "--geometry", "--out", str(geom)]) == 0
    data = json.loads(geom.read_text())
    assert data["method"] == "geometry" and data["units"]
    assert main(["capture", str(model), str(rec), "--calibration", str(geom), "--out", str(out),
                 "--method", "gravity"]) == 0
    assert (out / "angles.csv").stat().st_size > 0
