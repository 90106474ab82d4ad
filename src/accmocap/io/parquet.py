"""Angles as Parquet (pyarrow): the angles CSV's columns, binary and compressed, for long recordings.

Columns as in the angles CSV (``docs/formats.md``): ``time`` (float64, s), one float64 column per
DOF (degrees), ``<dof>_sd`` (degrees) when present, then the flag and status columns (int64 bit
fields).  Each field's metadata has its ``unit``; the schema metadata has ``accmocap.format =
angles``, ``accmocap.version = 1``, ``units`` (JSON column -> unit), ``dof_names`` (JSON) and
``model`` (the model's name, when known).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputFileError, RecordingFormatError
from ..io.tables import AnglesTable
from ..io.files import replacing

__all__ = ["write_angles_parquet", "read_angles_parquet"]


def _unit(col: str, dofs: set[str]) -> str:
    if col == "time":
        return "s"
    if col in dofs or (col.endswith("_sd") and col[:-3] in dofs):
        return "deg"
    if col.endswith("_flags") or col.endswith("_status"):
        return "bit field"
    return ""


def write_angles_parquet(path: str | Path, table: AnglesTable, *, model_name: str | None = None) -> Path:
    """Write ``table`` to ``path`` (written under a temporary name, then renamed)."""
    from .._optional import require
    pa = require("pyarrow", "pyarrow", "parquet", "writing Parquet")
    import pyarrow.parquet as pq
    dofs = set(table.dof_names)
    cols = {"time": np.asarray(table.time_s, float)}
    for k, d in enumerate(table.dof_names):
        cols[d] = np.degrees(table.q_rad[:, k])
    if table.sd_rad is not None:
        for k, d in enumerate(table.dof_names):
            cols[f"{d}_sd"] = np.degrees(table.sd_rad[:, k])
    for name, v in table.extra.items():
        v = np.asarray(v)
        if (name.endswith("_flags") or name.endswith("_status")) and np.all(np.isfinite(v)) and \
                np.all(v == np.round(v)):
            v = v.astype(np.int64)
        cols[name] = v
    fields, arrays = [], []
    for name, v in cols.items():
        arr = pa.array(v)
        u = _unit(name, dofs)
        fields.append(pa.field(name, arr.type, metadata={"unit": u} if u else None))
        arrays.append(arr)
    meta = {"accmocap.format": "angles", "accmocap.version": "1",
            "units": json.dumps({c: _unit(c, dofs) for c in cols if _unit(c, dofs)}),
            "dof_names": json.dumps(list(table.dof_names))}
    if model_name:
        meta["model"] = model_name
    with replacing(path) as tmp:
        pq.write_table(pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=meta)), tmp)
    return Path(path)


def read_angles_parquet(path: str | Path) -> AnglesTable:
    """Read a file written by :func:`write_angles_parquet` (radians in memory).  A file that is not
    such a Parquet file (corrupt, another schema, non-numeric columns) is a
    :class:`~accmocap.errors.RecordingFormatError` naming what is wrong."""
    from .._optional import require
    require("pyarrow", "pyarrow", "parquet", "reading Parquet")
    import pyarrow.parquet as pq
    p = Path(path)
    if not p.is_file():
        raise InputFileError(f"angles file '{p}' does not exist")
    try:
        t = pq.read_table(p)
        names = list(t.column_names)      # may fail to decode (a corrupt file's names are bytes)
    except OSError as exc:
        raise InputFileError(f"cannot read angles file '{p}': {exc}") from None
    except Exception as exc:   # pyarrow's ArrowInvalid and kin: not a (valid) Parquet file
        raise RecordingFormatError(f"not a readable Parquet file: {str(exc)[:200]}", path=str(p)) from None
    try:
        meta = {k.decode(): v.decode() for k, v in (t.schema.metadata or {}).items()}
    except UnicodeDecodeError:
        meta = {}
    if meta.get("accmocap.format") != "angles":
        raise RecordingFormatError("not an accmocap angles Parquet file (schema metadata 'accmocap.format' is "
                                   f"{meta.get('accmocap.format')!r}, expected 'angles')", path=str(p))
    try:
        dofs = json.loads(meta.get("dof_names", "null"))
    except ValueError:
        dofs = None
    if not isinstance(dofs, list) or not all(isinstance(d, str) for d in dofs):
        raise RecordingFormatError("schema metadata 'dof_names' must be a JSON list of column names", path=str(p))
    missing = [c for c in ["time", *dofs] if c not in names]
    if missing:
        raise RecordingFormatError(f"has no column(s) {', '.join(missing)}", path=str(p))
    data = {}
    if len(set(names)) != len(names):
        raise RecordingFormatError("has two columns of the same name", path=str(p))
    for c in names:
        try:
            v = np.asarray(t.column(c).to_numpy(), dtype=float)
        except (TypeError, ValueError, Exception):
            raise RecordingFormatError("is not a numeric column", path=str(p), column=c) from None
        data[c] = v
    q = np.radians(np.column_stack([data[d] for d in dofs])) if dofs else np.empty((t.num_rows, 0))
    sd = None
    if dofs and all(f"{d}_sd" in data for d in dofs):
        sd = np.radians(np.column_stack([data[f"{d}_sd"] for d in dofs]))
    used = {"time", *dofs, *(f"{d}_sd" for d in dofs if sd is not None)}
    extra = {c: v for c, v in data.items() if c not in used}
    return AnglesTable(data["time"], q, dofs, sd, extra)
