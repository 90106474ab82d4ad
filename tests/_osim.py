"""Helpers for the tests that use OpenSim itself (the ``opensim`` package, a test extra)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest


def need_opensim():
    """The ``opensim`` module, or skip the test with one line saying how to get it."""
    try:
        import opensim as osim
    except ImportError as exc:     # not installed, or installed without its shared libraries
        pytest.skip(f"opensim cannot be imported ({exc}): pip install opensim (or pip install '.[test]'); "
                    "these checks use OpenSim itself")
    osim.Logger.setLevelString("error")
    return osim


def kinematics_only_copy(src: Path, dst: Path) -> Path:
    """``src`` without its ``<ForceSet>`` (muscles): arm26.osim's Thelen muscles have a
    ``minimum_activation`` OpenSim 4.6 refuses, and forces play no part in kinematics."""
    text = Path(src).read_text()
    dst.write_text(re.sub(r"<ForceSet\b.*?</ForceSet>", "<ForceSet><objects/></ForceSet>", text, flags=re.S))
    return dst
