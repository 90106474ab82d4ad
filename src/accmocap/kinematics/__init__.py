"""Kinematics: rotations, forward kinematics and the Newton-Euler sensor model."""

from .forward import (G0_MPS2, SegmentState, SensorKinematics, forward_kinematics, joint_rotation,
                      sensor_model, unit_world_poses)
from .rotations import axis_rotation, rotation_from_rpy_deg, skew

__all__ = ["G0_MPS2", "SegmentState", "SensorKinematics", "forward_kinematics", "joint_rotation",
           "sensor_model", "unit_world_poses", "axis_rotation", "rotation_from_rpy_deg", "skew"]
