"""A person's arm motion (BVH or OpenSim .mot) mapped onto the ``arm`` preset.

The ``arm`` preset has a 2-DOF shoulder ``R_torso_upperarm = Rz(shoulder_1) Rx(shoulder_2)``
(flexion, then ab/adduction; the upper arm hangs along ``-y`` at zero) and a 1-DOF elbow
``Rz(elbow_1)`` (flexion).  World frame: x forward, y up, z to the right; the preset's world is
the person's torso.  The mapping keeps what those three angles can hold and drops the rest
(``docs/human-motion.md``):

* **BVH** (positions, so it does not depend on the file's Euler sequences): the upper-arm
  direction ``shoulder -> elbow`` is expressed in the torso frame (the parent of the collar,
  ``Chest2`` in the CMU skeleton), turned into accmocap axes (forward, up, lateral found from the
  skeleton's rest pose: up = the file's +y, lateral = the horizontal part of the torso -> shoulder
  offset), and solved for the two shoulder angles with :func:`accmocap.angles.solve_joint`
  (the branch inside the limits, continuity between frames).  The elbow angle is the angle
  between the upper-arm and forearm (``elbow -> wrist``) directions, in ``[0, 180]`` deg.
* **OpenSim .mot**: the gait models' shoulder is ``Rz(arm_flex) Rx(arm_add) Ry(arm_rot)`` in the
  thorax frame (x forward, y up, z right, as here), so the humerus direction is exactly
  ``Rz(arm_flex) Rx(arm_add) (-y)``: ``shoulder_1 = arm_flex``, ``shoulder_2 = arm_add``,
  ``elbow_1 = elbow_flex``.  ``arm26``: ``shoulder_1 = r_shoulder_elev`` (its axis is within
  3.4 deg of z), ``shoulder_2 = 0``, ``elbow_1 = r_elbow_flex``.

Lost: humeral (axial) rotation, forearm pronation/supination, the wrist, the carrying angle and
the oblique elbow axis (the preset's elbow axis is the upper arm's z axis), shoulder girdle
(collar) motion relative to the torso in .mot files, and all torso motion (the preset's
shoulder is fixed in the world).  The left arm is mirrored onto the right-arm preset (lateral =
outward).  The angles are low-pass filtered (zero-phase 4th-order Butterworth, ``lowpass_hz``,
6 Hz by default as usual for kinematics) before the spline of :class:`TableMotion` is fitted, so
the simulator's accelerations are not dominated by marker noise.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import butter, filtfilt

from ..angles.solve import solve_joint
from ..errors import MotionError
from ..io.bvh import BvhData, read_bvh
from ..io.mot import MotTable, read_mot
from ..model.body import BodyModel
from ..simulate.motions import TableMotion

__all__ = ["ARM_DOFS", "HUMAN_MOTIONS", "RootedTableMotion", "arm_angles_from_bvh", "arm_angles_from_mot",
           "human_motion",
           "find_data_dir", "lowpass"]

ARM_DOFS = ["shoulder_1", "shoulder_2", "elbow_1"]

HUMAN_MOTIONS = {
    "cmu:131_01": ("cmu_bvh/scaled_131_01.bvh", "CMU subject 131, take 01: start, walk, stop (BVH, 120 Hz, 8.3 s)"),
    "cmu:131_02": ("cmu_bvh/scaled_131_02.bvh", "CMU subject 131, take 02: start, walk, stop (BVH, 120 Hz, 10.4 s)"),
    "cmu:131_03": ("cmu_bvh/scaled_131_03.bvh", "CMU subject 131, take 03: start, hop, stop (BVH, 120 Hz, 10.4 s)"),
    "opensense:running": ("opensim_opensense/mot/subject02_running_arms_ik.mot",
                          "OpenSim subject02 running with arms, inverse kinematics (.mot, 60 Hz, 10 s)"),
    "opensim:arm26": ("opensim_opensense/mot/arm26_InverseKinematics.mot",
                      "OpenSim arm26 model: elbow flexion 0-90 deg (.mot, 120 Hz, 1 s)"),
}


def find_data_dir(data_dir: str | Path | None = None) -> Path:
    """The real-data folder: ``data_dir``, else ``$ACCMOCAP_DATA``, else ``../shared/data`` from the
    working directory or from the source tree."""
    cands = [data_dir] if data_dir is not None else []
    if data_dir is None:
        if os.environ.get("ACCMOCAP_DATA"):
            cands.append(os.environ["ACCMOCAP_DATA"])
        cands += [Path.cwd().parent / "shared" / "data", Path(__file__).resolve().parents[3].parent / "shared" / "data"]
    for c in cands:
        if c is not None and Path(c).is_dir():
            return Path(c)
    raise MotionError(f"real-data folder not found (tried {', '.join(str(c) for c in cands)}); pass data_dir= "
                      "or set ACCMOCAP_DATA to the folder holding cmu_bvh/ and opensim_opensense/",
                      option="data_dir")


def lowpass(time_s: np.ndarray, q: np.ndarray, cutoff_hz: float | None) -> np.ndarray:
    """Zero-phase 4th-order Butterworth low-pass along time (axis 0); ``None`` or 0: unchanged."""
    if not cutoff_hz:
        return q
    fs = 1.0 / float(np.median(np.diff(time_s)))
    if cutoff_hz >= 0.5 * fs:
        raise MotionError(f"lowpass_hz={cutoff_hz} must be below half the sampling rate ({0.5 * fs:.3g} Hz)")
    b, a = butter(4, cutoff_hz / (0.5 * fs))
    if len(q) <= 3 * max(len(a), len(b)):
        raise MotionError(f"motion has {len(q)} frames: too short to low-pass filter; use lowpass_hz=0")
    return filtfilt(b, a, q, axis=0)


def _arm_joints(model: BodyModel | None):
    if model is None:
        from ..model.load import load_model
        model = load_model("arm")
    if model.dof_names != ARM_DOFS:
        raise MotionError(f"human arm motions map onto DOFs {', '.join(ARM_DOFS)} (the 'arm' preset); model "
                          f"'{model.name}' has {', '.join(model.dof_names)}")
    return model


def _bvh_axes(bvh: BvhData, side: str, torso: str, shoulder: str) -> np.ndarray:
    """``C`` (3, 3): rows are forward, up and lateral (outward on ``side``) in the torso's rest
    frame (BVH coordinates); ``v_accmocap = C v_bvh``.  A reflection for the left arm."""
    up = np.array([0.0, 1.0, 0.0])
    lat = np.zeros(3)
    i = bvh.index(shoulder)
    t = bvh.index(torso)
    while i != t and i >= 0:          # sum of offsets from the torso joint to the shoulder
        lat += bvh.joints[i].offset_m
        i = bvh.joints[i].parent
    if i != t:
        raise MotionError(f"BVH joint '{shoulder}' is not below '{torso}'; pass torso= the joint above the arm")
    lat = lat - (lat @ up) * up
    if np.linalg.norm(lat) < 1e-6:
        raise MotionError(f"cannot tell left from right: '{shoulder}' lies straight above/below '{torso}' "
                          "in the rest pose")
    lat /= np.linalg.norm(lat)
    if side == "right":
        fwd = np.cross(up, lat)
    else:
        fwd = np.cross(lat, up)        # mirrored: lateral = outward left, forward stays forward
    return np.stack([fwd, up, lat])


def arm_angles_from_bvh(bvh: BvhData, model: BodyModel | None = None, side: str = "right",
                        torso: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(time_s (N,), q_rad (N, 3))``: the arm preset's angles for one arm of a BVH skeleton."""
    model = _arm_joints(model)
    if side not in ("right", "left"):
        raise MotionError(f"side must be 'right' or 'left', got '{side}'")
    S = "Right" if side == "right" else "Left"
    names = bvh.joint_names
    need = [f"{S}Shoulder", f"{S}Elbow", f"{S}Wrist"]
    missing = [n for n in need if n not in names]
    if missing:
        raise MotionError(f"{bvh.source}: BVH skeleton lacks joint(s) {', '.join(missing)} needed for the {side} arm "
                          f"(CMU naming {', '.join(need)})")
    sh = bvh.index(need[0])
    if torso is None:
        collar = f"{S}Collar" if f"{S}Collar" in names else None
        above = bvh.index(collar) if collar else sh
        torso = bvh.joints[bvh.joints[above].parent].name if bvh.joints[above].parent >= 0 else bvh.joints[above].name
    g = bvh.global_poses()
    R_wt = g[torso][0]
    C = _bvh_axes(bvh, side, torso, need[0])
    d_ua = g[need[1]][1] - g[need[0]][1]
    d_fa = g[need[2]][1] - g[need[1]][1]
    u_ua = np.einsum("ij,nkj,nk->ni", C, R_wt, d_ua)      # C R_world_torso^T d, torso frame, accmocap axes
    u_ua /= np.linalg.norm(u_ua, axis=1, keepdims=True)
    sj = model.joint("shoulder")
    q_sh, _, _ = solve_joint(sj, u_ua, np.tile([0.0, -1.0, 0.0], (len(u_ua), 1)), None)
    c = np.einsum("ni,ni->n", d_ua, d_fa) / (np.linalg.norm(d_ua, axis=1) * np.linalg.norm(d_fa, axis=1))
    elbow = np.arccos(np.clip(c, -1.0, 1.0))
    q = np.column_stack([np.unwrap(q_sh, axis=0), elbow])
    return bvh.time_s, q


_MOT_SETS = [
    ("arm_flex_{s}", "arm_add_{s}", "elbow_flex_{s}"),     # gait2392 / Rajagopal / subject02 models
    ("{s}_shoulder_elev", None, "{s}_elbow_flex"),          # arm26
]


def arm_angles_from_mot(mot: MotTable, model: BodyModel | None = None, side: str = "right"):
    """``(time_s (N,), q_rad (N, 3))`` from an OpenSim .mot (see the module docstring)."""
    _arm_joints(model)
    if side not in ("right", "left"):
        raise MotionError(f"side must be 'right' or 'left', got '{side}'")
    s = side[0]
    for flex, add, elbow in _MOT_SETS:
        cols = [None if c is None else c.format(s=s) for c in (flex, add, elbow)]
        if all(c is None or mot.has(c) for c in cols):
            q = np.column_stack([np.zeros(len(mot)) if c is None else mot.column(c) for c in cols])
            return mot.time_s - mot.time_s[0], q
    wanted = " or ".join(", ".join(c.format(s=s) for c in st if c) for st in _MOT_SETS)
    raise MotionError(f"{mot.source}: no {side}-arm coordinates; expected columns {wanted}")


class RootedTableMotion(TableMotion):
    """A :class:`TableMotion` whose root (the shoulder) also translates: ``root_p_m`` (N, 3) at
    the table's times, world frame, fitted by a cubic spline (acceleration from its second
    derivative, held at zero outside the table)."""

    def __init__(self, time_s, q_rad, root_p_m):
        super().__init__(time_s, q_rad)
        self._root = CubicSpline(self.time_s, np.asarray(root_p_m, float), axis=0)

    def root(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, float)) + self.time_s[0]
        inside = (t >= self.time_s[0]) & (t <= self.time_s[-1])
        tc = np.clip(t, self.time_s[0], self.time_s[-1])
        return self._root(tc), self._root(tc, 2) * inside[:, None]


def human_motion(spec: str | Path, model: BodyModel | None = None, *, side: str = "right",
                 lowpass_hz: float | None = 6.0, data_dir: str | Path | None = None,
                 in_degrees: bool | None = None, with_root: bool = False) -> TableMotion:
    """A real person's arm motion on the ``arm`` preset, as a :class:`TableMotion`.

    ``spec``: a name of :data:`HUMAN_MOTIONS` (e.g. ``"cmu:131_01"``, resolved in the real-data
    folder, see :func:`find_data_dir`) or a path to a ``.bvh`` or ``.mot`` file.
    ``with_root`` (.mot only): also translate the shoulder with the pelvis (``pelvis_tx/ty/tz``;
    the OpenSim ground frame is x forward, y up, z right as here), low-passed like the angles: a
    moving root (:class:`RootedTableMotion`).  The torso's rotation is still ignored.
    """
    key = str(spec)
    if key in HUMAN_MOTIONS:
        path = find_data_dir(data_dir) / HUMAN_MOTIONS[key][0]
    else:
        path = Path(key)
        if path.suffix.lower() not in (".bvh", ".mot", ".sto"):
            raise MotionError(f"unknown human motion '{spec}': use one of {', '.join(HUMAN_MOTIONS)} "
                              "or a .bvh/.mot path")
    root = None
    if path.suffix.lower() == ".bvh":
        bvh = read_bvh(path)
        t, q = arm_angles_from_bvh(bvh, model, side=side)
        if with_root:
            raise MotionError(f"{path}: with_root is available for OpenSim .mot files (pelvis_tx/ty/tz) only; "
                              "a BVH root walks in the room's axes, not the torso's")
    else:
        mot = read_mot(path, in_degrees=in_degrees)
        t, q = arm_angles_from_mot(mot, model, side=side)
        if with_root:
            cols = ("pelvis_tx", "pelvis_ty", "pelvis_tz")
            if not all(mot.has(c) for c in cols):
                raise MotionError(f"{path}: with_root needs columns {', '.join(cols)}")
            root = np.column_stack([mot.column(c) for c in cols])
    if root is not None:
        return RootedTableMotion(t, lowpass(t, q, lowpass_hz), lowpass(t, root, lowpass_hz))
    return TableMotion(t, lowpass(t, q, lowpass_hz))
