"""Capture methods: per-frame readings -> joint angles (gravity here; dual and rigid in separate/, model in estimate/)."""

from .gravity import GravityMethod, MethodOutput

__all__ = ["GravityMethod", "MethodOutput"]
