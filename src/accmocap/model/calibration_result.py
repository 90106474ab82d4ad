"""The result of a calibration run: per-unit calibrations plus a plain-JSON report."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timezone

from .unit_calibration import UnitCalibration

__all__ = ["CalibrationResult", "utc_now"]


def utc_now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


@dataclass
class CalibrationResult:
    """units: name -> :class:`UnitCalibration`; report: what was used and found (plain JSON);
    warnings: the warnings issued (also sent through :mod:`warnings`)."""

    method: str
    units: dict[str, UnitCalibration]
    report: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
