"""Simulator: motions, sensor error models, and simulated recordings with truth."""

from .gyro import GYRO_IDEAL, GYRO_REALISTIC, GyroErrorModel, GyroErrors
from .errors import IDEAL, REALISTIC, ErrorModel, SimulationError, UnitErrors, psi_from_angles
from .motions import (BUILTIN_MOTIONS, Motion, PiecewiseStaticMotion, SinusoidMotion, StaticMotion,
                      TableMotion, builtin_motion)
from .simulator import Simulation, simulate, true_model

__all__ = ["IDEAL", "REALISTIC", "ErrorModel", "SimulationError", "UnitErrors", "psi_from_angles", "BUILTIN_MOTIONS", "Motion",
           "PiecewiseStaticMotion", "SinusoidMotion", "StaticMotion", "TableMotion", "builtin_motion",
           "Simulation", "simulate", "true_model", "GyroErrorModel", "GyroErrors", "GYRO_IDEAL", "GYRO_REALISTIC"]
