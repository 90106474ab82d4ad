"""BVH (Biovision hierarchy) export: the model's skeleton and the captured joint angles.

Skeleton: one BVH joint per segment, named after the segment, in the model's tree.  A joint's
``OFFSET`` is the model joint's origin in the parent segment's frame (the root's: see below); a leaf segment ends in an
``End Site`` at its farthest unit (largest distance from the joint centre).  If the model has one
joint on the world it is the ``ROOT``; otherwise a ``ROOT`` named ``world`` with zero offset and
zero channels carries them all.  Lengths in metres times ``length_scale``.

Motion: a model joint ``R_parent_segment = R_a1(q1) R_a2(q2) ...`` (rotations about the moving
axes) is written as BVH channels ``<A1>rotation <A2>rotation ...`` in the same order, in degrees;
BVH readers compose the channels of a joint in the order listed, about the moving axes, which is the
same rotation.  With ``pad`` (the default) every joint gets all three rotation channels: its own
axes first, then the remaining axes, always 0 (the rotation is unchanged; some readers handle only
three rotation channels per joint).  The root also has ``Xposition Yposition Zposition`` channels
holding the root joint's origin in every frame, and a zero ``OFFSET``: readers that take root position
channels as absolute (Blender) and readers that add them to the offset then agree.
NaN angles (unobservable DOFs, samples with no solution) are written as 0 with a warning that
counts them.  The frame time is the median sampling interval (a warning says if sampling is not
uniform, which BVH cannot represent).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import AccmocapWarning, RecordingFormatError, warn
from ..io.tables import AnglesTable
from ..io.files import write_text_table
from ..model.body import WORLD, BodyModel

__all__ = ["write_bvh", "bvh_end_site_m"]

_AXES = "zxy"


def bvh_end_site_m(model: BodyModel, segment: str) -> np.ndarray:
    """End-site offset (3,) in the segment frame, metres: the farthest unit on the segment; without units,
    0.1 m along gravity (down, at the zero pose)."""
    units = model.units_on(segment)
    if units:
        return max((u.position_m for u in units), key=lambda p: float(np.linalg.norm(p))).copy()
    return 0.1 * np.asarray(model.gravity_world, float)


def _channels(axes: str, pad: bool) -> list[str]:
    own = list(axes)
    rest = [a for a in _AXES if a not in own] if pad else []
    return [f"{a.upper()}rotation" for a in own + rest]


def write_bvh(path: str | Path, table: AnglesTable, model: BodyModel, *, length_scale: float = 1.0,
              pad: bool = True, decimals: int = 6) -> Path:
    """Write ``table`` (angles of ``model``) as a BVH file; returns the path.

    length_scale : multiplies every length (metres): 100 writes centimetres.
    pad : give every joint three rotation channels (see the module docstring).
    """
    if list(table.dof_names) != list(model.dof_names):
        raise RecordingFormatError(f"angles have DOFs {', '.join(table.dof_names)}; model '{model.name}' has "
                                   f"{', '.join(model.dof_names)}: export with the model the angles came from")
    framed = [j.name for j in model.joints if not (np.array_equal(j.R_parent_axes, np.eye(3))
                                                  and np.array_equal(j.frame_rotation, np.eye(3)))]
    if framed:
        # BVH channels rotate about the parent's own x, y, z: a joint about other vectors, or with a
        # frame rotation, has no channel list that says it
        raise RecordingFormatError(
            f"BVH cannot describe joint(s) {', '.join(framed)} of model '{model.name}' (axes given as vectors or a "
            "frame_rotation); export to .mot/.sto or Parquet instead")
    n = len(table)
    if n == 0:
        raise RecordingFormatError("angles table has no rows: nothing to export")
    q_deg = np.degrees(np.asarray(table.q_rad, float))
    bad = ~np.isfinite(q_deg)
    if bad.any():
        counts = ", ".join(f"{d} {int(c)}" for d, c in zip(table.dof_names, bad.sum(axis=0)) if c)
        warn(f"BVH has no 'unknown' value: {int(bad.sum())} NaN angle samples written as 0 ({counts})",
             AccmocapWarning)
        q_deg = np.where(bad, 0.0, q_deg)
    dt = _frame_time(table.time_s)

    roots = [j for j in model.joints if j.parent == WORLD]
    lines = ["HIERARCHY"]
    columns: list[np.ndarray] = []   # (N,) per channel, in file order
    f = f"{{:.{decimals}f}}"
    fmt3 = lambda v: " ".join(f.format(float(x) * length_scale) for x in v)  # noqa: E731
    pos_channels = ["Xposition", "Yposition", "Zposition"]

    def emit_joint(joint, depth, keyword):
        ind = "\t" * depth
        chans = _channels(joint.axes, pad)
        if keyword == "ROOT":
            chans = pos_channels + chans
        lines.append(f"{ind}{keyword} {joint.segment}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}\tOFFSET {fmt3(np.zeros(3) if keyword == 'ROOT' else joint.origin_m)}")
        lines.append(f"{ind}\tCHANNELS {len(chans)} {' '.join(chans)}")
        if keyword == "ROOT":
            columns.extend([np.full(n, float(x) * length_scale) for x in joint.origin_m])
        sl = joint.dof_slice
        for k in range(len(chans) - (3 if keyword == "ROOT" else 0)):
            columns.append(q_deg[:, sl.start + k] if k < joint.ndof else np.zeros(n))
        kids = model.children(joint)
        for c in kids:
            emit_joint(c, depth + 1, "JOINT")
        if not kids:
            lines.append(f"{ind}\tEnd Site")
            lines.append(f"{ind}\t{{")
            lines.append(f"{ind}\t\tOFFSET {fmt3(bvh_end_site_m(model, joint.segment))}")
            lines.append(f"{ind}\t}}")
        lines.append(f"{ind}}}")

    if len(roots) == 1:
        emit_joint(roots[0], 0, "ROOT")
    else:
        lines += ["ROOT world", "{", "\tOFFSET 0 0 0",
                  "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
        columns.extend([np.zeros(n)] * 6)
        for r in roots:
            emit_joint(r, 1, "JOINT")
        lines.append("}")
    lines += ["MOTION", f"Frames: {n}", f"Frame Time: {dt:.9f}"]
    data = np.column_stack(columns)
    return write_text_table(path, "\n".join(lines) + "\n", data, f"%.{decimals}f", " ")


def _frame_time(t: np.ndarray) -> float:
    t = np.asarray(t, float)
    if len(t) < 2:
        return 1.0 / 100.0
    d = np.diff(t)
    dt = float(np.median(d))
    if np.max(np.abs(d - dt)) > 0.01 * dt:
        warn(f"sampling is not uniform (intervals {d.min():.6g} to {d.max():.6g} s); BVH has one frame time, "
             f"{dt:.6g} s (the median) was written", AccmocapWarning)
    return dt
