"""BVH (Biovision hierarchy) motion files: reader and forward kinematics.

A BVH file has a ``HIERARCHY`` (a tree of joints, each with an ``OFFSET`` from its parent in the
parent's frame and a list of ``CHANNELS``) and a ``MOTION`` section (``Frames: N``,
``Frame Time: dt`` and N lines with one value per channel, in hierarchy order).

Conventions used here (those of the BVH format, see ``docs/formats.md``):

* rotation channels are in degrees; a joint's local rotation is the product of its rotation
  channels *in the order listed* (intrinsic, moving axes): ``Zrotation Xrotation Yrotation`` gives
  ``R_parent_joint = Rz(z) Rx(x) Ry(y)``.  The order may differ from joint to joint (the CMU files
  use ZYX for the spine and legs and ZXY for the arms), so it is read per joint;
* position channels (normally only on the root) and offsets are in the file's length unit; the
  reader multiplies them by ``length_unit_m`` (1.0 for files already in metres, as the CMU takes
  in ``../shared/data/cmu_bvh/``; 0.0254 for inches);
* a joint's frame is its parent's frame moved by ``OFFSET`` and turned by its channels:
  ``R_world_joint = R_world_parent R_parent_joint``, ``p_joint = p_parent + R_world_parent offset``
  (the root: ``p = offset + position channels``).

The BVH world frame is the file's own (for the CMU takes: y up, x to the subject's left, z forward
in the rest pose); mapping it onto accmocap's world (x forward, y up, z right) is done by
:mod:`accmocap.humanmotion`.

Every error names the file and the line and says what was expected.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import AccmocapError
from ..errors import MotionFileError  # noqa: F401 (defined in errors.py, importable here too)
from ..kinematics.rotations import axis_rotation
from .files import read_text_file

__all__ = ["MotionFileError", "BvhJoint", "BvhData", "read_bvh", "parse_bvh"]

_ROT = {"Xrotation": "x", "Yrotation": "y", "Zrotation": "z"}
_POS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


@dataclass(frozen=True)
class BvhJoint:
    """One joint of the hierarchy.

    name; parent: index of the parent joint (-1 for the root); offset_m (3,) in the parent's
    frame, metres; channels: channel names in file order; channel_start: index of its first
    channel in a motion row; end_site_m: the ``End Site`` offset (3,) in metres, or None.
    """

    name: str
    parent: int
    offset_m: np.ndarray
    channels: tuple[str, ...]
    channel_start: int
    end_site_m: np.ndarray | None = None


@dataclass
class BvhData:
    """A parsed BVH file.  ``motion`` (N, C) holds the raw channel values (degrees, file length
    unit times ``length_unit_m``, i.e. metres for position channels)."""

    joints: list[BvhJoint]
    frame_time_s: float
    motion: np.ndarray
    source: str = "<memory>"
    _index: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        self._index = {j.name: i for i, j in enumerate(self.joints)}

    @property
    def n_frames(self) -> int:
        return self.motion.shape[0]

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.frame_time_s

    @property
    def time_s(self) -> np.ndarray:
        """(N,) seconds from 0."""
        return np.arange(self.n_frames) * self.frame_time_s

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    def index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise MotionFileError(f"BVH has no joint '{name}' (joints: {', '.join(self.joint_names)})",
                                  path=self.source) from None

    def local_rotation(self, name: str) -> np.ndarray:
        """``R_parent_joint`` (N, 3, 3) from the joint's rotation channels in file order."""
        j = self.joints[self.index(name)]
        R = np.broadcast_to(np.eye(3), (self.n_frames, 3, 3))
        for k, ch in enumerate(j.channels):
            if ch in _ROT:
                R = R @ axis_rotation(_ROT[ch], np.radians(self.motion[:, j.channel_start + k]))
        return np.array(R)

    def local_translation_m(self, name: str) -> np.ndarray:
        """(N, 3) position channels of a joint (zeros where it has none), metres."""
        j = self.joints[self.index(name)]
        p = np.zeros((self.n_frames, 3))
        for k, ch in enumerate(j.channels):
            if ch in _POS:
                p[:, _POS[ch]] = self.motion[:, j.channel_start + k]
        return p

    def global_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Every joint's ``(R_world_joint (N,3,3), p_world_m (N,3))`` in the file's world frame."""
        out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for j in self.joints:
            R_loc = self.local_rotation(j.name)
            if j.parent < 0:
                p = j.offset_m + self.local_translation_m(j.name)
                out[j.name] = (R_loc, p)
            else:
                Rp, pp = out[self.joints[j.parent].name]
                p = pp + Rp @ j.offset_m + np.einsum("nij,nj->ni", Rp, self.local_translation_m(j.name))
                out[j.name] = (Rp @ R_loc, p)
        return out


def read_bvh(path: str | Path, length_unit_m: float = 1.0) -> BvhData:
    """Read a BVH file (see the module docstring for conventions)."""
    return parse_bvh(read_text_file(path, "BVH file"), source=str(path), length_unit_m=length_unit_m)


def _floats(tokens, src, line, what):
    try:
        return [float(t) for t in tokens]
    except ValueError:
        bad = next(t for t in tokens if not _isfloat(t))
        raise MotionFileError(f"{what}: '{bad}' is not a number", path=src, line=line) from None


def _isfloat(t):
    try:
        float(t)
        return True
    except ValueError:
        return False


def parse_bvh(text: str, source: str = "<string>", length_unit_m: float = 1.0) -> BvhData:
    """Parse BVH text; errors name ``source`` and the line (1-based)."""
    lines = text.splitlines()
    # tokens with their line numbers, hierarchy part only
    pos = 0

    def next_nonempty():
        nonlocal pos
        while pos < len(lines) and not lines[pos].strip():
            pos += 1
        if pos >= len(lines):
            return None, len(lines)
        toks = lines[pos].split()
        pos += 1
        return toks, pos

    toks, ln = next_nonempty()
    if toks is None or toks[0].upper() != "HIERARCHY":
        raise MotionFileError("expected 'HIERARCHY' as the first word of a BVH file", path=source, line=ln)
    joints: list[BvhJoint] = []
    n_channels = 0
    # a small recursive-descent parser over lines
    stack: list[dict] = []          # open blocks: {"kind": "joint"/"end", "index": int}
    pending: dict | None = None     # joint or end site waiting for its "{"
    root_seen = False
    while True:
        toks, ln = next_nonempty()
        if toks is None:
            raise MotionFileError("file ends inside HIERARCHY (unbalanced braces or no MOTION section)",
                                  path=source, line=ln)
        key = toks[0]
        if key in ("ROOT", "JOINT"):
            if key == "ROOT" and (root_seen or stack):
                raise MotionFileError("a second ROOT: only one hierarchy per file is supported", path=source, line=ln)
            if key == "JOINT" and not stack:
                raise MotionFileError("JOINT outside the ROOT's braces", path=source, line=ln)
            if len(toks) != 2:
                raise MotionFileError(f"expected '{key} <name>', got '{' '.join(toks)}'", path=source, line=ln)
            if stack and stack[-1]["kind"] == "end":
                raise MotionFileError("JOINT inside an End Site", path=source, line=ln)
            root_seen = True
            parent = stack[-1]["index"] if stack else -1
            pending = {"kind": "joint", "name": toks[1], "parent": parent, "offset": None, "channels": None,
                       "line": ln}
        elif key == "End":
            if len(toks) != 2 or toks[1] != "Site" or not stack:
                raise MotionFileError("expected 'End Site' inside a joint", path=source, line=ln)
            pending = {"kind": "end", "offset": None, "line": ln}
        elif key == "{":
            if pending is None:
                raise MotionFileError("'{' without a ROOT, JOINT or End Site before it", path=source, line=ln)
            if pending["kind"] == "joint":
                pending["index"] = len(joints)
                joints.append(None)  # placeholder, filled at "}"
            stack.append(pending)
            pending = None
        elif key == "}":
            if not stack:
                raise MotionFileError("'}' without a matching '{'", path=source, line=ln)
            blk = stack.pop()
            if blk["offset"] is None:
                raise MotionFileError(f"block opened at line {blk['line']} has no OFFSET", path=source, line=ln)
            if blk["kind"] == "end":
                owner = stack[-1]
                owner["end_site"] = blk["offset"]
            else:
                if blk["channels"] is None:
                    raise MotionFileError(f"joint '{blk['name']}' (line {blk['line']}) has no CHANNELS",
                                          path=source, line=ln)
                joints[blk["index"]] = BvhJoint(blk["name"], blk["parent"], blk["offset"], tuple(blk["channels"]),
                                                blk["channel_start"], blk.get("end_site"))
            if not stack:
                break
        elif key == "OFFSET":
            if not stack:
                raise MotionFileError("OFFSET outside a joint", path=source, line=ln)
            if len(toks) != 4:
                raise MotionFileError(f"OFFSET needs 3 numbers, got {len(toks) - 1}", path=source, line=ln)
            stack[-1]["offset"] = np.array(_floats(toks[1:], source, ln, "OFFSET")) * length_unit_m
        elif key == "CHANNELS":
            if not stack or stack[-1]["kind"] != "joint":
                raise MotionFileError("CHANNELS outside a joint", path=source, line=ln)
            try:
                count = int(toks[1])
            except (IndexError, ValueError):
                raise MotionFileError("expected 'CHANNELS <count> <names...>'", path=source, line=ln) from None
            names = toks[2:]
            if len(names) != count:
                raise MotionFileError(f"CHANNELS says {count} but lists {len(names)} names", path=source, line=ln)
            for nm in names:
                if nm not in _ROT and nm not in _POS:
                    raise MotionFileError(f"unknown channel '{nm}'; expected X/Y/Z + rotation/position",
                                          path=source, line=ln)
            stack[-1]["channels"] = names
            stack[-1]["channel_start"] = n_channels
            n_channels += count
        else:
            raise MotionFileError(f"unexpected '{key}' in HIERARCHY (expected ROOT, JOINT, End Site, OFFSET, "
                                  "CHANNELS or a brace)", path=source, line=ln)
    # ---- MOTION
    toks, ln = next_nonempty()
    if toks is None or toks[0].upper() != "MOTION":
        raise MotionFileError("expected 'MOTION' after the hierarchy", path=source, line=ln)
    toks, ln = next_nonempty()
    if toks is None or toks[0] != "Frames:" or len(toks) != 2 or not toks[1].isdigit():
        raise MotionFileError("expected 'Frames: <count>'", path=source, line=ln)
    n_frames = int(toks[1])
    toks, ln = next_nonempty()
    if toks is None or toks[:2] != ["Frame", "Time:"] or len(toks) != 3 or not _isfloat(toks[2]) \
            or not float(toks[2]) > 0:
        raise MotionFileError("expected 'Frame Time: <seconds > 0>'", path=source, line=ln)
    frame_time = float(toks[2])
    rows = []
    for i in range(pos, len(lines)):
        s = lines[i].split()
        if not s:
            continue
        if len(s) != n_channels:
            raise MotionFileError(f"frame has {len(s)} values, the hierarchy defines {n_channels} channels",
                                  path=source, line=i + 1)
        rows.append(_floats(s, source, i + 1, f"frame {len(rows) + 1}"))
    if len(rows) != n_frames:
        raise MotionFileError(f"'Frames: {n_frames}' but the file has {len(rows)} frame lines",
                              path=source, line=len(lines))
    motion = np.array(rows, dtype=float).reshape(n_frames, n_channels)
    for j in joints:
        for k, ch in enumerate(j.channels):
            if ch in _POS:
                motion[:, j.channel_start + k] *= length_unit_m
    if not np.all(np.isfinite(motion)):
        r = int(np.nonzero(~np.isfinite(motion).all(axis=1))[0][0])
        raise MotionFileError("frame holds a non-finite value (nan/inf)", path=source, line=None if r < 0 else
                              _frame_line(lines, pos, r))
    return BvhData(joints, frame_time, motion, source=source)


def _frame_line(lines, start, frame):
    k = -1
    for i in range(start, len(lines)):
        if lines[i].split():
            k += 1
            if k == frame:
                return i + 1
    return None
