"""accmocap: motion capture of the human body with accelerometers.

The public API is ``__all__`` (listed in docs/api.md): models, recordings, ``capture``, calibration
objects, simulation, and the namespaces ``accmocap.calibrate``, ``accmocap.stream`` and
``accmocap.export``.  Other modules are internal.  Layers: docs/architecture.md.

Units in memory: radians, metres, seconds, specific force in g (g0 = 9.80665 m/s^2).
"""

from . import calibrate, export, stream  # the namespaces accmocap.calibrate, accmocap.export, accmocap.stream
from ._version import __version__
from .capture import CapturePipeline, CaptureResult, capture
from .errors import (AccmocapError, AccmocapWarning, CalibrationError, InputFileError, ModelError, MotionError,
                     OutputFileError, RecordingFormatError)
from .flags import Flag, Status, StreamFlag
from .io.calibration import CalibrationResult, CalibrationSet
from .io.tables import (AnglesTable, Recording, read_angles_csv, read_recording_csv, write_angles_csv,
                        write_recording_csv)
from .kinematics import G0_MPS2, forward_kinematics, sensor_model, unit_world_poses
from .model import PRESETS, BodyModel, load_model, model_from_toml
from .motions import make_motion
from .report.metrics import angle_errors
from .simulate import IDEAL, REALISTIC, ErrorModel, PiecewiseStaticMotion, simulate


def read_recording(path, model: BodyModel) -> Recording:
    """A recording file (``.csv``, docs/formats.md: time s, then ``<unit>_x,y,z`` in g and optional
    gyroscope columns) checked against the model's units.  Other formats: ``accmocap import``."""
    from pathlib import Path
    if Path(path).suffix.lower() != ".csv":
        raise RecordingFormatError(f"'{path}': a recording is read from an accmocap recording CSV (.csv); convert "
                                   "other formats with `accmocap import` first", path=str(path))
    return read_recording_csv(path, model)


__all__ = [
    # models and recordings
    "load_model", "model_from_toml", "BodyModel", "PRESETS", "read_recording", "Recording",
    "read_recording_csv", "write_recording_csv",
    # capture
    "capture", "CapturePipeline", "CaptureResult", "AnglesTable", "read_angles_csv", "write_angles_csv",
    "Flag", "Status", "StreamFlag",
    # calibration objects (the algorithms: accmocap.calibrate)
    "CalibrationResult", "CalibrationSet",
    # simulation, motions, metrics
    "simulate", "make_motion", "PiecewiseStaticMotion", "ErrorModel", "IDEAL", "REALISTIC", "angle_errors",
    # kinematics
    "G0_MPS2", "forward_kinematics", "sensor_model", "unit_world_poses",
    # namespaces
    "calibrate", "stream", "export",
    # errors (every class: accmocap.errors)
    "AccmocapError", "AccmocapWarning", "CalibrationError", "InputFileError", "ModelError", "MotionError",
    "OutputFileError", "RecordingFormatError",
    "__version__",
]
