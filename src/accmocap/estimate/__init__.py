"""Model-based estimation: all units at once through the Newton-Euler sensor model.

* :class:`ModelBasedMethod` (capture method ``model``): a cubature Kalman filter over joint angles,
  rates and accelerations (and optionally the root's acceleration).
* :class:`SpecificForceModel`: a lean per-model form of the sensor model for many points at once.
* ``python -m accmocap.experiments.checks``: the estimator at pose jumps, gaps, a start at rest and the
  shoulder singularity, with its recovery features off and on.
"""

from .fastmodel import SpecificForceModel
from .model_method import ModelBasedMethod
from .params import EstimatorError, ModelParams

__all__ = ["ModelBasedMethod", "ModelParams", "EstimatorError", "SpecificForceModel"]
