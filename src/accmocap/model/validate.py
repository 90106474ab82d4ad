"""Checks of a model file's values that the TOML parser cannot make (``docs/formats.md``, "Names and numbers").

* **Names** (joints, segments, parents, units) are ASCII letters, digits, ``_`` and ``-``, start with
  a letter or ``_``, and are at most 64 characters: they become CSV column names (``<joint>_1``,
  ``<unit>_x``) and TOML strings, where a comma, a quote or a newline would break the file.  The
  model's ``name`` and ``description`` are any text without control characters (no newline).
* **Numbers** (``gravity``, ``origin``, ``position``, ``rotation``, ``limits``) are TOML numbers, not
  strings or booleans, and finite.  Positions and origins are at most :data:`MAX_LENGTH_M` in
  magnitude (a body is metres long; 1e300 would overflow every computation downstream); limits are
  within +-:data:`MAX_LIMIT_DEG`.
* **Columns**: no name may make an output column twice, or one of the output's own columns
  (``time``, ``stream_flags``, ``stream_missed``): a joint named ``stream`` would give
  ``stream_flags``, which the stream writes itself.

Fields this module does not know (added by later model features) are left to
:meth:`accmocap.model.body.BodyModel.build`.
"""

from __future__ import annotations

import math
import re
import unicodedata

from ..errors import ModelError

__all__ = ["NAME_PATTERN", "MAX_LENGTH_M", "MAX_LIMIT_DEG", "RESERVED_COLUMNS", "check_model_data",
           "check_columns"]

NAME_PATTERN = re.compile(r"[A-Za-z_][A-Za-z0-9_-]{0,63}", re.ASCII)
MAX_LENGTH_M = 1000.0
MAX_LIMIT_DEG = 360.0
RESERVED_COLUMNS = ("time", "time_ms", "time_s", "seq", "bad", "stream_flags", "stream_missed")


def _check_name(value, where: str, field: str) -> None:
    if not isinstance(value, str):
        raise ModelError(f"{where}: '{field}' must be a string (in quotes), got {value!r}")
    if NAME_PATTERN.fullmatch(value) is None:
        raise ModelError(
            f"{where}: '{field}' = {value!r} is not a valid name; use 1 to 64 ASCII letters, digits, '_' or "
            "'-', starting with a letter or '_' (names become CSV column names)")


def _check_text(value, where: str, field: str) -> None:
    if not isinstance(value, str):
        raise ModelError(f"{where}: '{field}' must be a string (in quotes), got {value!r}")
    bad = [c for c in value if unicodedata.category(c) in ("Cc", "Cs")]
    if bad:
        raise ModelError(f"{where}: '{field}' holds a control character {bad[0]!r}; write it on one line")


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _check_numbers(value, where: str, field: str, shape: str, bound: float | None = None) -> None:
    """Every leaf of ``value`` (a list, nested lists) is a finite TOML number within +-bound.  A value
    that is not a list at all is left to :meth:`BodyModel.build`, which says what shape it needs."""
    if not isinstance(value, list):
        return
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, list):
            stack.extend(v)
            continue
        if isinstance(v, (str, bool)):
            raise ModelError(f"{where}: '{field}' must be {shape}, got {value!r} (write numbers without quotes; "
                             "true/false are not numbers)")
        if not _is_number(v):
            continue           # a table inside: the shape check of BodyModel.build reports it
        if not math.isfinite(v):
            raise ModelError(f"{where}: '{field}' must be {shape}, got {value!r} (finite numbers; no nan or inf)")
        if bound is not None and abs(v) > bound:
            raise ModelError(f"{where}: '{field}' must be {shape} within +-{bound:g}, got {value!r}")


def check_model_data(data: dict, source: str) -> None:
    """Check the names and numbers of parsed TOML model data (see the module docstring)."""
    if "name" in data:
        _check_text(data["name"], source, "name")
        if len(data["name"]) > 200:
            raise ModelError(f"{source}: 'name' is {len(data['name'])} characters long; at most 200")
    if "description" in data:
        _check_text(data["description"], source, "description")
    if "gravity" in data:
        _check_numbers(data["gravity"], source, "gravity", "3 numbers")
    for i, j in enumerate(data.get("joints", [])):
        where = f"{source}, joints[{i}]" + (f" ('{j['name']}')" if isinstance(j.get("name"), str) else "")
        for key in ("name", "parent", "segment"):
            if key in j:
                _check_name(j[key], where, key)
        if "origin" in j:
            _check_numbers(j["origin"], where, "origin", "3 numbers in metres", MAX_LENGTH_M)
        if "limits" in j:
            _check_numbers(j["limits"], where, "limits", "[low, high] pairs in degrees", MAX_LIMIT_DEG)
        if "axes" in j and isinstance(j["axes"], str) and not j["axes"].isascii():
            raise ModelError(f"{where}: 'axes' must be letters from x, y, z, got {j['axes']!r}")
    for i, u in enumerate(data.get("units", [])):
        where = f"{source}, units[{i}]" + (f" ('{u['name']}')" if isinstance(u.get("name"), str) else "")
        for key in ("name", "segment"):
            if key in u:
                _check_name(u[key], where, key)
        if "position" in u:
            _check_numbers(u["position"], where, "position", "3 numbers in metres", MAX_LENGTH_M)
        if "rotation" in u:
            _check_numbers(u["rotation"], where, "rotation", "3 rows of 3 numbers")


def check_columns(model, source: str) -> None:
    """No two of the model's output columns share a name, and none is one of the output's own."""
    cols: dict[str, str] = {c: "the output's own column" for c in RESERVED_COLUMNS}
    named = [(c, f"a DOF of joint '{j.name}'") for j in model.joints for c in j.dof_names]
    named += [(f"{c}_sd", f"an sd of joint '{j.name}'") for j in model.joints for c in j.dof_names]
    named += [(f"{j.name}_flags", f"the flags of joint '{j.name}'") for j in model.joints]
    named += [(f"{u.name}_status", f"the status of unit '{u.name}'") for u in model.units]
    named += [(c, f"a reading of unit '{u.name}'") for u in model.units for c in u.columns]
    for c, what in named:
        if c in cols:
            raise ModelError(f"{source}: column '{c}' ({what}) would clash with {cols[c]}; rename the joint or unit")
        cols[c] = what
