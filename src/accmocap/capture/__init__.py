"""Capture pipeline: recording -> joint angles (batch and streaming share one code path)."""

from .files import CaptureFilesResult, capture_files
from .methods import METHODS, default_method, make_method, register_method
from .pipeline import (STATUS_FLAGGED, STATUS_IMPLAUSIBLE, STATUS_MISSING, STATUS_OK, STATUS_SATURATED,
                       CapturePipeline, CaptureResult, capture)

__all__ = ["METHODS", "default_method", "make_method", "register_method", "CapturePipeline", "CaptureResult",
           "capture", "capture_files", "CaptureFilesResult", "STATUS_OK", "STATUS_SATURATED", "STATUS_MISSING",
           "STATUS_FLAGGED", "STATUS_IMPLAUSIBLE"]
