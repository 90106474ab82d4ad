"""Every .mot/.sto accmocap writes is read by OpenSim itself (``TimeSeriesTable``, ``Storage``,
``TimeSeriesTableQuaternion``): header, inDegrees, column labels, strictly increasing time, values."""

from __future__ import annotations

import numpy as np
import pytest

from accmocap.cli import main
from accmocap.errors import ModelError, RecordingFormatError
from accmocap.export import FORMATS, export_angles, read_osim_names, write_opensim
from accmocap.io.opensense import matrix_from_quat_wxyz
from accmocap.io.tables import AnglesTable, write_angles_csv
from accmocap.kinematics.forward import forward_kinematics
from accmocap.model.load import load_model

from _osim import kinematics_only_copy, need_opensim

# the formats whose files OpenSim reads; a new OpenSim format must be added to this test
OPENSIM_FORMATS = {"mot", "sto", "opensense"}


def _table(model, n=40, seed=3, sd=True):
    rng = np.random.default_rng(seed)
    t = 0.005 + np.arange(n) / 120.0
    q = np.radians(rng.uniform(-60, 60, (n, model.ndof)))
    s = np.radians(rng.uniform(0.1, 3, (n, model.ndof))) if sd else None
    return AnglesTable(t, q, model.dof_names, s)


ARM26_MAP = """
[coordinates]
shoulder_1 = "r_shoulder_elev"
elbow_1 = { name = "r_elbow_flex", sign = -1 }
[bodies]
upper_arm = "r_humerus"
forearm = "r_ulna_radius_hand"
"""


def test_the_list_of_opensim_formats_is_complete():
    # fails when an export format that OpenSim should read is added without a check here
    assert {f for f in FORMATS if f in ("mot", "sto") or "opensim" in FORMATS[f].lower()
            or "opensense" in f} == OPENSIM_FORMATS


@pytest.mark.parametrize("kind,sd", [("mot", True), ("sto", True), ("sto", False)])
def test_opensim_reads_mot_and_sto(tmp_path, kind, sd):
    osim = need_opensim()
    model = load_model("arm")
    tab = _table(model, sd=sd)
    p = export_angles(tab, model, kind, tmp_path / f"arm.{kind}")
    with_sd = kind == "sto" and sd
    want = list(model.dof_names) + ([f"{d}_sd" for d in model.dof_names] if with_sd else [])

    ts = osim.TimeSeriesTable(str(p))
    assert list(ts.getColumnLabels()) == want
    assert ts.getTableMetaDataString("inDegrees") == "yes"
    assert ts.getNumRows() == len(tab)
    t = np.array(ts.getIndependentColumn())
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(t, tab.time_s, atol=1e-8)           # 8 decimals written
    for k, d in enumerate(model.dof_names):
        np.testing.assert_allclose(ts.getDependentColumn(d).to_numpy(), np.degrees(tab.q_rad[:, k]),
                                   atol=1e-8)                        # degrees, 8 decimals
        if with_sd:
            np.testing.assert_allclose(ts.getDependentColumn(f"{d}_sd").to_numpy(),
                                       np.degrees(tab.sd_rad[:, k]), atol=1e-8)

    st = osim.Storage(str(p))
    assert st.isInDegrees()
    labels = st.getColumnLabels()
    assert [labels.get(i) for i in range(labels.getSize())] == ["time"] + want
    assert st.getSize() == len(tab)
    assert st.getFirstTime() == pytest.approx(tab.time_s[0], abs=1e-8)
    assert st.getLastTime() == pytest.approx(tab.time_s[-1], abs=1e-8)


def test_mapped_columns_are_the_osim_models_coordinates(tmp_path, shared_data):
    """With a mapping file the labels are arm26's coordinates; OpenSim's Storage drives arm26 with it."""
    osim = need_opensim()
    model = load_model("arm")
    (tmp_path / "map.toml").write_text(ARM26_MAP)
    names = read_osim_names(tmp_path / "map.toml")
    tab = _table(model, sd=False)
    with pytest.warns(UserWarning, match="shoulder_2"):            # unmapped DOF keeps its name, said
        p = write_opensim(tmp_path / "arm26.mot", tab, names=names)
    arm26 = osim.Model(str(kinematics_only_copy(shared_data / "opensim_opensense/mot/arm26.osim",
                                                tmp_path / "arm26.osim")))
    coords = {c.getName() for c in arm26.getCoordinateSet()}
    ts = osim.TimeSeriesTable(str(p))
    labels = list(ts.getColumnLabels())
    assert labels == ["r_shoulder_elev", "shoulder_2", "r_elbow_flex"]
    assert {"r_shoulder_elev", "r_elbow_flex"} <= coords and "shoulder_2" not in coords
    np.testing.assert_allclose(ts.getDependentColumn("r_elbow_flex").to_numpy(),
                               -np.degrees(tab.q_rad[:, 2]), atol=1e-8)   # sign = -1
    # OpenSim's own degrees -> radians conversion for the model's rotational coordinates
    st = osim.Storage(str(p))
    arm26.initSystem()
    arm26.getSimbodyEngine().convertDegreesToRadians(st)
    col = osim.ArrayDouble()
    st.getDataColumn("r_shoulder_elev", col)
    np.testing.assert_allclose([col.get(i) for i in range(col.getSize())], tab.q_rad[:, 0], atol=1e-9)


def test_opensim_reads_opensense_orientations(tmp_path):
    osim = need_opensim()
    model = load_model("arm")
    tab = _table(model, sd=False)
    p = export_angles(tab, model, "opensense", tmp_path / "arm_orientations.sto")
    ts = osim.TimeSeriesTableQuaternion(str(p))
    assert list(ts.getColumnLabels()) == [f"{s}_imu" for s in model.segments]
    assert np.all(np.diff(np.array(ts.getIndependentColumn())) > 0)
    segs = forward_kinematics(model, tab.q_rad)
    rows = [ts.getRowAtIndex(i) for i in range(ts.getNumRows())]
    for j, s in enumerate(model.segments):
        q = np.array([[r.getElt(0, j).get(k) for k in range(4)] for r in rows])
        # the quaternion OpenSim parsed is the segment's rotation from forward kinematics
        np.testing.assert_allclose(matrix_from_quat_wxyz(q), segs[s].R_world_segment, atol=1e-12)


def test_cli_export_with_map_and_time_check(tmp_path, capsys):
    osim = need_opensim()
    model = load_model("arm")
    tab = _table(model)
    write_angles_csv(tmp_path / "angles.csv", tab)
    (tmp_path / "map.toml").write_text(ARM26_MAP)
    for kind in ("mot", "sto"):
        out = tmp_path / f"x.{kind}"
        assert main(["export", str(tmp_path / "angles.csv"), "--model", "arm", "--out", str(out),
                     "--map", str(tmp_path / "map.toml")]) == 0
        assert "r_elbow_flex" in list(osim.TimeSeriesTable(str(out)).getColumnLabels())
    out = tmp_path / "x_orientations.sto"
    assert main(["export", str(tmp_path / "angles.csv"), "--model", "arm", "--format", "opensense", "--out", str(out),
                 "--map", str(tmp_path / "map.toml")]) == 0
    assert list(osim.TimeSeriesTableQuaternion(str(out)).getColumnLabels()) == ["r_humerus_imu",
                                                                                "r_ulna_radius_hand_imu"]
    # a mapping naming a DOF the model lacks is an error, exit 2, one line
    (tmp_path / "bad.toml").write_text('[coordinates]\nknee_1 = "knee_angle_r"\n')
    capsys.readouterr()
    assert main(["export", str(tmp_path / "angles.csv"), "--model", "arm", "--out", str(tmp_path / "y.mot"),
                 "--map", str(tmp_path / "bad.toml")]) == 2
    err = capsys.readouterr().err
    assert "knee_1" in err and "Traceback" not in err


def test_time_that_does_not_increase_as_written_is_refused(tmp_path):
    model = load_model("pendulum")
    tab = AnglesTable(np.array([0.0, 1e-10, 0.01]), np.zeros((3, 1)), model.dof_names)
    with pytest.raises(RecordingFormatError, match="increase strictly"):
        write_opensim(tmp_path / "a.mot", tab)


def test_mapping_file_errors(tmp_path):
    (tmp_path / "m.toml").write_text('[coordinates]\na_1 = "x"\nb_1 = "x"\n')
    with pytest.raises(ModelError, match="several DOFs to x"):
        read_osim_names(tmp_path / "m.toml")
    (tmp_path / "m.toml").write_text('[coordinates]\na_1 = { name = "x", sign = 2 }\n')
    with pytest.raises(ModelError, match="a_1"):
        read_osim_names(tmp_path / "m.toml")


def test_opensense_segment_left_out_by_the_mapping(tmp_path):
    osim = need_opensim()
    model = load_model("arm")
    (tmp_path / "m.toml").write_text('[bodies]\nupper_arm = ""\nforearm = "r_ulna_radius_hand"\n')
    with pytest.warns(UserWarning, match="1 segment.*left out.*upper_arm"):
        p = export_angles(_table(model, sd=False), model, "opensense", tmp_path / "a_orientations.sto",
                          names=read_osim_names(tmp_path / "m.toml"))
    assert list(osim.TimeSeriesTableQuaternion(str(p)).getColumnLabels()) == ["r_ulna_radius_hand_imu"]
