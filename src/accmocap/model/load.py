"""Load body models from TOML files or built-in presets."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from ..errors import InputFileError, ModelError
from .body import BodyModel
from .validate import check_columns, check_model_data

__all__ = ["load_model", "model_from_toml", "PRESETS", "preset_path"]

PRESETS = ("pendulum", "link2dof", "arm", "fullbody")

_TOP_KEYS = {"name", "gravity", "joints", "units", "description"}
_JOINT_KEYS = {"name", "parent", "segment", "origin", "axes", "limits", "frame_rotation", "free", "branch"}
_UNIT_KEYS = {"name", "segment", "position", "rotation"}


def preset_path(name: str):
    return resources.files("accmocap") / "presets" / f"{name}.toml"


def model_from_toml(text: str, source: str = "<string>") -> BodyModel:
    """Parse a TOML body model (fields documented in ``docs/formats.md``)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"{source}: malformed TOML: {exc}. Check quotes, brackets and '=' on that line.") from None
    _check_keys(data, _TOP_KEYS, source, "top level")
    for key, header in (("joints", "[[joints]]"), ("units", "[[units]]")):
        if not isinstance(data.get(key, []), list):
            raise ModelError(f"{source}: '{key}' must be an array of tables, written {header} before each entry")
    for i, j in enumerate(data.get("joints", [])):
        if not isinstance(j, dict):
            raise ModelError(f"{source}: joints[{i}] must be a table ([[joints]])")
        _check_keys(j, _JOINT_KEYS, source, f"joints[{i}]")
    for i, u in enumerate(data.get("units", [])):
        if not isinstance(u, dict):
            raise ModelError(f"{source}: units[{i}] must be a table ([[units]])")
        _check_keys(u, _UNIT_KEYS, source, f"units[{i}]")
    check_model_data(data, source)
    model = BodyModel.build(
        name=str(data.get("name", Path(source).stem)),
        joints=list(data.get("joints", [])),
        units=list(data.get("units", [])),
        gravity=data.get("gravity", (0.0, -1.0, 0.0)),
        source=source,
        description=str(data.get("description", "")),
        warn_defaults=True,
    )
    check_columns(model, source)
    return model


def load_model(spec: str | Path | BodyModel) -> BodyModel:
    """A model from a preset name (``pendulum``, ``link2dof``, ``arm``), a TOML path, or a model."""
    if isinstance(spec, BodyModel):
        return spec
    s = str(spec)
    if s in PRESETS:
        return model_from_toml(preset_path(s).read_text(), source=f"preset:{s}")
    p = Path(s)
    if p.suffix.lower() != ".toml" and not p.exists():
        raise ModelError(
            f"unknown model '{s}': not a preset ({', '.join(PRESETS)}) and no such TOML file")
    if not p.exists():
        raise InputFileError(f"model file '{s}' does not exist")
    if p.is_dir():
        raise InputFileError(f"model file '{s}' is a folder, not a TOML file")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputFileError(f"cannot read model file '{s}': {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise ModelError(f"{s}, line {line}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}); "
                         "save the model file as UTF-8") from None
    return model_from_toml(text, source=str(p))


def _check_keys(table: dict, allowed: set[str], source: str, where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ModelError(
            f"{source}, {where}: unknown field(s) {', '.join(repr(k) for k in unknown)}; "
            f"allowed: {', '.join(sorted(allowed))}")
