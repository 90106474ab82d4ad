"""Calibration of units (intrinsics K, b) and of their mounting on the body (R_attach).

Stage 'calibrate' of the pipeline (seed section IV and its future work):

* :func:`calibrate_reference_poses` -- static poses of known orientation on a fixture (seed's method;
  ``params="psi"`` the seed's six angles, ``"full"`` K and b);
* :func:`calibrate_multi_position` -- reference-free, from |gravity| = 1 g in many still orientations;
* :func:`calibrate_mounting` -- each unit's R_attach from static body poses (and functional motions);
* :func:`write_calibration` / :func:`load_calibrations` -- the versioned JSON file and the
  :class:`CalibrationSet` that :class:`accmocap.CapturePipeline` applies;
* :func:`check_recording` -- catches unit mix-ups (m/s^2, flipped or swapped axes, wrong segment);
* :func:`calibrate_gyro` and friends (:mod:`accmocap.calibrate.gyro`) -- gyroscope bias, scale,
  misalignment, accelerometer-gyroscope alignment, mounting from the gyroscope, time offsets.

Unit model: ``reading = K ideal + b`` (g); applying: ``ideal = K^-1 (reading - b)``.
"""

from .check import CheckFinding, check_recording
from ..io.calibration import FORMAT, VERSION, CalibrationResult, CalibrationSet, load_calibrations, read_calibration, write_calibration
from .gyro import (FERRARIS_POSES, FERRARIS_TURNS, accel_from_labelled_poses, apply_time_offset, calibrate_gyro,
                   compare_with_imucal, labels_from_sections, mounting_from_gyro, read_imu_csv,
                   time_offset_by_rate_norm)
from .mounting import calibrate_mounting
from .multipos import calibrate_multi_position, g_norm_spread
from ..io.sensor_csv import read_sensor_csv
from .reference import calibrate_reference_poses, ideal_static_readings
from .static import Stretch, find_static_stretches
from ..model.unit_calibration import (UnitCalibration, axis_angle_errors_deg, axis_directions, canonical_lower, procrustes_rotation,
                   rotation_angle_deg)

__all__ = ["calibrate_reference_poses", "calibrate_multi_position", "calibrate_mounting", "check_recording",
           "CheckFinding", "write_calibration", "read_calibration", "load_calibrations", "CalibrationSet",
           "CalibrationResult", "UnitCalibration", "FORMAT", "VERSION", "find_static_stretches", "Stretch",
           "g_norm_spread", "read_sensor_csv", "ideal_static_readings", "axis_angle_errors_deg",
           "axis_directions", "canonical_lower", "procrustes_rotation", "rotation_angle_deg", "from_imucal",
           "calibrate_gyro", "accel_from_labelled_poses", "mounting_from_gyro", "time_offset_by_rate_norm",
           "apply_time_offset", "read_imu_csv", "labels_from_sections", "compare_with_imucal", "FERRARIS_POSES",
           "FERRARIS_TURNS"]


def from_imucal(path, unit_name: str, counts_per_g: float) -> UnitCalibration:
    """An imucal Ferraris calibration (``acc = R_a^-1 K_a^-1 (raw - b_a)``, m/s^2 from counts) as this
    package's unit model for readings given in g as ``counts / counts_per_g``:
    ``K = K_a R_a g0 / counts_per_g``, ``b = b_a / counts_per_g``.  (imucal's gravity is 9.81 m/s^2.)"""
    import json
    from pathlib import Path

    import numpy as np

    from ..errors import CalibrationError
    from ..kinematics.forward import G0_MPS2
    try:
        d = json.loads(Path(path).read_text())
        K_a, R_a, b_a = (np.asarray(d[k], float) for k in ("K_a", "R_a", "b_a"))
    except (OSError, ValueError, KeyError) as exc:
        raise CalibrationError(f"{path}: not an imucal calibration with K_a, R_a, b_a ({exc})") from None
    return UnitCalibration(name=unit_name, K=K_a @ R_a * G0_MPS2 / counts_per_g, bias_g=b_a / counts_per_g,
                           method=f"imucal {d.get('cal_type', '')}".strip())
