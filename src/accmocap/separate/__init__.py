"""Separate gravity (plus joint acceleration) from motion acceleration (seed section V, eq. 29-51).

Public API:

* :func:`split_pair` -- seed eq. 32 for one pair of readings with a known lever ratio ``k``.
* :func:`separate` -- every segment of a model: the joint's acceleration plus gravity in the
  segment frame and the motion part of every reading.
* :func:`plan_segments`, :func:`affine_weights` -- which units pair and with what weights.
* :func:`separation_report` -- the error analysis of eq. 33-37 for a model, as numbers.
* :class:`SeparationMethod` -- the ``dual`` and ``rigid`` capture methods.
"""

from .analysis import SeparationResult, format_report, separate, separation_report, split_pair
from .geometry import (DEFAULT_NOISE_G, QueryWeights, SegmentPlan, SeparationError, affine_weights,
                       length_error_bias_g, offset_bias_g, plan_segments)
from .method import GeometryWarning, SeparationMethod, rigid_applies, separation_applies

__all__ = ["split_pair", "separate", "SeparationResult", "separation_report", "format_report", "plan_segments",
           "affine_weights", "QueryWeights", "SegmentPlan", "SeparationError", "DEFAULT_NOISE_G",
           "length_error_bias_g", "offset_bias_g", "SeparationMethod", "GeometryWarning", "separation_applies",
           "rigid_applies"]
