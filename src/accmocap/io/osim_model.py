"""Body models from OpenSim ``.osim`` files: ``accmocap model from-osim`` (``docs/exports.md``).

OpenSim's own library (the ``opensim`` package, ``pip install 'accmocap[opensim]'``) reads the
file, so every version of the format it reads is read here.  What becomes what:

* **Segments** are the OpenSim bodies (same names).  A segment frame has the **axes of its body**
  and its origin at the joint centre, the origin of the joint's child frame; so segment and body
  frames differ only by that translation, and an OpenSense orientation of the segment is the
  body's.  Bodies moved by a ``WeldJoint`` are merged into their parent's segment.
* **Joints** (same names): ``PinJoint`` (1 DOF about the joint frame's z), ``UniversalJoint``
  (x then y), ``GimbalJoint`` and ``BallJoint`` (x, y, z), ``FreeJoint`` and ``CustomJoint``
  (its ``SpatialTransform``: rotation axes whose function is ``LinearFunction`` of a coordinate with
  slope +-1 become DOFs, about vectors in the parent frame; constant rotations are folded into the
  following axes and the ``frame_rotation``).  A root joint whose translations are the world's
  x, y, z (slope 1) is ``free`` (``<joint>_tx, _ty, _tz``).
* **Coordinate ranges** become ``limits`` (degrees); a range of 360 deg or more gives no limits.
* ``gravity`` is the model's, as a unit vector; the world frame is OpenSim's ground.

What accmocap cannot represent is **named, one line each** (:attr:`OsimConversion.notes`), and
approximated as said there: a rotation or translation that follows a coordinate through a spline
or another nonlinear function is held at its value at zero coordinates; a translation DOF (other
than a free root's) is held at zero; constraints (coordinate couplers, ...) are left out; a joint
with no rotation that accmocap can use is welded at zero coordinates.

Units are placed by the user in a units file, in the bodies' frames (:func:`read_units_toml`)::

    [[units]]
    name = "ua_far"                # the unit's name (its recording columns are <name>_x, _y, _z)
    body = "r_humerus"             # an OpenSim body
    position = [0.0, -0.25, 0.03]  # metres, in the body's frame
    rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]   # optional: R_body_unit (columns: the unit's axes)
"""

from __future__ import annotations

import re
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._optional import require
from ..errors import InputFileError, ModelError
from ..model.body import WORLD, BodyModel

__all__ = ["OsimConversion", "model_from_osim", "read_units_toml", "load_osim", "OSIM_JOINT_AXES"]

# rotation slots of the joint types with fixed axes (in the joint's parent frame, moving axes)
OSIM_JOINT_AXES = {
    "PinJoint": [(0, (0.0, 0.0, 1.0))],
    "UniversalJoint": [(0, (1.0, 0.0, 0.0)), (1, (0.0, 1.0, 0.0))],
    "GimbalJoint": [(0, (1.0, 0.0, 0.0)), (1, (0.0, 1.0, 0.0)), (2, (0.0, 0.0, 1.0))],
    "BallJoint": [(0, (1.0, 0.0, 0.0)), (1, (0.0, 1.0, 0.0)), (2, (0.0, 0.0, 1.0))],
    "FreeJoint": [(0, (1.0, 0.0, 0.0)), (1, (0.0, 1.0, 0.0)), (2, (0.0, 0.0, 1.0))],
}
_PERP_TOL = 1e-6


@dataclass
class OsimConversion:
    """The converted model and what came with it.

    model : the accmocap model; coordinates : accmocap DOF -> OpenSim coordinate (a mapping file's
    ``[coordinates]``); translations : free joints' ``<joint>_t?`` -> OpenSim coordinate;
    notes : one line per thing that could not be represented (and how it was approximated);
    body_in_segment : OpenSim body -> (segment, R_segment_body (3,3), p_segment_body_m (3,)), the
    body frame in its segment's frame.
    """

    model: BodyModel
    coordinates: dict[str, str]
    translations: dict[str, str]
    notes: list[str]
    body_in_segment: dict[str, tuple[str, np.ndarray, np.ndarray]] = field(default_factory=dict)

    def mapping_toml(self) -> str:
        """A mapping file (:mod:`accmocap.io.osim_names`) for this model's exports."""
        lines = [f"# accmocap model '{self.model.name}' <-> OpenSim model {self.model.source}",
                 "# written by `accmocap model from-osim`; see docs/exports.md", "[coordinates]"]
        lines += [f'{d} = "{c}"' for d, c in self.coordinates.items()]
        if self.translations:
            lines.append("# free-joint translations (metres, world frame), not angles: " +
                         ", ".join(f"{t} = {c}" for t, c in self.translations.items()))
        return "\n".join(lines) + "\n"


def _need_opensim():
    return require("opensim", "opensim", "opensim", "reading .osim files (OpenSim's own library)")


def load_osim(path: str | Path):
    """``(opensim module, Model, State)`` for the kinematics of an ``.osim`` file.

    The file's ``ForceSet``, ``ControllerSet`` and ``ProbeSet`` are left out first (forces play no
    part in kinematics, and old muscle parameters can stop OpenSim from loading a model).  OpenSim's
    log level is lowered to ``error`` (its messages about missing geometry files are no concern).
    """
    osim = _need_opensim()
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise InputFileError(f"OpenSim model '{p}' does not exist") from None
    except OSError as exc:
        raise InputFileError(f"cannot read OpenSim model '{p}': {exc}") from None
    if "<OpenSimDocument" not in text:
        raise ModelError(f"{p}: not an OpenSim model file (no <OpenSimDocument> element)")
    for tag in ("ForceSet", "ControllerSet", "ProbeSet"):
        text = re.sub(rf"<{tag}\b[^>]*/>|<{tag}\b.*?</{tag}>", f"<{tag}><objects/></{tag}>", text, flags=re.S)
    if osim.Logger.getLevelString().lower() in ("info", "debug", "trace", "all", "warn"):
        osim.Logger.setLevelString("error")     # left there: missing geometry files are no concern here
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d) / p.name
        tmp.write_text(text, encoding="utf-8")
        try:
            model = osim.Model(str(tmp))
            state = model.initSystem()
        except Exception as exc:        # OpenSim raises its own RuntimeError subclasses
            raise ModelError(f"{p}: OpenSim cannot load it: {str(exc).splitlines()[0]}") from None
    return osim, model, state


def _mat(R) -> np.ndarray:
    M = R.asMat33()
    return np.array([[M.get(i, j) for j in range(3)] for i in range(3)])


def _vec(v) -> np.ndarray:
    return np.array([v.get(i) for i in range(3)])


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


def read_units_toml(path: str | Path) -> list[dict]:
    """The units file (module docstring): a list of ``{name, body, position, rotation}``."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputFileError(f"units file '{p}' does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"cannot read units file '{p}': {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"{p}: not valid TOML: {exc}") from None
    units = data.get("units")
    if not isinstance(units, list) or not units:
        raise ModelError(f'{p}: no [[units]]; give each unit as [[units]] with name, body (an OpenSim body) '
                         'and position (metres, in the body frame)')
    out = []
    for i, u in enumerate(units):
        for key in ("name", "body", "position"):
            if key not in u:
                raise ModelError(f"{p}, units[{i}]: missing field '{key}'")
        extra = set(u) - {"name", "body", "position", "rotation"}
        if extra:
            raise ModelError(f"{p}, units[{i}] ('{u['name']}'): unknown field(s) {', '.join(sorted(extra))}; "
                             "a unit has name, body, position and optionally rotation")
        try:
            pos = np.asarray(u["position"], float)
            R = np.asarray(u.get("rotation", np.eye(3)), float)
        except (TypeError, ValueError):
            pos, R = np.zeros(0), np.zeros(0)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ModelError(f"{p}, units[{i}] ('{u['name']}'): 'position' must be 3 numbers in metres, "
                             f"got {u['position']!r}")
        if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ModelError(f"{p}, units[{i}] ('{u['name']}'): 'rotation' must be a proper rotation matrix "
                             f"R_body_unit (3 rows of 3), got {u.get('rotation')!r}")
        out.append({"name": str(u["name"]), "body": str(u["body"]), "position": pos, "rotation": R})
    return out


def _custom_slots(osim, joint):
    """Rotation slots ``(k, axis_in_P, coord_names, function)`` and translation slots of a CustomJoint."""
    cj = osim.CustomJoint.safeDownCast(joint)
    st = cj.getSpatialTransform()
    rot, trans = [], []
    for i in range(6):
        ta = st.getTransformAxis(i)
        names = ta.getCoordinateNamesInArray()
        coords = [names.get(k) for k in range(names.getSize())]
        f = ta.get_function() if ta.hasFunction() else None
        (rot if i < 3 else trans).append((i, _vec(ta.getAxis()), coords, f))
    return rot, trans


def _value_at_zero(osim, f, n: int) -> float:
    if f is None:
        return 0.0
    return float(f.calcValue(osim.Vector(max(n, 1), 0.0)))


def _linear(osim, f) -> tuple[float, float] | None:
    lf = osim.LinearFunction.safeDownCast(f) if f is not None else None
    if lf is None:
        return None
    return float(lf.getSlope()), float(lf.getIntercept())


def model_from_osim(path: str | Path, units: list[dict] | None = None, *, name: str | None = None) -> OsimConversion:
    """Convert an OpenSim model (module docstring).  ``units``: from :func:`read_units_toml`."""
    osim, om, state = load_osim(path)
    p = Path(path)
    notes: list[str] = []
    # everything is read at zero coordinates (Q = 0): frames from OpenSim itself
    Q = state.updQ()
    for i in range(Q.size()):
        Q.set(i, 0.0)
    om.realizePosition(state)

    def X(frame):
        T = frame.getTransformInGround(state)
        return _mat(T.R()), _vec(T.p())

    g = _vec(om.getGravity())
    if np.linalg.norm(g) < 1e-12:
        raise ModelError(f"{p}: the model has zero gravity; accmocap needs its direction")
    gravity = g / np.linalg.norm(g)

    ground = om.getGround().getName()
    coordinate_joint = {}
    # the body -> segment frames (R_ground_segment, p_ground_segment at Q = 0) and body -> segment
    seg_frame: dict[str, tuple[np.ndarray, np.ndarray]] = {WORLD: (np.eye(3), np.zeros(3))}
    body_seg: dict[str, str] = {ground: WORLD}
    joints_out: list[dict] = []
    coord_map: dict[str, str] = {}
    trans_map: dict[str, str] = {}

    jointset = om.getJointSet()
    pending = list(range(jointset.getSize()))
    while pending:
        progress = False
        for ji in list(pending):
            j = jointset.get(ji)
            pf, cf = j.getParentFrame(), j.getChildFrame()
            pbody = pf.findBaseFrame().getName()
            cbody = cf.findBaseFrame().getName()
            if pbody not in body_seg:
                continue
            pending.remove(ji)
            progress = True
            jname, jtype = j.getName(), j.getConcreteClassName()
            for k in range(j.numCoordinates()):
                coordinate_joint[j.get_coordinates(k).getName()] = jname
            R_gP, p_gP = X(pf)
            R_gB, p_gB = X(cf)
            R_gC, p_gC = X(om.getBodySet().get(cbody))
            psg = body_seg[pbody]
            R_gs, p_gs = seg_frame[psg]

            # rotation slots -> DOF axes (in P), constants folded in order
            dof_axes: list[np.ndarray] = []
            dof_coords: list[str] = []
            limits: list[list[float]] = []
            M = np.eye(3)
            trans_slots = []
            if jtype == "CustomJoint":
                rot, trans_slots = _custom_slots(osim, j)
            elif jtype in OSIM_JOINT_AXES:
                rot = [(k, np.array(a), [j.get_coordinates(k).getName()], None) for k, a in OSIM_JOINT_AXES[jtype]]
                if jtype == "FreeJoint":
                    trans_slots = [(3 + k, np.eye(3)[k], [j.get_coordinates(3 + k).getName()], None)
                                   for k in range(3)]
            elif jtype == "WeldJoint":
                rot = []
            else:
                rot = []
                notes.append(f"joint '{jname}' ({jtype}): this joint type is not represented; welded at zero "
                             "coordinates")
            for k, axis, coords, f in rot:
                lin = (1.0, 0.0) if f is None and coords else _linear(osim, f)
                c = coords[0] if len(coords) == 1 else None
                if coords and c is not None and lin is not None and abs(abs(lin[0]) - 1) < 1e-12 \
                        and c not in dof_coords:
                    slope, icpt = lin
                    if icpt:
                        M = M @ _rot(axis, icpt)
                    dof_axes.append(M @ (axis * np.sign(slope)))
                    dof_coords.append(c)
                    continue
                val = _value_at_zero(osim, f, len(coords))
                if coords:
                    why = (f"a {f.getConcreteClassName()} of {', '.join(coords)}" if f is not None else
                           ", ".join(coords))
                    notes.append(f"joint '{jname}': rotation about {_fmt(axis)} follows {why}; held at its value "
                                 f"at zero coordinates ({np.degrees(val):.4g} deg)")
                if val:
                    M = M @ _rot(axis, val)
            # successive DOF axes must be perpendicular in accmocap
            for a, b in zip(dof_axes, dof_axes[1:]):
                if abs(float(a @ b)) > _PERP_TOL:
                    notes.append(f"joint '{jname}': successive axes {_fmt(a)} and {_fmt(b)} are not perpendicular; "
                                 "welded at zero coordinates")
                    dof_axes, dof_coords = [], []
                    break
            if len(dof_axes) == 0 and jtype != "WeldJoint" and rot:
                notes.append(f"joint '{jname}' ({jtype}): no rotation accmocap can use; welded at zero coordinates")

            # translations
            free = False
            lin_t = []
            for k, axis, coords, f in trans_slots:
                if not coords:
                    continue
                lin = (1.0, 0.0) if f is None else _linear(osim, f)
                lin_t.append((axis, coords, lin, f))
            if lin_t:
                world_xyz = (psg == WORLD and len(lin_t) == 3 and np.allclose(R_gP, np.eye(3), atol=1e-12)
                             and all(lin is not None and lin == (1.0, 0.0) and len(cs) == 1
                                     and np.allclose(axis, np.eye(3)[i], atol=1e-12)
                                     for i, (axis, cs, lin, _) in enumerate(lin_t)))
                if world_xyz and len(dof_axes) == 3:
                    free = True
                    for a, (_, cs, _, _) in zip("xyz", lin_t):
                        trans_map[f"{jname}_t{a}"] = cs[0]
                else:
                    for axis, cs, lin, f in lin_t:
                        kind = "a translation DOF" if lin is not None else f"a {f.getConcreteClassName()}"
                        notes.append(f"joint '{jname}': translation along {_fmt(axis)} follows {', '.join(cs)} "
                                     f"({kind}); held at its value at zero coordinates")

            if not dof_axes:     # welded: the child body joins the parent's segment
                body_seg[cbody] = psg
                continue
            # the child segment: body axes, origin at the joint centre (child frame's origin)
            seg_frame[cbody] = (R_gC, p_gB)
            body_seg[cbody] = cbody
            axes_parent = [R_gs.T @ R_gP @ a for a in dof_axes]
            F = R_gs.T @ R_gC
            origin = R_gs.T @ (p_gB - p_gs)
            for c in dof_coords:
                co = om.getCoordinateSet().get(c)
                if co.getMotionType() != 1:       # Rotational
                    notes.append(f"coordinate '{c}' of joint '{jname}' is not rotational in the .osim; used as an angle")
                lo, hi = co.getRangeMin(), co.getRangeMax()
                if co.get_locked():
                    notes.append(f"coordinate '{c}' is locked in the .osim; it is a free DOF here")
                limits.append([float(np.degrees(lo)), float(np.degrees(hi))])
            jd = {"name": jname, "parent": psg, "segment": cbody, "origin": origin.tolist(),
                  "axes": [a.tolist() for a in axes_parent]}
            if not np.allclose(F, np.eye(3), atol=1e-15):
                jd["frame_rotation"] = F.tolist()
            if free:
                jd["free"] = True
            if all(hi - lo < 360.0 for lo, hi in limits) and all(lo < hi for lo, hi in limits):
                jd["limits"] = limits
            else:
                notes.append(f"joint '{jname}': a coordinate range of 360 deg or more; no limits")
            joints_out.append(jd)
            for k, c in enumerate(dof_coords):
                coord_map[f"{jname}_{k + 1}"] = c
        if not progress:
            names = [jointset.get(ji).getName() for ji in pending]
            raise ModelError(f"{p}: joints {', '.join(names)} do not connect to the ground")

    for i in range(om.getConstraintSet().getSize()):
        c = om.getConstraintSet().get(i)
        notes.append(f"constraint '{c.getName()}' ({c.getConcreteClassName()}) is left out")
    # bodies in their segments
    body_in_segment = {}
    for i in range(om.getBodySet().getSize()):
        b = om.getBodySet().get(i)
        bn = b.getName()
        if bn not in body_seg:
            notes.append(f"body '{bn}' is not connected to the ground by any joint; left out")
            continue
        R_gb, p_gb = X(b)
        R_gs, p_gs = seg_frame[body_seg[bn]]
        body_in_segment[bn] = (body_seg[bn], R_gs.T @ R_gb, R_gs.T @ (p_gb - p_gs))
    if not joints_out:
        raise ModelError(f"{p}: no joint with a rotation accmocap can represent")

    units_out = []
    for u in units or []:
        if u["body"] not in body_in_segment:
            raise ModelError(f"unit '{u['name']}': body '{u['body']}' is not in {p.name} (bodies: "
                             f"{', '.join(sorted(body_in_segment))})")
        seg, R_sb, p_sb = body_in_segment[u["body"]]
        if seg == WORLD:
            raise ModelError(f"unit '{u['name']}': body '{u['body']}' is fixed to the ground; a unit must sit on a "
                             "moving body")
        units_out.append({"name": u["name"], "segment": seg, "position": (p_sb + R_sb @ u["position"]).tolist(),
                          "rotation": (R_sb @ u["rotation"]).tolist()})
    model = BodyModel.build(name or om.getName() or p.stem, joints_out, units_out, gravity=gravity.tolist(),
                            source=str(p), description=f"converted from {p.name} by accmocap model from-osim")
    return OsimConversion(model, coord_map, trans_map, notes, body_in_segment)
