"""The body model: rigid segments joined by revolute joints, sensor units fixed on segments.

A :class:`BodyModel` is built once and is immutable (its arrays are read-only).  Per-frame
results are always new arrays returned by the algorithms, never stored on the model
(pinocchio's Model/Data split).

Frames and units
----------------
* ``world``: y up (gravity along ``-y`` by default), x forward, z to the subject's right.
* Each segment has a frame whose origin is its joint centre.  At zero joint angles a segment's
  frame is its parent's frame moved to the joint origin.
* ``R_parent_segment(q) = R_a1(q1) R_a2(q2) R_a3(q3) F``: rotations about the moving axes, in the
  order of the joint's axes (letters, or unit vectors in the parent frame), then the joint's fixed
  ``frame_rotation`` ``F = R_parent_segment(0)`` (identity by default); see ``docs/conventions.md``.
* A ``free`` root joint also translates: its segment's origin is ``origin + t`` in the world, with
  ``t`` its translation (``<joint>_tx, _ty, _tz``, metres, world frame), kept apart from the angles.
* Positions in metres, angles in radians in memory (degrees in files).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..errors import ModelError, ModelWarning

__all__ = ["Joint", "Unit", "BodyModel", "WORLD", "BRANCH_RULES", "ModelWarning"]

WORLD = "world"

BRANCH_RULES = {
    "plus": "the '+' solution on the first frame of a run, then the one nearest the previous frame",
    "nearest-zero": "the solution nearest to zero angles on the first frame of a run, then the one nearest "
                    "the previous frame",
}
"""How a joint picks between the two solutions of one reference vector when both lie within its limits
(or it has none); ``docs/conventions.md``."""

_EYE3 = np.eye(3)
_EYE3.setflags(write=False)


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
    R_parent_axes : ndarray (3, 3)
        ``C``: the joint's axes frame in the parent frame.  The k-th axis is ``C e_{axes[k]}`` in the
        parent frame (at zero earlier angles), so ``axes`` are letters in the axes frame.  Identity for
        a joint given with letters; for axes given as vectors a proper rotation chosen at load.
    frame_rotation : ndarray (3, 3)
        ``F = R_parent_segment(0)``, the segment frame's fixed rotation in the parent frame (identity
        by default): ``R_parent_segment(q) = C R_axes(q) C^T F``.
    free : bool
        A free root: the segment also translates in the world (three translations, metres).
    branch : str
        The branch rule (:data:`BRANCH_RULES`) when both solutions are within the limits.
    """

    name: str
    parent: str
    segment: str
    origin_m: np.ndarray
    axes: str
    limits_rad: np.ndarray | None
    dof_offset: int
    R_parent_axes: np.ndarray = field(default_factory=lambda: _EYE3)
    frame_rotation: np.ndarray = field(default_factory=lambda: _EYE3)
    free: bool = False
    branch: str = "plus"
    vector_axes: bool = False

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

    @property
    def translation_names(self) -> list[str]:
        """``<joint>_tx, _ty, _tz`` for a free joint (metres, world frame), else ``[]``."""
        return [f"{self.name}_t{a}" for a in "xyz"] if self.free else []

    @cached_property
    def axis_vectors(self) -> np.ndarray:
        """(ndof, 3) the joint's axes as unit vectors in the parent frame (each at zero earlier angles)."""
        out = np.array([self.R_parent_axes[:, "xyz".index(a)] for a in self.axes])
        out.setflags(write=False)
        return out

    @cached_property
    def plain(self) -> bool:
        """True for a joint about the parent's own coordinate axes with no frame rotation and no
        translation (``R_parent_segment = R_a1(q1) R_a2(q2) R_a3(q3)`` exactly)."""
        return (not self.free and np.array_equal(self.R_parent_axes, _EYE3)
                and np.array_equal(self.frame_rotation, _EYE3))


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
              gravity=(0.0, -1.0, 0.0), source: str = "<memory>", description: str = "",
              warn_defaults: bool = False) -> "BodyModel":
        """Validate plain dictionaries (the TOML fields) and build the model.

        ``joints``: dicts with ``name, parent, segment, origin, axes`` and optional ``limits``
        (degrees), ``frame_rotation`` (3x3), ``free`` (bool) and ``branch`` (:data:`BRANCH_RULES`).
        ``axes`` is a string of letters or a list of 1-3 vectors in the parent frame.
        ``warn_defaults``: warn (:class:`ModelWarning`) where a 3-DOF joint without limits gets the
        default branch rule (the TOML loader sets it).  ``units``: dicts with ``name, segment, position`` and optional ``rotation``.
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
            letters, C, vector_axes = _parse_axes(j["axes"], jw, jname)
            axes = letters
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
            F = _parse_frame_rotation(j.get("frame_rotation"), jw, jname)
            free = j.get("free", False)
            if not isinstance(free, (bool, np.bool_)):
                raise ModelError(f"{jw} ('{jname}'): 'free' must be true or false, got {free!r}")
            if free and str(j["parent"]) != WORLD:
                raise ModelError(
                    f"{jw} ('{jname}'): only a root joint (parent = \"world\") can be free; parent is "
                    f"'{j['parent']}'. Remove 'free' or make the joint a root")
            if free and len(axes) != 3:
                raise ModelError(
                    f"{jw} ('{jname}'): a free joint has three rotations (and three translations); "
                    f"give 3 axes, got {len(axes)}")
            branch = j.get("branch")
            if branch is not None and branch not in BRANCH_RULES:
                raise ModelError(
                    f"{jw} ('{jname}'): 'branch' must be one of {', '.join(repr(b) for b in BRANCH_RULES)}, "
                    f"got {branch!r}")
            by_segment[seg] = dict(j, _index=i, _letters=letters, _C=C, _F=F, _free=bool(free),
                                   _vector=vector_axes, _branch=branch)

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
            letters = j["_letters"]
            branch = j["_branch"]
            if branch is None:
                branch = "plus"
                if len(letters) == 3 and lim is None and warn_defaults:
                    import warnings
                    warnings.warn(
                        f"{where}, joint '{j['name']}': a 3-DOF joint without limits; its two solutions are "
                        f"picked by the branch rule 'plus' ({BRANCH_RULES['plus']}). Give 'limits' or "
                        f"branch = \"plus\" or \"nearest-zero\" to choose", ModelWarning, stacklevel=3)
            built_joints.append(Joint(
                name=str(j["name"]), parent=str(j["parent"]), segment=str(j["segment"]),
                origin_m=_frozen(j["origin"]), axes=letters,
                limits_rad=None if lim is None else _frozen(np.radians(np.asarray(lim, float))),
                dof_offset=offset, R_parent_axes=_frozen(j["_C"]), frame_rotation=_frozen(j["_F"]),
                free=j["_free"], branch=branch, vector_axes=j["_vector"]))
            offset += len(letters)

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
    def translation_names(self) -> list[str]:
        """``<joint>_tx, _ty, _tz`` of every free joint (metres, world frame), parents first."""
        return [n for j in self.joints for n in j.translation_names]

    @property
    def free_joints(self) -> list[Joint]:
        return [j for j in self.joints if j.free]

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
                    "origin": list(map(float, j.origin_m)),
                    "axes": j.axis_vectors.tolist() if j.vector_axes else j.axes,
                    "limits": None if j.limits_rad is None else np.round(np.degrees(j.limits_rad), 9).tolist(),
                    "frame_rotation": None if np.array_equal(j.frame_rotation, _EYE3) else j.frame_rotation.tolist(),
                    "free": True if j.free else None,
                    # written where it is not the default, and for a 3-DOF joint without limits (so
                    # that reading the file back says the rule instead of warning about it)
                    "branch": j.branch if (j.branch != "plus" or (j.ndof == 3 and j.limits_rad is None)) else None,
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
    if isinstance(v, bool):
        return "true" if v else "false"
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


_PARALLEL_TOL = 1e-4    # |cos| between successive axes given as vectors: perpendicular within ~0.006 deg


def _parse_axes(spec, jw: str, jname: str):
    """``(letters, C, given_as_vectors)`` from a joint's ``axes``: a string of 1-3 letters (``C`` the
    identity) or a list of 1-3 vectors in the parent frame, normalised.  For vectors, the letters and
    the proper rotation ``C`` (the axes frame in the parent frame) satisfy ``C e_letter_k = a_k``:
    letter k is the coordinate nearest a_k; successive axes must be perpendicular (within 1e-4 in
    cos, then made exactly so by Gram-Schmidt), a third axis parallel to the first or perpendicular
    to both."""
    if isinstance(spec, str):
        axes = spec
        if not (1 <= len(axes) <= 3) or any(a not in "xyz" for a in axes):
            raise ModelError(
                f"{jw} ('{jname}'): 'axes' must be 1 to 3 letters from x, y, z, got '{axes}' (or give 1 to 3 "
                f"unit vectors in the parent frame, e.g. axes = [[0.0, 0.0, 1.0]])")
        for a, b in zip(axes, axes[1:]):
            if a == b:
                raise ModelError(
                    f"{jw} ('{jname}'): axes '{axes}' repeat '{a}' in a row; two successive "
                    "rotations about one axis are one rotation")
        return axes, _EYE3, False
    try:
        V = np.asarray(spec, dtype=float)
    except (TypeError, ValueError):
        V = np.full((0,), np.nan)
    if V.ndim == 1 and V.shape == (3,):
        raise ModelError(
            f"{jw} ('{jname}'): 'axes' as vectors is a list of vectors, one per DOF: write "
            f"axes = [{list(map(float, V))}] (double brackets), got {spec!r}")
    if V.ndim != 2 or V.shape[1] != 3 or not (1 <= V.shape[0] <= 3) or not np.all(np.isfinite(V)):
        raise ModelError(
            f"{jw} ('{jname}'): 'axes' must be 1 to 3 letters from x, y, z, or a list of 1 to 3 vectors "
            f"of 3 numbers in the parent frame (e.g. axes = [[0.1, 0.99, 0.0]]), got {spec!r}")
    norms = np.linalg.norm(V, axis=1)
    if np.any(norms < 1e-9):
        k = int(np.argmin(norms))
        raise ModelError(f"{jw} ('{jname}'): axis {k + 1} {V[k].tolist()} is zero; an axis needs a direction")
    A = V / norms[:, None]
    d = len(A)
    for k in range(1, d):
        c = float(A[k - 1] @ A[k])
        if abs(c) > _PARALLEL_TOL:
            raise ModelError(
                f"{jw} ('{jname}'): axes {k} and {k + 1} ({V[k - 1].tolist()}, {V[k].tolist()}) are not "
                f"perpendicular (cos = {c:.6g}); successive axes of a joint must be perpendicular "
                f"(within {_PARALLEL_TOL} in cos)")
        A[k] = A[k] - (A[k] @ A[k - 1]) * A[k - 1]
        A[k] /= np.linalg.norm(A[k])
    l1 = int(np.argmax(np.abs(A[0])))
    if d == 1:
        e = _EYE3[l1]
        return "xyz"[l1], _rotation_taking(e, A[0]), True
    order = np.argsort(-np.abs(A[1]))
    l2 = int(next(i for i in order if i != l1))
    third = None
    if d == 3:
        c13 = float(A[0] @ A[2])
        if abs(c13 - 1.0) <= _PARALLEL_TOL:
            third = "same"
        elif abs(c13) <= _PARALLEL_TOL and abs(float(A[1] @ A[2])) <= _PARALLEL_TOL:
            third = 1.0 if float(np.cross(A[0], A[1]) @ A[2]) > 0 else -1.0   # a1 x a2 = +-a3
        else:
            raise ModelError(
                f"{jw} ('{jname}'): axis 3 {V[2].tolist()} must be perpendicular to axes 1 and 2, or equal to "
                f"axis 1 (like 'zxz'); cos with axis 1 is {c13:.6g}")
    ps = _PERM_SIGN[(l1, l2)]                                   # e_l1 x e_l2 = ps e_l3
    if third in (1.0, -1.0) and ps != third:   # the other letter for axis 2 flips the parity
        l2 = 3 - l1 - l2
        ps = -ps
    l3 = 3 - l1 - l2
    C = np.zeros((3, 3))
    C[:, l1] = A[0]
    C[:, l2] = A[1]
    C[:, l3] = ps * np.cross(A[0], A[1])                        # so that C is proper
    letters = "xyz"[l1] + "xyz"[l2]
    if d == 3:
        letters += "xyz"[l1] if third == "same" else "xyz"[l3]
    return letters, C, True


_PERM_SIGN = {(0, 1): 1.0, (1, 2): 1.0, (2, 0): 1.0, (1, 0): -1.0, (2, 1): -1.0, (0, 2): -1.0}


def _rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest proper rotation taking unit vector ``a`` to unit vector ``b``."""
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1 + 1e-12:                       # opposite: half a turn about an axis normal to a
        n = np.cross(a, _EYE3[int(np.argmin(np.abs(a)))])
        n /= np.linalg.norm(n)
        return 2 * np.outer(n, n) - _EYE3
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return _EYE3 + K + K @ K / (1 + c)


def _parse_frame_rotation(spec, jw: str, jname: str) -> np.ndarray:
    if spec is None:
        return _EYE3
    try:
        F = np.asarray(spec, dtype=float)
    except (TypeError, ValueError):
        F = np.full(1, np.nan)
    if F.shape != (3, 3) or not np.all(np.isfinite(F)) or not np.allclose(F.T @ F, _EYE3, atol=1e-6) \
            or np.linalg.det(F) < 0:
        raise ModelError(
            f"{jw} ('{jname}'): 'frame_rotation' must be a proper rotation matrix R_parent_segment at zero "
            f"angles (3 rows of 3, orthonormal within 1e-6, determinant +1), got {spec!r}")
    return F
