"""The exception tree of accmocap.

Every error raised on purpose derives from :class:`AccmocapError` and from the built-in exception
a caller would naturally catch (``ValueError``, ``FileNotFoundError``), so that both
``except AccmocapError`` and ``except ValueError`` work.  Messages say what was wrong, where
(file, row, column, field) and how to fix it.  The CLI turns these into a one-line message and
exit status 2.
"""

from __future__ import annotations

import warnings

__all__ = [
    "AccmocapError",
    "ModelError",
    "MotionError",
    "InputFileError",
    "RecordingFormatError",
    "CalibrationError",
    "SourceError",
    "MissingDependencyError",
    "OutputFileError",
    "AccmocapWarning",
    "ModelWarning",
    "SingularityWarning",
    "ObservabilityWarning",
    "warn",
]


class AccmocapError(Exception):
    """Root of every error accmocap raises on purpose."""


class ModelError(AccmocapError, ValueError):
    """A body model (TOML or preset) is invalid: names the field and the fix."""


class MotionError(AccmocapError, ValueError):
    """A motion name or motion table is invalid."""


class InputFileError(AccmocapError, FileNotFoundError):
    """An input file is missing or unreadable."""


class RecordingFormatError(AccmocapError, ValueError):
    """A recording or angles table has the wrong columns or values (names file, row, column)."""

    def __init__(self, message: str, *, path: str | None = None, row: int | None = None,
                 column: str | None = None):
        where = []
        if path is not None:
            where.append(f"{path}")
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column '{column}'")
        prefix = (", ".join(where) + ": ") if where else ""
        super().__init__(prefix + message)
        self.path = path
        self.row = row
        self.column = column


class CalibrationError(AccmocapError, ValueError):
    """A calibration file or calibration problem is invalid."""


class SourceError(AccmocapError, ValueError):
    """A live source specification or connection is invalid."""


class OutputFileError(AccmocapError, OSError):
    """An output file or folder cannot be written (read-only, a file where a folder should be, ...)."""


class MissingDependencyError(AccmocapError, ImportError):
    """An optional dependency is not installed: the message gives the ``pip install`` line."""


class AccmocapWarning(UserWarning):
    """Root of accmocap's warnings (degenerate but legal situations)."""


class SingularityWarning(AccmocapWarning):
    """Samples near a singular pose were flagged."""


class ObservabilityWarning(AccmocapWarning):
    """A degree of freedom cannot be observed by the chosen method."""


class ModelWarning(AccmocapWarning):
    """Said when a model is loaded: a choice the model file left to a default (e.g. the branch rule
    of a 3-DOF joint without limits)."""


def warn(message: str, category: type[Warning] = AccmocapWarning) -> None:
    """Issue an accmocap warning pointing at the caller's caller."""
    warnings.warn(message, category, stacklevel=3)
