"""OpenSim motion files (``.mot``, also ``.sto`` tables of coordinates): reader.

Layout: a header of free lines and ``key=value`` lines up to a line ``endheader``; then one line
of tab- (or space-) separated column names, the first ``time`` (seconds); then one row of numbers
per frame.  Header keys used: ``nRows``/``datarows`` and ``nColumns``/``datacolumns`` (checked
against the data when present) and ``inDegrees=yes|no``.

Angles: OpenSim writes rotational coordinates in degrees or radians and says which with
``inDegrees``.  Files without that key (the OpenSense examples in
``../shared/data/opensim_opensense/mot/`` have none) are decided from the data: a rotational
column (any name not ending in ``_tx``, ``_ty``, ``_tz``) whose magnitude exceeds 2 pi cannot be
radians of a joint angle, so the file is in degrees; if every rotational value lies within
+-2 pi the file is read as radians, with a warning that says how to override
(``read_mot(path, in_degrees=True)``).  ``MotTable.in_degrees_source`` records which rule
decided.  Translations (``*_tx``, ``*_ty``, ``*_tz``) are metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import AccmocapWarning, warn
from .bvh import MotionFileError, _isfloat   # the two motion-file readers share their error and token test
from .files import read_text_file

__all__ = ["MotTable", "read_mot", "parse_mot", "is_translation"]


def is_translation(column: str) -> bool:
    """OpenSim names translational coordinates ``*_tx``, ``*_ty``, ``*_tz`` (metres)."""
    return column.endswith(("_tx", "_ty", "_tz"))


@dataclass
class MotTable:
    """A parsed .mot file.

    time_s (N,); columns: names after ``time``; values (N, C) as written in the file;
    in_degrees: whether rotational columns are degrees; in_degrees_source: "header", "detected"
    or "argument"; header: the ``key=value`` pairs (and ``name``, the first line, where it is not one).
    """

    time_s: np.ndarray
    columns: list[str]
    values: np.ndarray
    in_degrees: bool
    in_degrees_source: str
    header: dict
    source: str = "<memory>"

    def __len__(self):
        return len(self.time_s)

    def has(self, name: str) -> bool:
        return name in self.columns

    def column(self, name: str) -> np.ndarray:
        """One column in SI: radians for rotational coordinates, metres for translations."""
        if name not in self.columns:
            raise MotionFileError(f"no column '{name}' (columns: {', '.join(self.columns)})", path=self.source)
        if self.columns.count(name) > 1:
            raise MotionFileError(f"column '{name}' appears {self.columns.count(name)} times; read it from "
                                  "MotTable.values by position", path=self.source)
        v = self.values[:, self.columns.index(name)].astype(float)
        if self.in_degrees and not is_translation(name):
            v = np.radians(v)
        return v


def read_mot(path: str | Path, in_degrees: bool | None = None) -> MotTable:
    """Read an OpenSim .mot file; ``in_degrees`` overrides the header and the detection."""
    return parse_mot(read_text_file(path, ".mot file"), source=str(path), in_degrees=in_degrees)


def parse_mot(text: str, source: str = "<string>", in_degrees: bool | None = None) -> MotTable:
    lines = text.splitlines()
    header: dict[str, str] = {}
    if lines and "=" not in lines[0] and lines[0].strip().lower() != "endheader":
        header["name"] = lines[0].strip()         # OpenSim's first header line: the table's name
    end = None
    for i, line in enumerate(lines):
        s = line.strip()
        if s.lower() == "endheader":
            end = i
            break
        if "=" in s:
            k, _, v = s.partition("=")
            header[k.strip()] = v.strip()
    if end is None:
        raise MotionFileError("no 'endheader' line: an OpenSim .mot file has a header ending in 'endheader'",
                              path=source, line=len(lines))
    k = end + 1
    while k < len(lines) and not lines[k].strip():
        k += 1
    if k >= len(lines):
        raise MotionFileError("no column-name line after 'endheader'", path=source, line=k)
    names = lines[k].split("\t") if "\t" in lines[k] else lines[k].split()
    names = [n.strip() for n in names if n.strip()]
    if not names or names[0].lower() != "time":
        raise MotionFileError(f"the first column must be 'time', got '{names[0] if names else ''}'",
                              path=source, line=k + 1)
    # OpenSim repeats names (e.g. ground_force_vx for two force plates): kept; column() reads the first
    ncol = len(names)
    for key in ("nColumns", "datacolumns"):
        if key in header and header[key].isdigit() and int(header[key]) != ncol:
            raise MotionFileError(f"header says {key}={header[key]} but the column line names {ncol} columns",
                                  path=source, line=k + 1)
    rows = []
    for i in range(k + 1, len(lines)):
        s = lines[i].split()
        if not s:
            continue
        if len(s) != ncol:
            raise MotionFileError(f"row has {len(s)} values, expected {ncol} (one per column name)",
                                  path=source, line=i + 1)
        try:
            rows.append([float(x) for x in s])
        except ValueError:
            bad = next(j for j, x in enumerate(s) if not _isfloat(x))
            raise MotionFileError(f"column '{names[bad]}': '{s[bad]}' is not a number", path=source,
                                  line=i + 1) from None
    if not rows:
        raise MotionFileError("no data rows after the column names", path=source, line=k + 1)
    for key in ("nRows", "datarows"):
        if key in header and header[key].isdigit() and int(header[key]) != len(rows):
            raise MotionFileError(f"header says {key}={header[key]} but the file has {len(rows)} rows",
                                  path=source, line=len(lines))
    data = np.array(rows)
    t = data[:, 0]
    if np.any(np.diff(t) <= 0):
        r = int(np.nonzero(np.diff(t) <= 0)[0][0]) + 1
        raise MotionFileError(f"time must increase strictly (row {r + 1} of the data: {t[r]} after {t[r - 1]})",
                              path=source)
    cols = names[1:]
    values = data[:, 1:]
    if in_degrees is not None:
        deg, src = bool(in_degrees), "argument"
    elif "inDegrees" in header:
        v = header["inDegrees"].lower()
        if v not in ("yes", "no", "true", "false"):
            raise MotionFileError(f"inDegrees='{header['inDegrees']}': expected yes or no", path=source)
        deg, src = v in ("yes", "true"), "header"
    else:
        rot = [j for j, c in enumerate(cols) if not is_translation(c)]
        biggest = float(np.max(np.abs(values[:, rot]))) if rot else 0.0
        deg, src = biggest > 2 * np.pi, "detected"
        if not deg and rot:
            warn(f"{source}: no inDegrees in the header and every rotational value lies within +-2 pi "
                 f"(largest {biggest:.3g}): read as radians; pass in_degrees=True if the file is in degrees",
                 AccmocapWarning)
    return MotTable(t, cols, values, deg, src, header, source)

