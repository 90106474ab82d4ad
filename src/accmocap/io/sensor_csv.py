"""Reading other people's calibration recordings: any CSV, columns chosen by name, any units.

Real sessions come as m/s^2 or raw ADC counts, with their own column names (e.g. imucal's
``acc_x, acc_y, acc_z``) and often no time column (a stated rate instead).  Everything is
converted to g at this boundary: ``m/s2`` divides by g0 = 9.80665 m/s^2; ``counts`` divides by the
stated counts per g (a first guess: the calibration then fits the true scale).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputFileError, RecordingFormatError
from ..io.tables import Recording
from ..kinematics.forward import G0_MPS2

__all__ = ["read_sensor_csv", "UNITS"]


class _CsvColumns:
    """A CSV file with a header row, read with the standard library (no pyarrow needed): the column
    names and, per column, its values as numbers (an empty cell is NaN; other text is an error
    naming the line and column)."""

    def __init__(self, p: Path):
        import csv

        from ..io.tables import parse_number
        self._parse = parse_number
        self.path = p
        try:
            with open(p, newline="", encoding="utf-8-sig") as fh:
                rows = list(csv.reader(fh))
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise RecordingFormatError(f"cannot read as CSV text: {exc}", path=str(p)) from None
        while rows and not any(c.strip() for c in rows[-1]):
            rows.pop()
        if not rows:
            raise RecordingFormatError("is empty; expected a header row and data rows", path=str(p))
        self.column_names = [h.strip() for h in rows[0]]
        self._rows = rows[1:]
        self.num_rows = len(self._rows)
        for i, r in enumerate(self._rows):
            if len(r) != len(self.column_names):
                raise RecordingFormatError(f"has {len(r)} values, the header has {len(self.column_names)}",
                                           path=str(p), row=i + 2)

    def numeric(self, c: str) -> np.ndarray:
        k = self.column_names.index(c)
        out = np.empty(self.num_rows)
        for i, r in enumerate(self._rows):
            cell = r[k].strip()
            if not cell:
                out[i] = np.nan
                continue
            v = self._parse(cell)
            if v is None:
                raise RecordingFormatError(f"'{cell[:20]}' is not a number", path=str(self.path),
                                           row=i + 2, column=c)
            out[i] = v
        return out


UNITS = ("g", "m/s2", "counts")


def read_sensor_csv(path: str | Path, *, columns: list[str] | None = None, time_column: str | None = None,
                    rate_hz: float | None = None, units: str = "g", counts_per_g: float | None = None,
                    unit_names: list[str] | None = None) -> Recording:
    """A :class:`Recording` (readings in g) from a CSV file with a header row.

    Parameters
    ----------
    columns : 3 x K column names (x, y, z of each unit in turn).  Default: every ``<name>_x, <name>_y,
        <name>_z`` triple in the header.
    time_column : column with time in seconds (default ``time`` if present); else ``rate_hz`` is required.
    units : ``g``, ``m/s2`` or ``counts`` (then ``counts_per_g`` is required).
    unit_names : names of the K units (default: the column prefixes, e.g. ``acc`` for ``acc_x``).
    """
    p = Path(path)
    if not p.exists():
        raise InputFileError(f"recording '{p}' does not exist")
    if units not in UNITS:
        raise RecordingFormatError(f"unknown units '{units}'; use one of {', '.join(UNITS)}", path=str(p))
    if units == "counts" and not counts_per_g:
        raise RecordingFormatError("readings in counts need their scale: give counts_per_g (counts for 1 g, "
                                   "e.g. 2048 for a 16-bit +-16 g sensor)", path=str(p), option="counts_per_g")
    table = _CsvColumns(p)
    header = table.column_names
    if columns is None:
        columns = []
        for h in header:
            if h.endswith("_x") and f"{h[:-2]}_y" in header and f"{h[:-2]}_z" in header:
                columns += [h, f"{h[:-2]}_y", f"{h[:-2]}_z"]
        if not columns:
            raise RecordingFormatError("no '<name>_x, <name>_y, <name>_z' columns found; name the reading columns "
                                       f"with columns (header: {', '.join(header)})", path=str(p), row=1,
                                       option="columns")
    if len(columns) % 3:
        raise RecordingFormatError(f"columns gives {len(columns)} names; give x, y, z for each unit "
                                   "(a multiple of 3)", path=str(p), option="columns")
    for c in columns:
        if c not in header:
            raise RecordingFormatError(f"no such column; the header has {', '.join(header)}", path=str(p),
                                       row=1, column=c)

    def numeric(c):
        a = table.numeric(c)
        bad = np.flatnonzero(~np.isfinite(a))
        if len(bad):
            raise RecordingFormatError("is empty or not a finite number; fill or remove the sample", path=str(p),
                                       row=int(bad[0]) + 2, column=c)
        return a

    f = np.column_stack([numeric(c) for c in columns]).reshape(table.num_rows, -1, 3)
    if time_column is None and "time" in header:
        time_column = "time"
    if time_column is not None:
        if time_column not in header:
            raise RecordingFormatError(f"no such time column; the header has {', '.join(header)}", path=str(p),
                                       row=1, column=time_column)
        t = numeric(time_column)
        bad = np.flatnonzero(np.diff(t) <= 0)
        if len(bad):
            raise RecordingFormatError(f"time {t[bad[0] + 1]!r} does not increase; time must increase strictly",
                                       path=str(p), row=int(bad[0]) + 3, column=time_column)
    elif rate_hz:
        t = np.arange(table.num_rows) / float(rate_hz)
    else:
        raise RecordingFormatError("has no 'time' column: give time_column (its name; seconds) or rate_hz",
                                   path=str(p), option="time_column")
    if units == "m/s2":
        f = f / G0_MPS2
    elif units == "counts":
        f = f / float(counts_per_g)
    if unit_names is None:
        unit_names = [columns[3 * k].rsplit("_", 1)[0] for k in range(f.shape[1])]
    return Recording(t, f, list(unit_names))
