"""Fusion of redundant units with per-sample uncertainty (seed section III, eq. 12-19).

* :mod:`.noise` -- each unit's noise covariance ``Q_i`` (g^2), estimated from static stretches.
* :mod:`.fusion` -- information-level (seed eq. 18-19) and measurement-level fusion of a segment's
  units, the joint's angles and their covariance, carried down the chain.
"""

from .fusion import (DEFAULT_MODE, MODES, VAR_CAP_RAD2, FusionError, SegmentFusion, fuse_information, fuse_readings,
                     fuse_segment, segment_noise_cov)
from .noise import (DEFAULT_NOISE_SD_MG, NoiseEstimate, NoiseModelError, default_noise_cov_g2, estimate_noise_cov,
                    find_static, resolve_noise_cov, static_mask_from_intervals)

__all__ = ["DEFAULT_MODE", "MODES", "VAR_CAP_RAD2", "FusionError", "SegmentFusion", "fuse_information",
           "fuse_readings", "fuse_segment", "segment_noise_cov", "DEFAULT_NOISE_SD_MG", "NoiseEstimate",
           "NoiseModelError", "default_noise_cov_g2", "estimate_noise_cov", "find_static", "resolve_noise_cov",
           "static_mask_from_intervals"]
