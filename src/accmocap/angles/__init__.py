"""Joint-angle estimation: solving joints from reference vectors, and the gravity-only method."""

from .observability import unobservable_dofs
from .solve import (FLAG_AMBIGUOUS, FLAG_DISAGREE, FLAG_DRIFT, FLAG_MOTION, FLAG_NAMES, FLAG_NO_DATA, FLAG_OUT_OF_LIMITS,
                    FLAG_RESET, FLAG_SINGULAR, FLAG_UNIT_EXCLUDED, solve_joint, wrap_into_limits)

__all__ = ["unobservable_dofs", "solve_joint", "wrap_into_limits",
           "FLAG_AMBIGUOUS", "FLAG_MOTION", "FLAG_NAMES", "FLAG_NO_DATA", "FLAG_OUT_OF_LIMITS",
           "FLAG_SINGULAR", "FLAG_UNIT_EXCLUDED", "FLAG_RESET", "FLAG_DISAGREE", "FLAG_DRIFT"]
