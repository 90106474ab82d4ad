"""The motion resolver: one spec string -> a :class:`~accmocap.simulate.motions.Motion`.

It stands above both the simulator (built-in motions, angles CSV tables) and :mod:`accmocap.humanmotion`
(a person's recorded motion, which itself is a :class:`~accmocap.simulate.motions.TableMotion`), so
neither of those has to import the other's caller.

Specs: a built-in name of :data:`~accmocap.simulate.motions.BUILTIN_MOTIONS` (``static:20,0`` holds a
pose in degrees); a human-motion name (``cmu:...``, ``opensense:...``, ``opensim:...``) or a ``.bvh``
/ ``.mot`` path (docs/human-motion.md); or an angles CSV path (docs/formats.md).
"""

from __future__ import annotations

from pathlib import Path

from .humanmotion import human_motion
from .model.body import BodyModel
from .simulate.motions import Motion, builtin_motion

__all__ = ["make_motion", "HUMAN_PREFIXES"]

HUMAN_PREFIXES = ("cmu", "opensense", "opensim")
"""Spec prefixes (``prefix:name``) that name a person's recorded motion."""


def make_motion(spec: str, model: BodyModel) -> Motion:
    """A motion from a built-in name, a human-motion name or file, or an angles CSV path."""
    name = str(spec).partition(":")[0]
    if name in HUMAN_PREFIXES or Path(str(spec)).suffix.lower() in (".bvh", ".mot"):
        return human_motion(spec, model)  # a person's arm motion on the arm preset (docs/human-motion.md)
    return builtin_motion(spec, model)
