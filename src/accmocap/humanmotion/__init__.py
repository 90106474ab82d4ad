"""Real human motion (BVH, OpenSim .mot) mapped onto accmocap models, to drive the simulator."""

from .arm import (ARM_DOFS, HUMAN_MOTIONS, RootedTableMotion, arm_angles_from_bvh, arm_angles_from_mot, find_data_dir, human_motion,
                  lowpass)

__all__ = ["ARM_DOFS", "HUMAN_MOTIONS", "RootedTableMotion", "arm_angles_from_bvh", "arm_angles_from_mot", "find_data_dir",
           "human_motion", "lowpass"]
