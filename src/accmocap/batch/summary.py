"""The batch summary table: one row per recording, written as CSV and Parquet (``docs/formats.md``)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from ..io.files import replacing

__all__ = ["SUMMARY_COLUMNS", "summary_columns", "flatten_rows", "write_summary", "read_summary_parquet",
           "SUMMARY_UNITS"]

SUMMARY_COLUMNS = ["name", "status", "reused", "recording", "model", "method", "calibration", "truth",
                   "frames_in", "frames_out", "frames_dropped", "duration_s", "rate_hz"]
"""Fixed leading columns; then ``flags_<kind>``, ``drops_<reason>``, ``time_s``, ``cpu_s``, ``rmse_deg_<dof>``,
``warnings``, ``error_type``, ``error`` and the manifest's extra columns."""

SUMMARY_UNITS = {"frames_in": "frames", "frames_out": "frames", "frames_dropped": "frames", "duration_s": "s",
                 "rate_hz": "Hz", "time_s": "s", "cpu_s": "s"}

_INT = {"frames_in", "frames_out", "frames_dropped"}


def _layout(rows: list[dict]) -> tuple[list[str], dict[str, str]]:
    def union(key):
        out = []
        for r in rows:
            for k in r.get(key, {}) or {}:
                if k not in out:
                    out.append(k)
        return out
    cols = list(SUMMARY_COLUMNS)
    cols += [f"flags_{k}" for k in union("flags")]
    cols += [f"drops_{k}" for k in union("drops")]
    cols += ["time_s", "cpu_s"] + [f"rmse_deg_{d}" for d in union("rmse_deg")]
    cols += ["warnings", "error_type", "error"]
    taken = set(cols)
    meta = {m: (m if m not in taken else f"manifest_{m}") for m in union("meta")}
    return cols + list(meta.values()), meta


def summary_columns(rows: list[dict]) -> list[str]:
    """Column names for ``rows`` (union of flag kinds, drop reasons, DOFs and metadata, first seen first;
    a manifest column whose name is taken becomes ``manifest_<name>``)."""
    return _layout(rows)[0]


def flatten_rows(rows: list[dict]) -> tuple[list[str], list[dict]]:
    """``(columns, flat rows)``: nested counts become columns; missing numbers are NaN (None for text)."""
    cols, meta = _layout(rows)
    flat = []
    for r in rows:
        f = {c: r.get(c) for c in SUMMARY_COLUMNS + ["time_s", "cpu_s", "warnings", "error_type", "error"]}
        for k, v in (r.get("flags") or {}).items():
            f[f"flags_{k}"] = v
        for k, v in (r.get("drops") or {}).items():
            f[f"drops_{k}"] = v
        for k, v in (r.get("rmse_deg") or {}).items():
            f[f"rmse_deg_{k}"] = float("nan") if v is None else v
        for k, v in (r.get("meta") or {}).items():
            f[meta[k]] = v
        flat.append({c: f.get(c) for c in cols})
    return cols, flat


def _kind(col: str) -> str:
    if col == "reused":
        return "bool"
    if col in _INT or col.startswith("flags_") or col.startswith("drops_"):
        return "int"
    if col in ("duration_s", "rate_hz", "time_s", "cpu_s") or col.startswith("rmse_deg_"):
        return "float"
    return "str"


def _unit(col: str) -> str:
    if col.startswith("rmse_deg_"):
        return "deg"
    if col.startswith("flags_") or col.startswith("drops_"):
        return "samples"
    return SUMMARY_UNITS.get(col, "")


def write_summary(rows: list[dict], out_dir: str | Path, stem: str = "batch_summary") -> dict[str, Path]:
    """Write ``OUT/<stem>.csv`` and ``OUT/<stem>.parquet`` (temporary names, then renamed)."""
    from .._optional import require
    pa = require("pyarrow", "pyarrow", "parquet", "the batch summary's Parquet file")
    import pyarrow.parquet as pq
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cols, flat = flatten_rows(rows)
    paths = {"csv": out / f"{stem}.csv", "parquet": out / f"{stem}.parquet"}

    def cell(c, v):
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return ""
        if _kind(c) == "float":
            return format(float(v), ".9g")
        return str(v).lower() if isinstance(v, bool) else str(v)

    with replacing(paths["csv"]) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in flat:
            w.writerow([cell(c, r[c]) for c in cols])

    fields, arrays = [], []
    for c in cols:
        vals = [r[c] for r in flat]
        k = _kind(c)
        if k == "int":
            typ, vals = pa.int64(), [None if v is None else int(v) for v in vals]
        elif k == "float":
            typ, vals = pa.float64(), [float("nan") if v is None else float(v) for v in vals]
        elif k == "bool":
            typ, vals = pa.bool_(), [None if v is None else bool(v) for v in vals]
        else:
            typ, vals = pa.string(), [None if v is None else str(v) for v in vals]
        meta = {"unit": _unit(c)} if _unit(c) else None
        fields.append(pa.field(c, typ, metadata=meta))
        arrays.append(pa.array(vals, type=typ))
    schema = pa.schema(fields, metadata={"accmocap.format": "batch-summary", "accmocap.version": "1",
                                         "units": json.dumps({c: _unit(c) for c in cols if _unit(c)})})
    with replacing(paths["parquet"]) as tmp:
        pq.write_table(pa.Table.from_arrays(arrays, schema=schema), tmp)
    return paths


def read_summary_parquet(path: str | Path) -> list[dict]:
    """The rows of a batch summary Parquet file, as dicts."""
    import pyarrow.parquet as pq
    return pq.read_table(path).to_pylist()
