"""OpenSense (OpenSim's IMU inverse kinematics) on an orientations file accmocap exported gives back
accmocap's own angles, on the shared Rajagopal 2015 model (the OpenSense example's model).

The accmocap model holds the Rajagopal joints whose rotations it represents exactly: ground_pelvis
(rotations only), hip_r, back, acromial_r (each a CustomJoint ``Rz Rx Ry`` about the moving axes,
with identity joint frames). The motion is short (0.5 s at 50 Hz) to keep the test fast.
"""

from __future__ import annotations

import numpy as np
import pytest

from accmocap.cli import main
from accmocap.io.tables import AnglesTable, write_angles_csv

from _osim import need_opensim

MODEL_TOML = """
name = "rajagopal_upper"
description = "pelvis, right thigh, torso, right upper arm of Rajagopal_2015.osim (rotations only)"
gravity = [0.0, -1.0, 0.0]

[[joints]]
name = "pelvis"
parent = "world"
segment = "pelvis"
origin = [0.0, 0.94, 0.0]
axes = "zxy"

[[joints]]
name = "hip_r"
parent = "pelvis"
segment = "thigh_r"
origin = [-0.056276, -0.07849, 0.07726]
axes = "zxy"

[[joints]]
name = "back"
parent = "pelvis"
segment = "trunk"
origin = [-0.1007, 0.0815, 0.0]
axes = "zxy"

[[joints]]
name = "acromial_r"
parent = "trunk"
segment = "upper_arm_r"
origin = [0.003155, 0.3715, 0.17]
axes = "zxy"
"""

MAP_TOML = """
[coordinates]
pelvis_1 = "pelvis_tilt"
pelvis_2 = "pelvis_list"
pelvis_3 = "pelvis_rotation"
hip_r_1 = "hip_flexion_r"
hip_r_2 = "hip_adduction_r"
hip_r_3 = "hip_rotation_r"
back_1 = "lumbar_extension"
back_2 = "lumbar_bending"
back_3 = "lumbar_rotation"
acromial_r_1 = "arm_flex_r"
acromial_r_2 = "arm_add_r"
acromial_r_3 = "arm_rot_r"
[bodies]
thigh_r = "femur_r"
trunk = "torso"
upper_arm_r = "humerus_r"
"""

# Tolerance: OpenSim's IK stops iterating with orientation errors of up to ~5e-4 rad (0.03 deg) per
# IMU (its own *_orientationErrors.sto, checked below); a chain of up to three tracked bodies spreads
# that over its coordinates. Measured on this motion: 0.066 deg at most. 0.15 deg leaves room for
# other platforms' solvers while still failing for any convention error (a swapped axis or sign,
# or a wrong heading, shows as degrees to tens of degrees).
TOL_DEG = 0.15


@pytest.mark.realdata
def test_opensense_ik_reproduces_accmocap_angles(tmp_path, shared_data, monkeypatch, capsys):
    osim = need_opensim()
    (tmp_path / "model.toml").write_text(MODEL_TOML)
    (tmp_path / "map.toml").write_text(MAP_TOML)
    t = np.arange(26) / 50.0
    amp = np.radians([10, 5, 0, 30, -10, 8, 15, 6, -5, 40, -20, 10])
    q = amp * np.sin(2 * np.pi * 1.0 * t)[:, None]       # starts in the default pose (all zero)
    q[:, 2] = np.nan                                     # pelvis heading: unobservable, NaN as capture writes it
    dofs = [f"{j}_{k}" for j in ("pelvis", "hip_r", "back", "acromial_r") for k in (1, 2, 3)]
    write_angles_csv(tmp_path / "angles.csv", AnglesTable(t, q, dofs))
    sto = tmp_path / "walk_orientations.sto"
    assert main(["export", str(tmp_path / "angles.csv"), "--model", str(tmp_path / "model.toml"),
                 "--format", "opensense", "--out", str(sto), "--map", str(tmp_path / "map.toml")]) == 0
    assert "pelvis_3 cannot be observed" in capsys.readouterr().err      # the heading rule is said

    # the OpenSense workflow: IMUPlacer on the first frame (the default pose), then IMU IK
    monkeypatch.chdir(tmp_path)
    placer = osim.IMUPlacer()
    placer.set_model_file(str(shared_data / "opensim_opensense" / "Rajagopal_2015.osim"))
    placer.set_orientation_file_for_calibration(str(sto))
    placer.set_sensor_to_opensim_rotations(osim.Vec3(0, 0, 0))   # accmocap's world is OpenSim's ground
    placer.run(False)
    placer.getCalibratedModel().printToXML(str(tmp_path / "calibrated.osim"))
    ik = osim.IMUInverseKinematicsTool()
    ik.set_model_file(str(tmp_path / "calibrated.osim"))
    ik.set_orientations_file(str(sto))
    ik.set_sensor_to_opensim_rotations(osim.Vec3(0, 0, 0))
    ik.set_results_directory(str(tmp_path / "ik"))
    ik.set_time_range(0, float(t[0]))
    ik.set_time_range(1, float(t[-1]))
    ik.run(False)

    res = osim.TimeSeriesTable(str(tmp_path / "ik" / "ik_walk_orientations.mot"))
    assert res.getTableMetaDataString("inDegrees") == "yes"
    np.testing.assert_allclose(np.array(res.getIndependentColumn()), t, atol=1e-9)
    errs = osim.TimeSeriesTable(str(tmp_path / "ik" / "ik_walk_orientations_orientationErrors.sto"))
    worst_rad = max(np.max(np.abs(errs.getDependentColumn(c).to_numpy())) for c in errs.getColumnLabels())
    assert worst_rad < 2e-3, f"OpenSim's own orientation error is {worst_rad} rad: the IK did not track"

    want_deg = np.degrees(np.nan_to_num(q))             # the heading rule: unobservable heading is 0
    names = MAP_TOML.split("[bodies]")[0]
    worst = {}
    for k, d in enumerate(dofs):
        coord = names.split(f"\n{d} = \"")[1].split('"')[0]
        got = res.getDependentColumn(coord).to_numpy()
        worst[coord] = float(np.max(np.abs(got - want_deg[:, k])))
    assert max(worst.values()) < TOL_DEG, worst


@pytest.mark.realdata
def test_opensense_ik_on_a_model_converted_from_osim(tmp_path, shared_data, monkeypatch, capsys):
    """arm26 converted by `model from-osim` (non-cardinal joint axes): OpenSense IK on the exported
    orientations gives back the angles on arm26 itself."""
    osim = need_opensim()
    from _osim import kinematics_only_copy
    src = kinematics_only_copy(shared_data / "opensim_opensense" / "mot" / "arm26.osim", tmp_path / "arm26.osim")
    assert main(["model", "from-osim", str(src), "--out", str(tmp_path / "arm26.toml")]) == 0
    t = np.arange(26) / 50.0
    q = np.radians(np.column_stack([20 + 30 * np.sin(2 * np.pi * t), 60 - 40 * np.cos(2 * np.pi * t)]))
    q[0] = 0.0                                          # the first frame in the default pose, for IMUPlacer
    write_angles_csv(tmp_path / "angles.csv", AnglesTable(t, q, ["r_shoulder_1", "r_elbow_1"]))
    sto = tmp_path / "arm_orientations.sto"
    assert main(["export", str(tmp_path / "angles.csv"), "--model", str(tmp_path / "arm26.toml"), "--format",
                 "opensense", "--out", str(sto), "--map", str(tmp_path / "arm26_osim_map.toml")]) == 0
    monkeypatch.chdir(tmp_path)
    placer = osim.IMUPlacer()
    placer.set_model_file(str(src))
    placer.set_orientation_file_for_calibration(str(sto))
    placer.set_sensor_to_opensim_rotations(osim.Vec3(0, 0, 0))
    placer.run(False)
    placer.getCalibratedModel().printToXML(str(tmp_path / "calibrated.osim"))
    ik = osim.IMUInverseKinematicsTool()
    ik.set_model_file(str(tmp_path / "calibrated.osim"))
    ik.set_orientations_file(str(sto))
    ik.set_sensor_to_opensim_rotations(osim.Vec3(0, 0, 0))
    ik.set_results_directory(str(tmp_path / "ik"))
    ik.set_time_range(0, float(t[0]))
    ik.set_time_range(1, float(t[-1]))
    ik.run(False)
    res = osim.TimeSeriesTable(str(tmp_path / "ik" / "ik_arm_orientations.mot"))
    for k, coord in enumerate(("r_shoulder_elev", "r_elbow_flex")):
        err = np.max(np.abs(res.getDependentColumn(coord).to_numpy() - np.degrees(q[:, k])))
        assert err < TOL_DEG, (coord, err)
