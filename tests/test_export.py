"""Exports: BVH read back with an independent parser (PyPI ``bvh``) and joint positions computed from
the parsed file (scipy rotations) against accmocap's forward kinematics; OpenSim .mot/.sto headers and
values (and a real OpenSim file read by our reader); CSV and Parquet round trips."""

from __future__ import annotations

import json
from pathlib import Path
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from accmocap import AnglesTable, forward_kinematics, load_model, model_from_toml, write_angles_csv
from accmocap.cli import main
from accmocap.errors import AccmocapWarning, RecordingFormatError
from accmocap.export import (export_angles, read_angles_parquet, read_opensim, read_opensim_angles, write_bvh,
                             write_opensim)
from accmocap.kinematics import unit_world_poses

try:
    import bvh   # the independent BVH parser (PyPI 'bvh', in the 'test' extra)
except ImportError:   # pragma: no cover - CI installs it
    bvh = None


@pytest.fixture
def bvh_parser():
    """The PyPI ``bvh`` module; BVH read-back tests skip without it, except in CI (CI=true), where they fail."""
    if bvh is None:
        if os.environ.get("CI") == "true" and not os.environ.get("ACCMOCAP_CORE_ONLY"):
            pytest.fail("CI=true but the 'bvh' package (test extra) is not installed")
        pytest.skip("the independent BVH parser is missing: pip install bvh")
    return bvh

TWO_ROOTS = """
name = "two_roots"
[[joints]]
name = "hip"
parent = "world"
segment = "thigh"
origin = [0.1, 0.9, 0.05]
axes = "yxz"
branch = "plus"
[[joints]]
name = "knee"
parent = "thigh"
segment = "shank"
origin = [0.0, -0.42, 0.01]
axes = "z"
[[joints]]
name = "ankle"
parent = "shank"
segment = "foot"
origin = [0.0, -0.40, 0.0]
axes = "xz"
[[joints]]
name = "neck"
parent = "world"
segment = "head"
origin = [0.0, 1.5, 0.0]
axes = "xz"
[[units]]
name = "th"
segment = "thigh"
position = [0.02, -0.2, 0.03]
[[units]]
name = "sh_near"
segment = "shank"
position = [0.0, -0.1, 0.0]
[[units]]
name = "sh_far"
segment = "shank"
position = [0.01, -0.3, 0.02]
[[units]]
name = "hd"
segment = "head"
position = [0.05, 0.12, 0.0]
"""


def _angles(model, n=40, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 50.0
    q = np.radians(rng.uniform(-70, 70, (n, model.ndof)))
    return AnglesTable(t, q, model.dof_names)


def _positions_from_parsed_bvh(path, scale=1.0):
    """World positions of every joint and end site, per frame, from the file alone: BVH semantics
    (channels composed in listed order about moving axes, degrees), scipy for the rotations."""
    doc = bvh.Bvh(Path(path).read_text())
    out = {}

    def walk(node, R_parent, p_parent, frame_vals):
        name = node.name
        off = np.array([float(x) for x in node["OFFSET"]]) / scale
        chans = node["CHANNELS"][1:]
        idx = doc.get_joint_channels_index(name)
        vals = [float(frame_vals[idx + k]) for k in range(len(chans))]
        pos = np.zeros(3)
        rot_axes, rot_vals = "", []
        for c, v in zip(chans, vals):
            if c.endswith("position"):
                pos["XYZ".index(c[0])] = v / scale
            else:
                rot_axes += c[0]
                rot_vals.append(v)
        p = p_parent + R_parent @ (off + pos)
        R = R_parent @ (Rotation.from_euler(rot_axes, rot_vals, degrees=True).as_matrix() if rot_axes else np.eye(3))
        out.setdefault(name, []).append(p)
        for child in node.filter("JOINT"):
            walk(child, R, p, frame_vals)
        for end in node.filter("End"):
            eoff = np.array([float(x) for x in end["OFFSET"]]) / scale
            out.setdefault(name + "/end", []).append(p + R @ eoff)

    root = next(doc.root.filter("ROOT"))
    for f in range(doc.nframes):
        walk(root, np.eye(3), np.zeros(3), doc.frames[f])
    return doc, {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("model_spec, pad, scale", [("arm", True, 1.0), ("two_roots", True, 100.0),
                                                     ("two_roots", False, 1.0)])
def test_bvh_joint_positions_match_forward_kinematics(tmp_path, bvh_parser, model_spec, pad, scale):
    model = load_model("arm") if model_spec == "arm" else model_from_toml(TWO_ROOTS, "two_roots.toml")
    table = _angles(model)
    path = write_bvh(tmp_path / "x.bvh", table, model, length_scale=scale, pad=pad)
    doc, pos = _positions_from_parsed_bvh(path, scale)
    assert doc.nframes == len(table) and doc.frame_time == pytest.approx(0.02)
    fk = forward_kinematics(model, table.q_rad)
    for seg, state in fk.items():                         # joint centres
        np.testing.assert_allclose(pos[seg], state.p_world_m, atol=2e-6)
    _, p_units = unit_world_poses(model, table.q_rad)
    for seg in ("forearm",) if model_spec == "arm" else ("head",):   # end sites at the farthest unit
        far = max(model.units_on(seg), key=lambda u: np.linalg.norm(u.position_m))
        np.testing.assert_allclose(pos[seg + "/end"], p_units[:, far.index], atol=2e-6)
    if model_spec == "two_roots":   # a leaf without units: 0.1 m along gravity in its own frame
        foot = fk["foot"]
        np.testing.assert_allclose(pos["foot/end"], foot.p_world_m + foot.R_world_segment @ [0.0, -0.1, 0.0],
                                   atol=2e-6)
        assert "shank/end" not in pos
    for j in model.joints:                                # channels in the joint's own order first
        chans = doc.joint_channels(j.segment)
        rot = [c[0].lower() for c in chans if c.endswith("rotation")]
        assert "".join(rot[:j.ndof]) == j.axes and len(rot) == (3 if pad else j.ndof)
    if model_spec == "two_roots":
        assert doc.get_joints_names()[0] == "world"


def test_bvh_nan_dofs_become_zero_with_a_warning(tmp_path, bvh_parser):
    model = load_model("arm")
    table = _angles(model, n=5)
    table.q_rad[:, 1] = np.nan
    with pytest.warns(AccmocapWarning, match=r"5 NaN angle samples written as 0 \(shoulder_2 5\)"):
        path = write_bvh(tmp_path / "x.bvh", table, model)
    doc = bvh.Bvh(Path(path).read_text())
    assert doc.frames_joint_channels("upper_arm", ["Xrotation"]) == [[0.0]] * 5
    np.testing.assert_allclose(np.array(doc.frames_joint_channels("upper_arm", ["Zrotation"]))[:, 0],
                               np.degrees(table.q_rad[:, 0]), atol=1e-6)


def test_bvh_needs_the_model_of_the_angles(tmp_path):
    table = _angles(load_model("link2dof"))
    with pytest.raises(RecordingFormatError, match="export with the model the angles came from"):
        write_bvh(tmp_path / "x.bvh", table, load_model("arm"))


@pytest.mark.parametrize("kind", ["mot", "sto"])
def test_opensim_header_and_values(tmp_path, kind):
    model = load_model("arm")
    table = _angles(model, n=7)
    table.sd_rad = np.full_like(table.q_rad, np.radians(0.5))
    path = write_opensim(tmp_path / f"walk.{kind}", table)
    lines = path.read_text().splitlines()
    ncols = 1 + 3 * (2 if kind == "sto" else 1)
    assert lines[:6] == ["walk", "version=1", "nRows=7", f"nColumns={ncols}", "inDegrees=yes", "endheader"]
    assert lines[6].split("\t")[:4] == ["time", "shoulder_1", "shoulder_2", "elbow_1"]
    data = np.loadtxt(path, skiprows=7, delimiter="\t")   # plain numpy, tab-separated
    assert data.shape == (7, ncols)
    np.testing.assert_allclose(data[:, 1:4], np.degrees(table.q_rad), atol=1e-7)
    back = read_opensim_angles(path)
    np.testing.assert_allclose(back.q_rad, table.q_rad, atol=1e-9)
    assert (back.sd_rad is not None) == (kind == "sto")


def test_opensim_reader_reads_a_real_opensim_file(shared_data):
    """arm26_InverseKinematics.mot from OpenSim's examples (SIMM-style header)."""
    header, cols, data = read_opensim(shared_data / "opensim_opensense" / "mot" / "arm26_InverseKinematics.mot")
    assert header["name"] == "inverse kinematics" and int(header["nRows"]) == data.shape[0] == 121
    assert int(header["nColumns"]) == len(cols) == data.shape[1] == 12
    assert cols[:3] == ["time", "r_shoulder_elev", "r_elbow_flex"]
    assert data[0, 0] == pytest.approx(0.0) and data[-1, 0] == pytest.approx(1.0)   # header 'range 0 1'


def test_parquet_round_trip_keeps_values_types_and_units(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet", reason="Parquet needs the optional pyarrow (pip install \"accmocap[parquet]\")")
    model = load_model("arm")
    table = _angles(model, n=50)
    table.sd_rad = np.abs(table.q_rad) * 0.01
    table.extra = {"elbow_flags": np.arange(50) % 3, "ua_near_status": np.zeros(50, int)}
    path = export_angles(table, model, "parquet", tmp_path / "a.parquet")
    back = read_angles_parquet(path)
    np.testing.assert_allclose(back.q_rad, table.q_rad, rtol=0, atol=1e-13)
    np.testing.assert_allclose(back.sd_rad, table.sd_rad, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(back.time_s, table.time_s)
    np.testing.assert_array_equal(back.extra["elbow_flags"], table.extra["elbow_flags"])
    schema = pq.read_schema(path)
    assert schema.field("time").metadata[b"unit"] == b"s"
    assert schema.field("elbow_1").metadata[b"unit"] == b"deg"
    assert str(schema.field("elbow_flags").type) == "int64"
    meta = {k.decode(): v.decode() for k, v in schema.metadata.items()}
    assert json.loads(meta["dof_names"]) == model.dof_names and meta["model"] == "arm"
    # an independent read: the file's degrees are the table's radians converted
    raw = pq.read_table(path).column("shoulder_1").to_numpy()
    np.testing.assert_allclose(raw, np.degrees(table.q_rad[:, 0]), atol=1e-12)


def test_cli_export_csv_parquet_csv_is_lossless_and_bad_usage_exits_2(tmp_path, capsys):
    pytest.importorskip("pyarrow", reason="Parquet needs the optional pyarrow (pip install \"accmocap[parquet]\")")
    model = load_model("arm")
    table = _angles(model, n=20)
    table.extra = {"shoulder_flags": np.arange(20) % 2, "elbow_flags": np.zeros(20, int)}
    src = tmp_path / "angles.csv"
    write_angles_csv(src, table)
    assert main(["export", str(src), "--model", "arm", "--out", str(tmp_path / "a.parquet")]) == 0
    assert main(["export", str(tmp_path / "a.parquet"), "--model", "arm", "--format", "csv",
                 "--out", str(tmp_path / "b.csv")]) == 0
    assert (tmp_path / "b.csv").read_bytes() == src.read_bytes()
    assert main(["export", str(src), "--model", "arm", "--out", str(tmp_path / "a.bvh"), "--length-unit", "cm"]) == 0
    assert "OFFSET 0.000000 -30.000000 0.000000" in (tmp_path / "a.bvh").read_text()
    capsys.readouterr()
    assert main(["export", str(src), "--model", "arm", "--out", str(tmp_path / "a.xyz")]) == 2
    assert "cannot tell the format" in capsys.readouterr().err
    assert main(["export", str(src), "--model", "link2dof", "--out", str(tmp_path / "a.mot")]) == 2
    assert "missing DOF column(s) of model 'link2dof': joint_1, joint_2" in capsys.readouterr().err
