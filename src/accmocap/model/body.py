"""The body model: rigid segments joined by revolute joints, sensor units fixed on segments.

A :class:`BodyModel` is built once and is immutable (its arrays are read-only).  Per-frame
results are always new arrays returned by the algorithms, never stored on the model
(pinocchio's Model/Data split).

Frames and units
----------------
* ``world``: y up (gravity along ``-y`` by default), x forward, z to the subject's right.
* Each segment has a frame whose origin is its joint centre.  At zero joint angles a segment's
  frame is its parent's frame moved to the joint origin.
* ``R_parent_segment(q) = R_a1(q1) R_a2(q2) R_a3(q3)``: rotations about the moving axes, in the
  order of the joint's ``axes`` string.
* Positions in metres, angles in radians in memory (degrees in files).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..errors import ModelError

__all__ = ["Joint", "Unit", "BodyModel", "WORLD"]

WORLD = "world"


def _frozen(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Joint:
    """A revolute joint of 1 to 3 degrees of freedom.

    Attributes
    ----------
    name : str
    parent : str
        ``"world"`` or the name of the parent segment.
    segment : str
        The segment this joint moves (its frame's origin is the joint centre).
    origin_m : ndarray (3,)
        Joint centre in the parent frame, metres.
    axes : str
        Rotation axes in order, e.g. ``"zx"``: ``R_parent_segment = Rz(q1) Rx(q2)``.
    limits_rad : ndarray (ndof, 2) or None
        Range of each angle, radians; picks the branch of an angle.
    dof_offset : int
        Index of this joint's first DOF in the model's flat angle vector.
    """

    name: str
    parent: str
    segment: str
    origin_m: np.ndarray
    axes: str
    limits_rad: np.ndarray | None
    dof_offset: int

    # derived from the frozen fields, so computed once (cached_property writes the instance __dict__
    # directly, which a frozen dataclass allows); the streaming path reads them for every joint and frame
    @cached_property
    def ndof(self) -> int:
        return len(self.axes)

    @cached_property
    def dof_slice(self) -> slice:
        return slice(self.dof_offset, self.dof_offset + self.ndof)

    @property
    def dof_names(self) -> list[str]:
        return [f"{self.name}_{k + 1}" for k in range(self.ndof)]


@dataclass(frozen=True, eq=False)
class Unit:
    """A sensor unit: three accelerometers with (nominally) orthogonal axes.

    Attributes
    ----------
    name : str
    segment : str
    position_m : ndarray (3,)
        Position in the segment frame, metres.
    R_segment_unit : ndarray (3, 3)
        Orientation of the unit in the segment frame (columns: the unit's axes in segment
        coordinates).
    index : int
        Position of this unit in the model's unit list (and in recordings, ``(N, K, 3)``).
    """

    name: str
    segment: str
    position_m: np.ndarray
    R_segment_unit: np.ndarray
    index: int

    @property
    def columns(self) -> list[str]:
        return [f"{self.name}_x", f"{self.name}_y", f"{self.name}_z"]


@dataclass(frozen=True, eq=False)
class BodyModel:
    """An immutable tree of joints rooted at the world, with units on its segments.

    Build one with :func:`accmocap.load_model` (preset name or TOML path) or
    :meth:`BodyModel.build`.
    """

    name: str
    gravity_world: np.ndarray
    joints: tuple[Joint, ...]
    units: tuple[Unit, ...]
    source: str = field(default="<memory>")
    description: str = field(default="")

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(cls, name: str, joints: list[dict], units: list[dict],
              gravity=(0.0, -1.0, 0.0), source: str = "<memory>", description: str = "") -> "BodyModel":
        """Validate plain dictionaries (the TOML fields) and build the model.

        ``joints``: dicts with ``name, parent, segment, origin, axes`` and optional ``limits``
        (degrees).  ``units``: dicts with ``name, segment, position`` and optional ``rotation``.
        Joints may be listed in any order; they are stored parents first.
        """
        where = f"model '{name}' ({source})"
        try:
            g = np.asarray(gravity, dtype=float)
        except (TypeError, ValueError):
            g = np.full(1, np.nan)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ModelError(f"{where}: 'gravity' must be 3 numbers, got {gravity!r}")
        if abs(np.linalg.norm(g) - 1.0) > 1e-6:
            raise ModelError(
                f"{where}: 'gravity' must be a unit vector (the direction of gravity in the world "
                f"frame), got {list(g)} with norm {np.linalg.norm(g):.6g}; e.g. gravity = [0.0, -1.0, 0.0]")
        if not joints:
            raise ModelError(f"{where}: the model has no [[joints]]; add at least one")

        seen_names: set[str] = set()
        by_segment: dict[str, dict] = {}
        for i, j in enumerate(joints):
            jw = f"{where}, joints[{i}]"
            for key in ("name", "parent", "segment", "origin", "axes"):
                if key not in j:
                    raise ModelError(f"{jw}: missing field '{key}'")
            jname = str(j["name"])
            if jname in seen_names:
                raise ModelError(f"{jw}: joint name '{jname}' is used twice; joint names must be unique")
            seen_names.add(jname)
            seg = str(j["segment"])
            if seg == WORLD:
                raise ModelError(f"{jw} ('{jname}'): 'segment' cannot be 'world'")
            if seg in by_segment:
                raise ModelError(
                    f"{jw} ('{jname}'): segment '{seg}' is already moved by joint "
                    f"'{by_segment[seg]['name']}'; each segment has exactly one joint")
            axes = str(j["axes"])
            if not (1 <= len(axes) <= 3) or any(a not in "xyz" for a in axes):
                raise ModelError(
                    f"{jw} ('{jname}'): 'axes' must be 1 to 3 letters from x, y, z, got '{axes}'")
            for a, b in zip(axes, axes[1:]):
                if a == b:
                    raise ModelError(
                        f"{jw} ('{jname}'): axes '{axes}' repeat '{a}' in a row; two successive "
                        "rotations about one axis are one rotation")
            origin = np.asarray(j["origin"], dtype=float) if _is_vec3(j["origin"]) else None
            if origin is None:
                raise ModelError(f"{jw} ('{jname}'): 'origin' must be 3 numbers in metres, got {j['origin']!r}")
            lim = j.get("limits")
            if lim is not None:
                try:
                    lim_arr = np.asarray(lim, dtype=float)
                except (TypeError, ValueError):
                    lim_arr = None
                if lim_arr is None or lim_arr.shape != (len(axes), 2):
                    raise ModelError(
                        f"{jw} ('{jname}'): 'limits' must be one [low, high] pair in degrees per axis "
                        f"({len(axes)} pairs for axes '{axes}'), got {lim!r}")
                if np.any(lim_arr[:, 0] >= lim_arr[:, 1]):
                    raise ModelError(f"{jw} ('{jname}'): each limit must be [low, high] with low < high, got {lim!r}")
            by_segment[seg] = dict(j, _index=i)

        # parents exist, no cycles; order parents first
        for seg, j in by_segment.items():
            p = str(j["parent"])
            if p != WORLD and p not in by_segment:
                raise ModelError(
                    f"{where}, joint '{j['name']}': parent '{p}' is neither 'world' nor a segment "
                    f"moved by a joint (segments: {', '.join(sorted(by_segment)) or 'none'})")
        ordered: list[dict] = []
        placed: set[str] = {WORLD}
        remaining = sorted(by_segment.values(), key=lambda d: d["_index"])
        while remaining:
            progress = [j for j in remaining if str(j["parent"]) in placed]
            if not progress:
                names = ", ".join(f"'{j['name']}'" for j in remaining)
                raise ModelError(f"{where}: joints {names} form a cycle (no path from them to 'world')")
            for j in progress:
                ordered.append(j)
                placed.add(str(j["segment"]))
            remaining = [j for j in remaining if j not in progress]

        built_joints = []
        offset = 0
        for j in ordered:
            lim = j.get("limits")
            built_joints.append(Joint(
                name=str(j["name"]), parent=str(j["parent"]), segment=str(j["segment"]),
                origin_m=_frozen(j["origin"]), axes=str(j["axes"]),
                limits_rad=None if lim is None else _frozen(np.radians(np.asarray(lim, float))),
                dof_offset=offset))
            offset += len(str(j["axes"]))

        built_units = []
        unit_names: set[str] = set()
        for i, u in enumerate(units):
            uw = f"{where}, units[{i}]"
            for key in ("name", "segment", "position"):
                if key not in u:
                    raise ModelError(f"{uw}: missing field '{key}'")
            uname = str(u["name"])
            if uname in unit_names:
                raise ModelError(f"{uw}: unit name '{uname}' is used twice")
            unit_names.add(uname)
            if str(u["segment"]) not in by_segment:
                raise ModelError(
                    f"{uw} ('{uname}'): segment '{u['segment']}' is not moved by any joint "
                    f"(segments: {', '.join(sorted(by_segment))})")
            if not _is_vec3(u["position"]):
                raise ModelError(f"{uw} ('{uname}'): 'position' must be 3 numbers in metres, got {u['position']!r}")
            try:
                R = np.asarray(u.get("rotation", np.eye(3)), dtype=float)
            except (TypeError, ValueError):
                R = np.full(1, np.nan)
            if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
                raise ModelError(
                    f"{uw} ('{uname}'): 'rotation' must be a proper rotation matrix R_segment_unit "
                    f"(3 rows of 3, orthonormal, determinant +1), got {u.get('rotation')!r}")
            built_units.append(Unit(name=uname, segment=str(u["segment"]), position_m=_frozen(u["position"]),
                                    R_segment_unit=_frozen(R), index=i))
        return cls(name=name, gravity_world=_frozen(g), joints=tuple(built_joints), units=tuple(built_units),
                   source=source, description=str(description))

    # ------------------------------------------------------------------ queries
    @cached_property
    def ndof(self) -> int:
        return sum(j.ndof for j in self.joints)

    # The name lists are new lists on every call, so a caller that changes one cannot change the model.
    @property
    def dof_names(self) -> list[str]:
        """``<joint>_<k>`` for every DOF, in the order of the flat angle vector."""
        return [n for j in self.joints for n in j.dof_names]

    @property
    def unit_names(self) -> list[str]:
        return [u.name for u in self.units]

    @property
    def recording_columns(self) -> list[str]:
        """The recording CSV header for this model: ``time`` then ``<unit>_x,_y,_z`` per unit."""
        return ["time"] + [c for u in self.units for c in u.columns]

    @property
    def segments(self) -> list[str]:
        """Segment names, parents before children."""
        return [j.segment for j in self.joints]

    def joint(self, name: str) -> Joint:
        for j in self.joints:
            if j.name == name:
                return j
        raise ModelError(f"model '{self.name}' has no joint '{name}' (joints: {', '.join(x.name for x in self.joints)})")

    def joint_of_segment(self, segment: str) -> Joint:
        for j in self.joints:
            if j.segment == segment:
                return j
        raise ModelError(f"model '{self.name}' has no segment '{segment}' (segments: {', '.join(self.segments)})")

    def parent_joint(self, joint: Joint) -> Joint | None:
        return None if joint.parent == WORLD else self.joint_of_segment(joint.parent)

    def children(self, joint: Joint) -> list[Joint]:
        return [j for j in self.joints if j.parent == joint.segment]

    def units_on(self, segment: str) -> list[Unit]:
        return [u for u in self.units if u.segment == segment]

    def unit(self, name: str) -> Unit:
        for u in self.units:
            if u.name == name:
                return u
        raise ModelError(f"model '{self.name}' has no unit '{name}' (units: {', '.join(self.unit_names)})")

    @property
    def up_world(self) -> np.ndarray:
        """The "up" direction in the world frame (``-gravity``)."""
        return -self.gravity_world

    def limits_rad(self) -> np.ndarray:
        """(ndof, 2) limits in radians; ``[-inf, inf]`` where a joint gives none."""
        out = np.tile([-np.inf, np.inf], (self.ndof, 1))
        for j in self.joints:
            if j.limits_rad is not None:
                out[j.dof_slice] = j.limits_rad
        return out

    def to_dict(self) -> dict:
        """The model as TOML-ready plain data (degrees for limits)."""
        d = {"name": self.name}
        if self.description:
            d["description"] = self.description
        return d | {
            "gravity": list(map(float, self.gravity_world)),
            "joints": [
                {k: v for k, v in {
                    "name": j.name, "parent": j.parent, "segment": j.segment,
                    "origin": list(map(float, j.origin_m)), "axes": j.axes,
                    "limits": None if j.limits_rad is None else np.round(np.degrees(j.limits_rad), 9).tolist(),
                }.items() if v is not None}
                for j in self.joints],
            "units": [
                {"name": u.name, "segment": u.segment, "position": list(map(float, u.position_m)),
                 "rotation": u.R_segment_unit.tolist()}
                for u in self.units],
        }

    def replace_units(self, units: list[dict]) -> "BodyModel":
        """A new model with the same joints and other units (dicts as in :meth:`build`)."""
        d = self.to_dict()
        return BodyModel.build(self.name, d["joints"], units, d["gravity"], self.source, self.description)

    def parse_pose_deg(self, text: str, *, what: str, example: str, error: type = ModelError) -> np.ndarray:
        """(ndof,) angles in degrees from ``text``, one per DOF separated by commas (``"20,0"``).

        ``what`` names the input in messages (``"--pose '1,2'"``), ``example`` is a valid input to
        show, ``error`` the :class:`AccmocapError` subclass raised for text that is not numbers or
        has the wrong count."""
        try:
            vals = [float(x) for x in str(text).split(",")]
        except ValueError:
            raise error(f"{what}: pose must be comma-separated degrees, e.g. {example}") from None
        if len(vals) != self.ndof:
            raise error(f"{what} gives {len(vals)} angles; model '{self.name}' has {self.ndof} DOF "
                        f"({', '.join(self.dof_names)})")
        return np.array(vals)

    def to_toml(self) -> str:
        """The model as TOML text that :func:`accmocap.model_from_toml` reads back to an equal model."""
        d = self.to_dict()
        lines = [f"name = {_toml_value(d['name'])}"]
        if "description" in d:
            lines.append(f"description = {_toml_value(d['description'])}")
        lines.append(f"gravity = {_toml_value(d['gravity'])}")
        for table in ("joints", "units"):
            for item in d[table]:
                lines += ["", f"[[{table}]]"] + [f"{k} = {_toml_value(v)}" for k, v in item.items()]
        return "\n".join(lines) + "\n"


def _toml_value(v) -> str:
    """A TOML literal for the plain data of :meth:`BodyModel.to_dict` (str, float, nested lists)."""
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v))


def _is_vec3(v) -> bool:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return False
    return a.shape == (3,) and bool(np.all(np.isfinite(a)))
