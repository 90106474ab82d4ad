"""The exception tree of accmocap.

Every error raised on purpose derives from :class:`AccmocapError` and from the built-in exception
a caller would naturally catch (``ValueError``, ``FileNotFoundError``), so that both
``except AccmocapError`` and ``except ValueError`` work.  Messages say what was wrong, where
(file, row, column, field) and how to fix it in the library's own terms (a keyword argument, a
method name); advice about command-line options is the CLI's: an error may name the library option
that fixes it in ``option`` (``raise SeparationError(..., option="method")``), and the CLI adds the
matching flag to its one-line message (exit status 2).

Every exception and warning class of accmocap is defined here; the modules that raise them
import them from here (and some re-export them under their old import paths).
"""

from __future__ import annotations

import warnings

__all__ = ["MethodOptionError", 
    "AccmocapError",
    "ModelError",
    "MotionError",
    "InputFileError",
    "RecordingFormatError",
    "UnitsAtTheDoorError",
    "CalibrationError",
    "SourceError",
    "MotionFileError",
    "MethodError",
    "MethodOptionError",
    "ImuMethodError",
    "FusionError",
    "NoiseModelError",
    "SimulationError",
    "SeparationError",
    "EstimatorError",
    "InclinationParamsError",
    "StateError",
    "BatchError",
    "SchedulerError",
    "MissingDependencyError",
    "OutputFileError",
    "AccmocapWarning",
    "GeometryWarning",
    "ModelWarning",
    "SingularityWarning",
    "ObservabilityWarning",
    "warn",
]


class AccmocapError(Exception):
    """Root of every error accmocap raises on purpose.

    ``option``: the name of the library option (keyword argument) whose value is wrong or would fix
    it, where there is one; the CLI uses it to name its own flag."""

    def __init__(self, *args, option: str | None = None):
        super().__init__(*args)
        self.option = option


class ModelError(AccmocapError, ValueError):
    """A body model (TOML or preset) is invalid: names the field and the fix."""


class MotionError(AccmocapError, ValueError):
    """A motion name or motion table is invalid."""


class InputFileError(AccmocapError, FileNotFoundError):
    """An input file is missing or unreadable."""


class RecordingFormatError(AccmocapError, ValueError):
    """A recording or angles table has the wrong columns or values (names file, row, column)."""

    def __init__(self, message: str, *, path: str | None = None, row: int | None = None,
                 column: str | None = None, option: str | None = None):
        where = []
        if path is not None:
            where.append(f"{path}")
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column '{column}'")
        prefix = (", ".join(where) + ": ") if where else ""
        super().__init__(prefix + message, option=option)
        self.path = path
        self.row = row
        self.column = column


class UnitsAtTheDoorError(RecordingFormatError):
    """A recording whose readings are plainly not in g (m/s^2, raw counts), or a unit upside down
    against the model: refused before capture (``accmocap.calibrate.door``)."""


class CalibrationError(AccmocapError, ValueError):
    """A calibration file or calibration problem is invalid."""


class SourceError(AccmocapError, ValueError):
    """A live source specification or connection is invalid."""


class MotionFileError(AccmocapError, ValueError):
    """A motion file (BVH, OpenSim .mot) is malformed: names the file and the line."""

    def __init__(self, message: str, *, path: str | None = None, line: int | None = None):
        where = ", ".join(x for x in (str(path) if path is not None else None,
                                      f"line {line}" if line is not None else None) if x)
        super().__init__((where + ": " if where else "") + message)
        self.path = path
        self.line = line


class MethodError(AccmocapError, ValueError):
    """A capture method name or option is unknown, or the method cannot run on the model."""


class MethodOptionError(MethodError):
    """A capture method option (``noise_mg``, ``process_noise``, a noise file, ...) is invalid."""


class ImuMethodError(MethodError):
    """The imu method was given something it cannot use (names what and how to fix it)."""


class FusionError(AccmocapError, ValueError):
    """A fusion option is invalid."""


class NoiseModelError(AccmocapError, ValueError):
    """A noise covariance (``noise_cov_g2``) or a static interval is invalid."""


class SimulationError(AccmocapError, ValueError):
    """Sizes of the simulated error sources are invalid (names the option and the fix)."""


class SeparationError(AccmocapError, ValueError):
    """Options of the separation (mode, noise covariance) are invalid, or the units do not allow it."""


class InclinationParamsError(AccmocapError, ValueError):
    """A parameter of the inclination filter is out of range (names it and the fix)."""


class EstimatorError(MethodError):
    """An option of the model-based estimator is invalid (a :class:`MethodError`: the model-based
    method's options are capture method options)."""


class StateError(AccmocapError, ValueError):
    """A saved state cannot be used (another model or method, another version, damaged file)."""


class BatchError(AccmocapError, ValueError):
    """A batch run was asked for something impossible (no workers, two jobs with one output name)."""


class SchedulerError(AccmocapError, ConnectionError):
    """The Dask scheduler given (``scheduler``) cannot be reached."""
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


class GeometryWarning(AccmocapWarning):
    """Units are not where separation needs them (off the line through the joint, unused units)."""


class ModelWarning(AccmocapWarning):
    """Said when a model is loaded: a choice the model file left to a default (e.g. the branch rule
    of a 3-DOF joint without limits)."""


def warn(message: str, category: type[Warning] = AccmocapWarning) -> None:
    """Issue an accmocap warning pointing at the caller's caller."""
    warnings.warn(message, category, stacklevel=3)


class MethodOptionError(AccmocapError, ValueError):
    """A capture method option (noise, process noise, moving root, smoother; ``accmocap.capture.options``)
    is invalid."""
