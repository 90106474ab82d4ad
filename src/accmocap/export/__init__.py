"""Exports of captured angles to the formats other tools read: BVH, OpenSim .mot/.sto, CSV, Parquet.

``export_angles(table, model, fmt, path)`` writes one; ``read_angles(path, model)`` reads an angles
CSV or Parquet file.  Formats are described in ``docs/formats.md`` and ``docs/exports.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import OutputFileError, RecordingFormatError
from ..io.tables import AnglesTable, read_angles_csv, write_angles_csv
from ..model.body import BodyModel
from ..io.bvh_writer import bvh_end_site_m, write_bvh
from ..io.opensense import read_opensense, write_opensense
from ..io.opensim import read_opensim, read_opensim_angles, write_opensim
from ..io.osim_names import OsimNames, read_osim_names
from ..io.parquet import read_angles_parquet, write_angles_parquet

__all__ = ["FORMATS", "export_angles", "read_angles", "write_bvh", "bvh_end_site_m", "write_opensim",
           "read_opensim", "read_opensim_angles", "write_angles_parquet", "read_angles_parquet",
           "format_from_suffix", "write_opensense", "read_opensense", "OsimNames", "read_osim_names"]

FORMATS = {
    "bvh": "Biovision hierarchy: skeleton from the model, joint rotations in degrees (Blender, MotionBuilder, ...)",
    "mot": "OpenSim motion file: time and joint angles, degrees, tab-separated",
    "sto": "OpenSim storage file: as .mot, plus standard deviations when present",
    "opensense": "OpenSense orientations .sto: each segment's orientation in ground as quaternions w,x,y,z",
    "csv": "accmocap angles CSV (degrees), as `capture` writes it",
    "parquet": "the angles CSV's columns as Parquet, units in the schema metadata (long recordings)",
}


def format_from_suffix(path: str | Path) -> str | None:
    """The format a file name implies (``opensense`` is never implied: it also ends in ``.sto``)."""
    s = Path(path).suffix.lower().lstrip(".")
    return s if s in FORMATS and s != "opensense" else None


def read_angles(path: str | Path, model: BodyModel) -> AnglesTable:
    """An angles table from a CSV or Parquet file (by suffix), checked against the model's DOFs.

    NaN angles (a DOF capture cannot observe, a sample without data) are kept: every writer says
    what it does with them (BVH: 0, OpenSim: NaN, OpenSense: the heading rule), with a warning.  A NaN
    or infinite time, a time that does not increase, or an infinite angle is a
    :class:`RecordingFormatError` naming the row and column."""
    if Path(path).suffix.lower() == ".parquet":
        table = read_angles_parquet(path)
        if list(table.dof_names) != list(model.dof_names):
            raise RecordingFormatError(f"has DOFs {', '.join(table.dof_names)}; model '{model.name}' has "
                                       f"{', '.join(model.dof_names)}", path=str(path))
        check_angles(table, str(path), first_row=1)
        return table
    table = read_angles_csv(path, model, allow_nan=True)
    check_angles(table, str(path), first_row=2)
    return table


def check_angles(table: AnglesTable, source: str = "angles", first_row: int = 0) -> None:
    """Raise :class:`RecordingFormatError` unless every time is finite and increasing and no angle or sd
    is infinite (NaN angles are allowed).  ``first_row``: the file row of the first sample (CSV: 2)."""
    t = np.asarray(table.time_s, float)
    bad = np.flatnonzero(~np.isfinite(t))
    if len(bad):
        raise RecordingFormatError(f"time is {float(t[bad[0]])!r}; every time must be a finite number of seconds",
                                   path=source, row=int(bad[0]) + first_row, column="time")
    dec = np.flatnonzero(np.diff(t) <= 0)
    if len(dec):
        raise RecordingFormatError(f"time {t[dec[0] + 1]!r} does not increase; time must increase strictly",
                                   path=source, row=int(dec[0]) + 1 + first_row, column="time")
    for what, arr, names in (("angle", table.q_rad, table.dof_names),
                             ("sd", table.sd_rad, [f"{n}_sd" for n in table.dof_names])):
        if arr is None:
            continue
        r, c = np.nonzero(np.isinf(np.asarray(arr, float)))
        if len(r):
            raise RecordingFormatError(f"{what} is infinite; angles must be finite numbers (or NaN where unknown)",
                                       path=source, row=int(r[0]) + first_row, column=names[int(c[0])])


def export_angles(table: AnglesTable, model: BodyModel, fmt: str, path: str | Path, *, force: bool = True,
                  **options) -> Path:
    """Write ``table`` in format ``fmt`` (a key of :data:`FORMATS`); options go to the writer
    (``bvh``: ``length_scale``, ``pad``; ``mot``, ``sto``, ``opensense``: ``names``, an
    :class:`OsimNames` mapping to an OpenSim model's coordinate and body names).  ``force=False``:
    refuse to replace an existing file (:class:`~accmocap.errors.OutputFileError`)."""
    fmt = fmt.lower()
    check_angles(table, "angles to export")
    if not force and Path(path).exists():
        raise OutputFileError(f"'{path}' already exists; pass force=True to replace it, or choose another path",
                              option="force")
    if fmt == "bvh":
        return write_bvh(path, table, model, **options)
    if fmt in ("mot", "sto"):
        return write_opensim(path, table, kind=fmt, **options)
    if fmt == "opensense":
        return write_opensense(path, table, model, **options)
    if fmt == "csv":
        write_angles_csv(path, table)
        return Path(path)
    if fmt == "parquet":
        return write_angles_parquet(path, table, model_name=model.name)
    raise RecordingFormatError(f"unknown export format '{fmt}'; use one of {', '.join(FORMATS)}")
