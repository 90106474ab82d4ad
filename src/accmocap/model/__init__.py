"""Body model: segments, joints and units (built once, immutable)."""

from .body import BRANCH_RULES, WORLD, BodyModel, Joint, Unit
from .load import PRESETS, load_model, model_from_toml

__all__ = ["BodyModel", "Joint", "Unit", "WORLD", "load_model", "model_from_toml", "PRESETS", "BRANCH_RULES"]
