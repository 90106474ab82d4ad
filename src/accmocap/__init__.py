"""accmocap: motion capture of the human body with accelerometers.

Public API (stages in the order data flows): body model -> kinematics -> simulate -> calibrate ->
separate -> angles -> fuse -> capture -> stream/live -> io/export -> report.

Units in memory: radians, metres, seconds, specific force in g (g0 = 9.80665 m/s^2).
"""

from .capture import CapturePipeline, CaptureResult, capture
from .errors import (AccmocapError, AccmocapWarning, CalibrationError, InputFileError, ModelError, MotionError,
                     RecordingFormatError)
from .io.tables import (AnglesTable, Recording, read_angles_csv, read_recording_csv, write_angles_csv,
                        write_recording_csv)
from .kinematics import G0_MPS2, forward_kinematics, sensor_model, unit_world_poses
from .model import PRESETS, BodyModel, load_model, model_from_toml
from .motions import make_motion
from .simulate import IDEAL, REALISTIC, ErrorModel, simulate

from ._version import __version__

__all__ = [
    "AccmocapError", "AccmocapWarning", "CalibrationError", "InputFileError", "ModelError", "MotionError",
    "RecordingFormatError", "AnglesTable", "Recording", "read_angles_csv", "read_recording_csv",
    "write_angles_csv", "write_recording_csv", "G0_MPS2", "forward_kinematics", "sensor_model",
    "unit_world_poses", "PRESETS", "BodyModel", "load_model", "model_from_toml", "IDEAL", "REALISTIC",
    "ErrorModel", "make_motion", "simulate", "CapturePipeline", "CaptureResult", "capture", "__version__",
]
