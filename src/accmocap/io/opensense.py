"""Segment orientations for OpenSense (OpenSim's IMU inverse kinematics): ``*_orientations.sto``.

The layout is the one OpenSim's ``STOFileAdapterQuaternion`` writes and ``IMUPlacer`` /
``IMUInverseKinematicsTool`` read::

    DataRate=100.000000
    DataType=Quaternion
    version=3
    OpenSimVersion=4.6
    endheader
    time<TAB>pelvis_imu<TAB>femur_r_imu ...
    0.00000000<TAB>w,x,y,z<TAB>w,x,y,z ...

One column per model segment, named ``<body>_imu`` (``<body>``: the segment's name, or its OpenSim
body through a mapping file, :mod:`accmocap.io.osim_names`, where ``""`` leaves the segment out).  Each cell is the unit quaternion
``w,x,y,z`` of ``R_ground_segment``: the segment frame (origin at its joint centre, axes as in
``docs/conventions.md``) in OpenSim's ground frame, computed by forward kinematics from the
captured angles.  Units on one segment share it: the estimate is one orientation per segment.

Frames.  accmocap's world (x forward, y up, z right) is OpenSim's ground (x forward, y up, z
right), so the quaternions need no ``sensor_to_opensim_rotations`` (leave it ``0 0 0``).  A model
whose gravity is not ``[0, -1, 0]`` is first turned by the smallest rotation that takes its "up" to
``+y``.

Heading.  Accelerometers cannot observe rotation about the vertical (``docs/conventions.md``,
"Unobservable DOFs"): such a DOF is NaN in every sample of the angles.  **It is written as 0**: the
subject's heading is the model's zero heading, facing +x of ground.  Those DOFs are listed in a
warning.  A NaN in only some samples (a sample without data) makes that segment's quaternion, and
its descendants', ``NaN,NaN,NaN,NaN`` in those rows (counted in a warning).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import AccmocapWarning, ObservabilityWarning, RecordingFormatError, warn
from ..kinematics.forward import forward_kinematics
from ..model.body import BodyModel
from .files import read_text_file, write_text_table
from .osim_names import OsimNames
from .tables import AnglesTable

__all__ = ["opensense_orientations", "write_opensense", "read_opensense", "quat_wxyz_from_matrix",
           "matrix_from_quat_wxyz"]


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``w, x, y, z`` (..., 4) of rotation matrices (..., 3, 3); NaN where R has NaN."""
    from scipy.spatial.transform import Rotation
    R = np.asarray(R, float)
    flat = R.reshape(-1, 3, 3)
    out = np.full((flat.shape[0], 4), np.nan)
    ok = np.all(np.isfinite(flat), axis=(1, 2))
    if ok.any():
        xyzw = Rotation.from_matrix(flat[ok]).as_quat()
        out[ok] = xyzw[:, [3, 0, 1, 2]]
    return out.reshape(R.shape[:-2] + (4,))


def matrix_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions ``w, x, y, z`` (..., 4)."""
    from scipy.spatial.transform import Rotation
    q = np.asarray(q, float)
    flat = q.reshape(-1, 4)
    return Rotation.from_quat(flat[:, [1, 2, 3, 0]]).as_matrix().reshape(q.shape[:-1] + (3, 3))


def _up_to_y(up: np.ndarray) -> np.ndarray:
    """The smallest rotation taking the unit vector ``up`` to ``+y``."""
    y = np.array([0.0, 1.0, 0.0])
    c = float(np.dot(up, y))
    v = np.cross(up, y)
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
    ang = np.arctan2(s, c)
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K


def opensense_orientations(table: AnglesTable, model: BodyModel) -> tuple[dict[str, np.ndarray], list[str], int]:
    """``(quaternions, heading_dofs, nan_rows)``: per segment (N, 4) ``w,x,y,z`` of R_ground_segment.

    ``heading_dofs``: DOFs that were NaN in every sample and were set to 0 (the heading rule);
    ``nan_rows``: samples with some other NaN DOF (their affected segments are NaN).
    """
    if list(table.dof_names) != list(model.dof_names):
        raise RecordingFormatError(f"the angles have DOFs {', '.join(table.dof_names)}; model '{model.name}' has "
                                   f"{', '.join(model.dof_names)}")
    q = np.array(table.q_rad, float)
    all_nan = np.all(np.isnan(q), axis=0) if len(q) else np.zeros(q.shape[1], bool)
    heading = [d for d, a in zip(model.dof_names, all_nan) if a]
    q[:, all_nan] = 0.0
    nan_rows = int(np.any(np.isnan(q), axis=1).sum())
    segs = forward_kinematics(model, q)
    A = _up_to_y(model.up_world)
    out = {}
    for seg in model.segments:
        quat = quat_wxyz_from_matrix(A @ segs[seg].R_world_segment)
        # one hemisphere from sample to sample (q and -q are the same rotation; readers that
        # interpolate prefer no sign jumps)
        for k in range(1, len(quat)):
            if np.dot(quat[k], quat[k - 1]) < 0:
                quat[k] = -quat[k]
        out[seg] = quat
    return out, heading, nan_rows


def write_opensense(path: str | Path, table: AnglesTable, model: BodyModel, *, names: OsimNames | None = None,
                    decimals: int = 8) -> Path:
    """Write the segments' orientations as an OpenSense orientations ``.sto`` (module docstring)."""
    p = Path(path)
    if p.suffix.lower() != ".sto":
        raise RecordingFormatError("an OpenSense orientations file must end in .sto (e.g. walk_orientations.sto)",
                                   path=str(p))
    if names is not None:
        names.check_against(segments=model.segments)
    quats, heading, nan_rows = opensense_orientations(table, model)
    if heading:
        warn(f"{p.name}: {', '.join(heading)} cannot be observed (NaN in every sample; rotation about the vertical): "
             "written as 0 deg, so the heading is the model's zero heading, facing +x of ground", ObservabilityWarning)
    if nan_rows:
        warn(f"{p.name}: {nan_rows} sample(s) have NaN angles; the segments they move are written as NaN quaternions",
             AccmocapWarning)
    time_s = np.asarray(table.time_s, float)
    if len(time_s) > 1 and not np.all(np.diff(np.round(time_s, decimals)) > 0):
        raise RecordingFormatError(f"time must increase strictly (as written with {decimals} decimals)", path=str(p))
    rate = 1.0 / float(np.median(np.diff(time_s))) if len(time_s) > 1 else 0.0
    segments = [s for s in model.segments if not names or names.body(s)]
    left_out = [s for s in model.segments if s not in segments]
    if left_out:
        warn(f"{p.name}: {len(left_out)} segment(s) left out (mapped to \"\" in {names.source}): "
             f"{', '.join(left_out)}", AccmocapWarning)
    if not segments:
        raise RecordingFormatError("every segment is left out by the mapping file; nothing to write", path=str(p))
    labels = [f"{(names.body(s) if names else s)}_imu" for s in segments]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise RecordingFormatError(f"several segments map to the column(s) {', '.join(dup)}; give each segment its "
                                   "own OpenSim body in the mapping file", path=str(p))
    header = "\n".join([f"DataRate={rate:.6f}", "DataType=Quaternion", "version=3", "OpenSimVersion=4.6",
                        "endheader", "\t".join(["time"] + labels)]) + "\n"
    data = np.hstack([time_s[:, None]] + [quats[s] for s in segments])
    fmt = f"%.{decimals}f" + "\t%.15g,%.15g,%.15g,%.15g" * len(labels)
    return write_text_table(p, header, data, fmt, "\t")


def read_opensense(path: str | Path) -> tuple[dict[str, str], np.ndarray, list[str], np.ndarray]:
    """``(header, time_s (N,), labels, quats (N, M, 4) w,x,y,z)`` from an orientations ``.sto``."""
    text = read_text_file(path, "OpenSense orientations file")
    lines = text.splitlines()
    try:
        end = next(i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader")
    except StopIteration:
        raise RecordingFormatError("no 'endheader' line", path=str(path)) from None
    header = dict(ln.split("=", 1) for ln in lines[:end] if "=" in ln)
    labels = lines[end + 1].split("\t")
    if labels[0] != "time":
        raise RecordingFormatError(f"the first column must be 'time', got '{labels[0]}'", path=str(path), row=end + 2)
    rows = []
    for i, ln in enumerate(lines[end + 2:], start=end + 3):
        if not ln.strip():
            continue
        cells = ln.split("\t")
        try:
            vals = [float(cells[0])] + [float(x) for c in cells[1:] for x in c.split(",")]
        except ValueError:
            raise RecordingFormatError("a cell is not a number or 'w,x,y,z'", path=str(path), row=i) from None
        if len(vals) != 1 + 4 * (len(labels) - 1):
            raise RecordingFormatError(f"expected time and {len(labels) - 1} quaternions", path=str(path), row=i)
        rows.append(vals)
    data = np.array(rows, float).reshape(len(rows), -1)
    return header, data[:, 0], labels[1:], data[:, 1:].reshape(len(rows), len(labels) - 1, 4)
