"""Save and restore a pipeline state (resume a stream where it stopped).

A state is a nested dict of numpy arrays, floats, ints, bools, strings, None, lists, tuples and
dicts (the pipeline's and its method's); types are kept (a tuple comes back a tuple, an int key an
int key, an array with its dtype and shape).  It is stored as a NumPy ``.npz`` archive without pickles: the arrays
as entries and the structure as a JSON manifest, with a format version, the model name, its units
and DOFs, and the method name.  Loading refuses a state written for another model or method.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import AccmocapError, InputFileError
from ..errors import StateError  # noqa: F401 (defined in errors.py, importable here too)
from ..io.files import replacing

__all__ = ["save_state", "load_state", "StateError", "STATE_VERSION"]

STATE_VERSION = 1
_FORMAT = "accmocap-pipeline-state"


def _encode(obj, arrays: dict, where: str):
    if isinstance(obj, dict):   # key/value pairs: keys keep their type (str, int, ...)
        return {"dict": [[_encode(k, arrays, f"{where} key"), _encode(v, arrays, f"{where}.{k}")]
                         for k, v in obj.items()]}
    if isinstance(obj, tuple):
        return {"tuple": [_encode(v, arrays, f"{where}[{i}]") for i, v in enumerate(obj)]}
    if isinstance(obj, list):
        return {"list": [_encode(v, arrays, f"{where}[{i}]") for i, v in enumerate(obj)]}
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise StateError(f"state entry {where} is an object array; only numeric arrays can be saved")
        key = f"a{len(arrays)}"
        arrays[key] = obj
        return {"array": key}
    if obj is None:
        return {"none": True}
    if isinstance(obj, (bool, np.bool_)):
        return {"bool": bool(obj)}
    if isinstance(obj, (int, np.integer)):
        return {"int": int(obj)}
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return {"float": v if math.isfinite(v) else repr(v)}
    if isinstance(obj, str):
        return {"str": obj}
    raise StateError(f"state entry {where} has type {type(obj).__name__}; a state may hold only arrays, numbers, "
                     "strings, None, lists, tuples and dicts")


def _decode(node, arrays):
    (kind, v), = node.items()
    if kind == "dict":
        return {_decode(k, arrays): _decode(x, arrays) for k, x in v}
    if kind == "list":
        return [_decode(x, arrays) for x in v]
    if kind == "tuple":
        return tuple(_decode(x, arrays) for x in v)
    if kind == "array":
        return np.array(arrays[v])
    if kind == "none":
        return None
    if kind == "float":
        return float(v)
    if kind == "int":
        return int(v)
    if kind == "bool":
        return bool(v)
    if kind == "str":
        return v
    raise StateError(f"unknown entry kind '{kind}' in the state manifest")


def _identity(pipeline) -> dict:
    m = pipeline.model
    return {"model": m.name, "unit_names": list(m.unit_names), "dof_names": list(m.dof_names),
            "method": getattr(pipeline.method, "name", type(pipeline.method).__name__)}


def save_state(pipeline, state: dict, path: str | Path) -> Path:
    """Write ``state`` (from ``pipeline.step``) to ``path`` (``.npz``); returns the path."""
    arrays: dict[str, np.ndarray] = {}
    tree = _encode(state, arrays, "state")
    manifest = dict(format=_FORMAT, version=STATE_VERSION, **_identity(pipeline), tree=tree)
    with replacing(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, __manifest__=np.array(json.dumps(manifest)), **arrays)
    return Path(path)


def load_state(pipeline, path: str | Path) -> dict:
    """Read a state saved by :func:`save_state` for this pipeline's model and method."""
    p = Path(path)
    if not p.exists():
        raise InputFileError(f"state file '{p}' does not exist")
    try:
        with np.load(p, allow_pickle=False) as z:
            manifest = json.loads(str(z["__manifest__"]))
            arrays = {k: z[k] for k in z.files if k != "__manifest__"}
    except (OSError, ValueError, KeyError) as exc:
        raise StateError(f"state file '{p}' is not an accmocap state ({exc}); save one with CapturePipeline.save_state") from None
    if manifest.get("format") != _FORMAT:
        raise StateError(f"state file '{p}' is not an accmocap pipeline state")
    if manifest.get("version") != STATE_VERSION:
        raise StateError(f"state file '{p}' has version {manifest.get('version')}; this accmocap reads version "
                         f"{STATE_VERSION}. Start without the state")
    want = _identity(pipeline)
    for key, what in (("model", "model"), ("unit_names", "units"), ("dof_names", "DOFs"), ("method", "method")):
        if manifest.get(key) != want[key]:
            got = manifest.get(key)
            got = ", ".join(got) if isinstance(got, list) else got
            exp = ", ".join(want[key]) if isinstance(want[key], list) else want[key]
            raise StateError(f"state file '{p}' was saved for {what} '{got}', but this pipeline has {what} '{exp}'; "
                             "use a state saved with the same model and method, or start without one")
    return _decode(manifest["tree"], arrays)
