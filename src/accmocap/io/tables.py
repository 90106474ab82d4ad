"""Recordings and angle tables in memory, and their CSV files (``docs/formats.md``).

In memory: time in seconds, specific force in g, angles in radians.  In files: time in seconds,
specific force in g, angles in degrees.  Every reading error names the file, the line (the header
is line 1) and the column, and says how to fix it.
"""

from __future__ import annotations

import csv
import re
import io as _io
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._optional import require
from ..errors import RecordingFormatError
from ..model.body import BodyModel
from .files import make_output_dir, output_error, read_text_file, replacing, write_text_table

__all__ = ["Recording", "AnglesTable", "read_recording_csv", "write_recording_csv", "recording_columns",
           "split_gyro_columns", "GYRO_AXES",
           "read_angles_csv", "write_angles_csv", "AnglesCsvWriter", "AnglesBuffer", "read_numeric_csv",
           "parse_number"]

_NUMBER = re.compile(r"[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|nan|inf|infinity)",
                     re.IGNORECASE | re.ASCII)


def parse_number(text: str) -> float | None:
    """A plain ASCII decimal number (``1``, ``-2.5e-3``, ``nan``, ``inf``) or None.  Python's ``float``
    also takes ``1_5`` (15) and fullwidth or other Unicode digits; in a data file those are typing or
    encoding errors, so they are refused here."""
    s = text.strip()
    if _NUMBER.fullmatch(s) is None:
        return None
    return float(s)


GYRO_AXES = ("gx", "gy", "gz")
"""Suffixes of a unit's gyroscope columns: ``<unit>_gx, <unit>_gy, <unit>_gz`` (rad/s, unit frame)."""


@dataclass
class Recording:
    """Readings of K units over N samples.

    time_s : (N,) seconds, strictly increasing.
    f_g : (N, K, 3) specific force in g, each unit in its own frame; NaN marks a missing value
        (only files written by a live source may contain it; CSV files must not).
    unit_names : K names, in model order.
    omega_radps : optional (N, K, 3) angular velocity in rad/s, each unit in its own frame (the
        gyroscope reading); ``None`` when no unit has a gyroscope.  Rows of units without one are NaN.
    has_gyro : optional (K,) bool, which units carry a gyroscope.  Default: none when
        ``omega_radps`` is None, else every unit whose ``omega_radps`` is not all NaN.
    """

    time_s: np.ndarray
    f_g: np.ndarray
    unit_names: list[str]
    omega_radps: np.ndarray | None = None
    has_gyro: np.ndarray | None = None

    def __post_init__(self):
        self.time_s = np.asarray(self.time_s, float)
        self.f_g = np.asarray(self.f_g, float)
        if self.f_g.ndim != 3 or self.f_g.shape[0] != len(self.time_s) or self.f_g.shape[2] != 3 \
                or self.f_g.shape[1] != len(self.unit_names):
            raise RecordingFormatError(
                f"recording arrays disagree: time {self.time_s.shape}, f_g {self.f_g.shape}, "
                f"{len(self.unit_names)} unit names; expected f_g of shape (N, K, 3)")
        k = len(self.unit_names)
        if self.omega_radps is None:
            if self.has_gyro is not None and np.any(self.has_gyro):
                raise RecordingFormatError("recording: has_gyro marks units with a gyroscope but omega_radps "
                                           "is None; give the (N, K, 3) angular velocities")
            self.has_gyro = np.zeros(k, bool)
            return
        self.omega_radps = np.array(self.omega_radps, float)
        if self.omega_radps.shape != self.f_g.shape:
            raise RecordingFormatError(
                f"recording arrays disagree: f_g {self.f_g.shape}, omega_radps {self.omega_radps.shape}; "
                "expected omega_radps of the same shape (N, K, 3), NaN for units without a gyroscope")
        if self.has_gyro is None:
            self.has_gyro = ~np.isnan(self.omega_radps).all(axis=(0, 2)) if len(self.time_s) \
                else np.ones(k, bool)
        self.has_gyro = np.asarray(self.has_gyro, bool).reshape(-1)
        if self.has_gyro.shape != (k,):
            raise RecordingFormatError(f"recording: has_gyro has {self.has_gyro.size} entries for {k} units")
        self.omega_radps[:, ~self.has_gyro] = np.nan
        if not self.has_gyro.any():
            self.omega_radps = None

    def __len__(self):
        return len(self.time_s)

    @property
    def rate_hz(self) -> float:
        return float(1.0 / np.median(np.diff(self.time_s))) if len(self.time_s) > 1 else float("nan")

    @property
    def gyro_units(self) -> list[str]:
        """Names of the units that carry a gyroscope (model order)."""
        return [n for n, h in zip(self.unit_names, self.has_gyro) if h]

    def slice(self, start: int, stop: int) -> "Recording":
        om = None if self.omega_radps is None else self.omega_radps[start:stop]
        return Recording(self.time_s[start:stop], self.f_g[start:stop], list(self.unit_names), om,
                         self.has_gyro.copy())

    def check_against(self, model: BodyModel, source: str = "recording") -> None:
        """Raise if the units do not match the model's (names and order)."""
        if list(self.unit_names) != model.unit_names:
            raise RecordingFormatError(
                f"{source}: units {', '.join(self.unit_names)} do not match model '{model.name}' "
                f"units {', '.join(model.unit_names)}")


def recording_columns(unit_names: list[str], has_gyro=None) -> list[str]:
    """The recording CSV header: ``time``, then per unit ``<u>_x,_y,_z`` and, for a unit with a
    gyroscope, ``<u>_gx,_gy,_gz`` right after them."""
    has = np.zeros(len(unit_names), bool) if has_gyro is None else np.asarray(has_gyro, bool)
    cols = ["time"]
    for u, h in zip(unit_names, has):
        cols += [f"{u}_{a}" for a in "xyz"]
        if h:
            cols += [f"{u}_{a}" for a in GYRO_AXES]
    return cols


def split_gyro_columns(header: list[str], unit_names: list[str], *, path: str | None = None,
                       what: str = "recording"):
    """Find the gyroscope columns of ``header`` (0-based positions, time at 0).

    Returns ``(rest, gyro)``: ``rest`` the positions of every other column, in order; ``gyro`` a dict
    unit index -> the 3 positions of its ``_gx, _gy, _gz`` columns.  A unit's three gyroscope
    columns must all be present, in the order gx, gy, gz and next to each other.
    """
    names = {f"{u}_{a}": (k, i) for k, u in enumerate(unit_names) for i, a in enumerate(GYRO_AXES)}
    found: dict[int, dict[int, int]] = {}
    rest = []
    for pos, h in enumerate(header):
        if h in names:
            k, i = names[h]
            if i in found.setdefault(k, {}):
                raise RecordingFormatError(f"column {pos + 1} '{h}' appears twice; each gyroscope column once",
                                           path=path, row=1, column=h)
            found[k][i] = pos
        else:
            rest.append(pos)
    gyro = {}
    for k, axes in sorted(found.items()):
        u = unit_names[k]
        missing = [f"{u}_{GYRO_AXES[i]}" for i in range(3) if i not in axes]
        if missing:
            raise RecordingFormatError(
                f"{what} has gyroscope column(s) of unit '{u}' but not {', '.join(missing)}; a unit's gyroscope "
                f"needs all three columns {u}_gx,{u}_gy,{u}_gz (or none)", path=path, row=1)
        p = [axes[0], axes[1], axes[2]]
        if p != list(range(p[0], p[0] + 3)):
            raise RecordingFormatError(
                f"gyroscope columns of unit '{u}' are at columns {p[0] + 1}, {p[1] + 1}, {p[2] + 1}; write them "
                f"next to each other in the order {u}_gx,{u}_gy,{u}_gz", path=path, row=1, column=f"{u}_gx")
        gyro[k] = p
    return rest, gyro


@dataclass
class AnglesTable:
    """Joint angles over time.

    time_s : (N,); q_rad : (N, D) radians, columns ``dof_names`` (``<joint>_<k>``);
    sd_rad : optional (N, D) standard deviations, radians;
    extra : other columns (flags and diagnostics), name -> (N,) array, written as they are.
    """

    time_s: np.ndarray
    q_rad: np.ndarray
    dof_names: list[str]
    sd_rad: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self):
        return len(self.time_s)

    def column_names(self) -> list[str]:
        cols = ["time"] + list(self.dof_names)
        if self.sd_rad is not None:
            cols += [f"{n}_sd" for n in self.dof_names]
        return cols + list(self.extra)

    def to_pandas(self, *, sd: bool = True, extra: bool = True):
        """A ``pandas.DataFrame`` in degrees, indexed by time (``time_s``, seconds).

        Columns: one per DOF (degrees), ``<dof>_sd`` (degrees) when the table has sd and ``sd``,
        then the extra columns when ``extra``: flags and status as integer bit fields, a free
        root's translation (``<joint>_tx`` ...) in metres, others as they are.  ``df.attrs["units"]``
        names each column's unit.  Needs pandas (``pip install 'accmocap[notebook]'``).
        """
        pd = require("pandas", "pandas", "notebook", "AnglesTable.to_pandas")
        cols: dict[str, np.ndarray] = {d: np.degrees(self.q_rad[:, k]) for k, d in enumerate(self.dof_names)}
        units = {d: "deg" for d in self.dof_names}
        if sd and self.sd_rad is not None:
            for k, d in enumerate(self.dof_names):
                cols[f"{d}_sd"] = np.degrees(self.sd_rad[:, k])
                units[f"{d}_sd"] = "deg"
        if extra:
            for name, v in self.extra.items():
                v = np.asarray(v)
                if name.endswith(("_flags", "_status")):
                    units[name] = "bit field"
                    if v.dtype.kind == "f" and np.all(np.isfinite(v)) and np.all(v == np.round(v)):
                        v = v.astype(np.int64)      # read back from a CSV as floats
                elif name[-3:] in ("_tx", "_ty", "_tz") or name[-6:] in ("_tx_sd", "_ty_sd", "_tz_sd"):
                    units[name] = "m"               # a free root's translation (world frame) and its sd
                else:
                    units[name] = ""
                cols[name] = v
        df = pd.DataFrame(cols, index=pd.Index(np.asarray(self.time_s, float), name="time_s"))
        df.attrs["units"] = {"time_s": "s"} | units
        return df

    def plot(self, truth: "AnglesTable | None" = None, *, label: str = "estimate", dofs: list[str] | None = None,
             title: str = "", band_sd: float = 1.96):
        """Draw the angles (degrees) with their +-``band_sd`` sd bands, and ``truth`` if given; one
        panel per DOF, the demo's figure style.  Returns the matplotlib ``Figure`` (the active
        backend draws it: inline in a notebook)."""
        from .figures import angles_figure
        return angles_figure({label: self}, truth, title=title, dofs=dofs, band_sd=band_sd)


# ---------------------------------------------------------------------------- numeric CSV core
def read_numeric_csv(path: str | Path, expected: list[str] | None = None, *, what: str = "file",
                     allow_nan: bool = False, allow_extra: bool = False):
    """Read a header + numeric CSV; return ``(header, data (N, C))``.

    ``expected`` (optional): the exact column names in order (or, with ``allow_extra``, a prefix
    of the header), or a function ``check(header, path)`` that raises on a wrong header.  Errors
    name the line and column of the first bad cell.
    """
    p = Path(path)
    text = read_text_file(p, what, encoding="utf-8-sig")   # a spreadsheet's byte-order mark is not part of "time"
    first_line, _, body = text.partition("\n")
    if not first_line.strip():
        raise RecordingFormatError(f"{what} is empty; expected a header row and data rows", path=str(p))
    header = [c.strip() for c in next(csv.reader([first_line]))]
    if callable(expected):
        expected(header, str(p))
    elif expected is not None:
        _check_header(header, expected, str(p), what, allow_extra)
    if not body.strip():
        raise RecordingFormatError(f"{what} has a header but no data rows", path=str(p))
    ncol = len(header)
    data = _fast_parse(body, ncol, allow_nan)
    if data is None:  # something is wrong: find the first bad cell, slowly, to say where
        data = _slow_parse(body, header, str(p), allow_nan)
    if header[0] == "time":
        t = data[:, 0]
        nonfinite = np.flatnonzero(~np.isfinite(t))
        if len(nonfinite):
            k = int(nonfinite[0])
            raise RecordingFormatError(f"time is {float(t[k])!r}; every time must be a finite number of seconds",
                                       path=str(p), row=k + 2, column="time")
        bad = np.nonzero(np.diff(t) <= 0)[0]
        if len(bad):
            k = int(bad[0])
            raise RecordingFormatError(
                f"time {float(t[k + 1])!r} does not increase (previous row has {float(t[k])!r}); time must increase "
                "strictly; sort the rows or remove the repeated sample", path=str(p), row=k + 3, column="time")
    return header, data


def _fast_parse(body: str, ncol: int, allow_nan: bool):
    import warnings
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            data = np.loadtxt(_io.StringIO(body), delimiter=",", ndmin=2, dtype=float, comments=None)
    except (ValueError, UserWarning):
        return None
    # loadtxt skips blank lines; then the line numbers of later errors would be wrong: parse slowly
    if data.shape[1] != ncol or (not allow_nan and not np.isfinite(data).all()) \
            or len(data) != len(body.rstrip("\n").split("\n")):
        return None
    return data


def _slow_parse(body: str, header: list[str], p: str, allow_nan: bool, first_line: int = 2):
    rows = list(csv.reader(_io.StringIO(body)))
    while rows and not any(c.strip() for c in rows[-1]):
        rows.pop()
    ncol = len(header)
    data = np.empty((len(rows), ncol))
    for i, row in enumerate(rows):
        line = i + first_line
        if len(row) != ncol:
            raise RecordingFormatError(
                f"has {len(row)} values, the header has {ncol}; every row needs one value per column",
                path=p, row=line)
        for c, cell in enumerate(row):
            s = cell.strip()
            if s == "":
                raise RecordingFormatError("is empty; every cell needs a number", path=p, row=line,
                                           column=header[c])
            v = parse_number(s)
            if v is None:
                raise RecordingFormatError(f"'{s[:40]}' is not a number (plain ASCII digits, e.g. 1.5 or -2e-3)",
                                           path=p, row=line, column=header[c])
            if not np.isfinite(v) and not allow_nan:
                raise RecordingFormatError(f"is '{s}'; values must be finite numbers (remove or fill the "
                                           "sample)", path=p, row=line, column=header[c])
            data[i, c] = v
    return data


def _check_header(header, expected, path, what, allow_extra):
    n = len(expected)
    if (len(header) != n and not allow_extra) or len(header) < n:
        missing = [c for c in expected if c not in header]
        extra = [c for c in header if c not in expected]
        detail = []
        if missing:
            detail.append(f"missing {', '.join(missing)}")
        if extra and not allow_extra:
            detail.append(f"unexpected {', '.join(extra)}")
        raise RecordingFormatError(
            f"{what} has {len(header)} columns, expected {n} ({', '.join(expected)})"
            + (f": {'; '.join(detail)}" if detail else ""), path=path, row=1)
    for k, (got, exp) in enumerate(zip(header, expected)):
        if got != exp:
            raise RecordingFormatError(
                f"column {k + 1} is '{got}'; expected '{exp}' (the model's columns are "
                f"{', '.join(expected)})", path=path, row=1, column=got)


# ---------------------------------------------------------------------------- recordings
def read_recording_csv(path: str | Path, model: BodyModel) -> Recording:
    """Read a recording CSV whose units must match ``model`` (see ``docs/formats.md``).

    Units may carry gyroscope columns ``<unit>_gx, _gy, _gz`` (rad/s); the recording then has
    ``omega_radps`` and ``has_gyro``.  Without them it is accelerometer-only, as before.
    """
    layout = {}
    header, data = read_numeric_csv(path, lambda h, p: layout.update(recording_layout(h, model, p)),
                                    what="recording")
    check_reading_range(data, header, str(path))
    return recording_from_rows(data, layout, model)


MAX_READING = 1e6
"""Largest reading magnitude a recording may hold (g, or rad/s for a gyroscope): no body-worn sensor
measures a million g, and such a value would overflow the methods' arithmetic."""


def check_reading_range(data: np.ndarray, header: list[str], path: str, first_line: int = 2) -> None:
    """Raise :class:`RecordingFormatError` naming the row and column of the first reading (every column
    after ``time``) beyond +-:data:`MAX_READING`."""
    r, c = np.nonzero(np.abs(data[:, 1:]) > MAX_READING)
    if len(r):
        i, k = int(r[0]), int(c[0]) + 1
        raise RecordingFormatError(f"{float(data[i, k])!r} is beyond +-{MAX_READING:g} (g or rad/s); a corrupt "
                                   "value", path=path, row=i + first_line, column=header[k])


def recording_layout(header: list[str], model: BodyModel, p: str) -> dict:
    """Check a recording header against ``model``; return its layout ``{"rest": positions of time and the
    accelerometer columns, "gyro": unit index -> its 3 gyroscope column positions}``."""
    expected = model.recording_columns
    rest, gyro = split_gyro_columns(header, model.unit_names, path=p)
    if not gyro:
        _check_header(header, expected, p, "recording", False)
        return {"rest": rest, "gyro": gyro}
    # the accelerometer columns, with the gyroscope columns taken out, must be the model's;
    # positions in messages are those of the file
    accel = [header[i] for i in rest]
    try:
        _check_header(accel, expected, p, "recording", False)
    except RecordingFormatError:
        for k, (got, exp) in enumerate(zip(accel, expected)):
            if got != exp:
                raise RecordingFormatError(
                    f"column {rest[k] + 1} is '{got}'; expected '{exp}' (the accelerometer columns are the "
                    f"model's {', '.join(expected)}, each unit's gyroscope columns <unit>_gx,_gy,_gz "
                    "may follow its own)", path=p, row=1, column=got) from None
        raise
    return {"rest": rest, "gyro": gyro}


def recording_from_rows(data: np.ndarray, layout: dict, model: BodyModel) -> Recording:
    """The :class:`Recording` of parsed rows ``data`` (N, C) with the ``layout`` of :func:`recording_layout`."""
    k = len(model.units)
    f = data[:, layout["rest"][1:]].reshape(-1, k, 3)
    if not layout["gyro"]:
        return Recording(data[:, 0], f, model.unit_names)
    omega = np.full_like(f, np.nan)
    has = np.zeros(k, bool)
    for u, cols in layout["gyro"].items():
        omega[:, u] = data[:, cols]
        has[u] = True
    return Recording(data[:, 0], f, model.unit_names, omega, has)


def write_recording_csv(path: str | Path, rec: Recording) -> None:
    """Write ``rec`` as a recording CSV; units with a gyroscope get ``<u>_gx,_gy,_gz`` (rad/s)
    after their accelerometer columns.  An accelerometer-only recording is written as before."""
    n = len(rec.time_s)
    if rec.omega_radps is None or not rec.has_gyro.any():
        cols = ["time"] + [f"{u}_{a}" for u in rec.unit_names for a in "xyz"]
        data = np.column_stack([rec.time_s, rec.f_g.reshape(n, -1)])
    else:
        cols = recording_columns(rec.unit_names, rec.has_gyro)
        parts = [rec.time_s[:, None]]
        for k, h in enumerate(rec.has_gyro):
            parts.append(rec.f_g[:, k])
            if h:
                parts.append(rec.omega_radps[:, k])
        data = np.hstack(parts)
    _write(path, cols, data, fmts=["%.6f"] + ["%.9g"] * (data.shape[1] - 1))


# ---------------------------------------------------------------------------- angles
_DIAGNOSTIC = re.compile(r"(_sd|_flags|_status|_t[xyz]|_count)$|^stream_")


def read_angles_csv(path: str | Path, model: BodyModel | None = None, dof_names: list[str] | None = None,
                    *, allow_nan: bool = False, strict: bool = False) -> AnglesTable:
    """Read an angles CSV (time, then ``<joint>_<k>`` in degrees; extra columns kept in ``extra``).

    The DOF columns are matched **by name, in any order** (returned in the model's order); a missing
    DOF is an error naming every missing one (and the columns that look like angles of another model).
    ``strict``: also refuse angle-like columns (``<name>_<k>``) that are not DOFs of the model (a motion
    table must describe this model; capture's diagnostic columns are always allowed).
    ``allow_nan``: accept NaN angles (capture writes NaN for a DOF it cannot observe; a truth or reference
    file may have gaps); by default a NaN angle is an error naming its line and column.
    """
    names = model.dof_names if model is not None else dof_names
    header, data = read_numeric_csv(path, None, what="angles file", allow_nan=True)
    if header[0] != "time":
        raise RecordingFormatError(f"column 1 is '{header[0]}'; expected 'time'", path=str(path), row=1)
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise RecordingFormatError(f"column(s) {', '.join(dup)} appear more than once; each column once",
                                   path=str(path), row=1)
    if names is None:
        names = [h for h in header[1:] if not _DIAGNOSTIC.search(h) and "_" in h]
    else:
        names = list(names)
        angle_like = [h for h in header[1:] if re.search(r"_\d+$", h) and not _DIAGNOSTIC.search(h)]
        missing = [n for n in names if n not in header]
        extra = [h for h in angle_like if h not in names]
        if missing or (strict and extra):
            whose = f" of model '{model.name}'" if model is not None else ""
            parts = ([f"missing DOF column(s){whose}: {', '.join(missing)}"] if missing else []) + \
                    ([f"column(s) not DOFs{whose}: {', '.join(extra)}"] if extra else [])
            raise RecordingFormatError(
                "angles file: " + "; ".join(parts) + f" (the DOFs are {', '.join(names)}, in any order)",
                path=str(path), row=1)
    idx = [header.index(n) for n in names]
    q = np.radians(data[:, idx])
    if not allow_nan and np.isnan(q).any():
        r, c = np.argwhere(np.isnan(q))[0]
        raise RecordingFormatError("is NaN; joint angles must be numbers", path=str(path), row=int(r) + 2,
                                   column=names[c])
    sd = None
    if all(f"{n}_sd" in header for n in names) and names:
        sd = np.radians(data[:, [header.index(f"{n}_sd") for n in names]])
    used = set(idx) | {0} | ({header.index(f"{n}_sd") for n in names} if sd is not None else set())
    extra = {h: data[:, i] for i, h in enumerate(header) if i not in used}
    return AnglesTable(data[:, 0], q, list(names), sd, extra)


def write_angles_csv(path: str | Path, table: AnglesTable) -> None:
    """Write an angles CSV (docs/formats.md): time s, angles and sds in degrees, extra columns as they are.
    The file appears whole or not at all (written to ``<name>.part``, then renamed)."""
    with replacing(path) as tmp:
        writer = AnglesCsvWriter(tmp)
        try:
            writer.write(table)
        finally:
            writer.close()


class AnglesCsvWriter:
    """Writes an angles CSV chunk by chunk (the one writer of the format; :func:`write_angles_csv`
    writes one table with it), flushing after each chunk so that a reader sees whole rows.  The stream
    runner hands it its rows in batches (``StreamRunner(flush_interval_s=...)``), not frame by frame.

    Columns as :meth:`AnglesTable.column_names`: ``time`` (s, ``%.6f``), angles (degrees, ``%.6f``),
    sds (degrees, ``%.6g``), extra columns (``%d`` for int and bool arrays, else ``%.6g``).  Every chunk
    must have the columns of the first one."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        make_output_dir(self.path.parent)
        try:
            self.fh = open(self.path, "w", newline="\n")
        except OSError as exc:
            raise output_error(self.path, exc) from None
        self._row = None
        self._cols = None
        self._key = None
        self.rows = 0

    def write(self, table: AnglesTable) -> None:
        # the full column list is rebuilt and compared only when the layout's key changes
        key = (tuple(table.dof_names), table.sd_rad is not None, tuple(table.extra))
        if self._cols is None:
            self._cols = table.column_names()
            self._key = key
            fmts = ["%.6f"] * (1 + table.q_rad.shape[1])
            if table.sd_rad is not None:
                fmts += ["%.6g"] * table.sd_rad.shape[1]
            self._int = []
            for v in table.extra.values():
                v = np.asarray(v)
                is_int = bool(np.issubdtype(v.dtype, np.integer) or v.dtype == bool)
                self._int.append(is_int)
                fmts.append("%d" if is_int else "%.6g")
            self._row = ",".join(fmts) + "\n"
            self.fh.write(",".join(self._cols) + "\n")
        elif key != self._key:
            if table.column_names() != self._cols:
                raise RecordingFormatError(f"angles columns changed while writing: {', '.join(table.column_names())} "
                                           f"after {', '.join(self._cols)}; every chunk needs the same columns",
                                           path=str(self.path))
            self._key = key
        if len(table):
            self.fh.write(self._format(table))
            self.rows += len(table)
        self.fh.flush()

    def _format(self, table: AnglesTable) -> str:
        """The rows of ``table`` as text: the float columns (time, degrees, float extras) and the integer
        extras each go through one ``tolist`` per run of like columns, then one ``%`` per row."""
        n = len(table)
        # degrees in float64 whatever the table's precision (float32 angles: the same text as a stream's buffer)
        runs: list[list] = [[table.time_s.reshape(n, 1), np.degrees(np.asarray(table.q_rad, np.float64))]]
        if table.sd_rad is not None:
            runs[0].append(np.degrees(np.asarray(table.sd_rad, np.float64)))
        kinds = [False]
        for v, is_int in zip(table.extra.values(), self._int):
            v = np.asarray(v).reshape(n, 1)
            if is_int != kinds[-1]:
                runs.append([])
                kinds.append(is_int)
            runs[-1].append(v)
        lists = [np.hstack(r).tolist() if len(r) > 1 else r[0].tolist() for r in runs]
        fmt = self._row
        if len(lists) == 1:
            return "".join([fmt % tuple(r) for r in lists[0]])
        if len(lists) == 2:
            return "".join([fmt % tuple(a + b) for a, b in zip(*lists)])
        return "".join([fmt % tuple(x for part in r for x in part) for r in zip(*lists)])

    def flush(self) -> None:
        if not self.fh.closed:
            self.fh.flush()

    def close(self) -> None:
        if not self.fh.closed:
            self.fh.close()


class AnglesBuffer:
    """Rows of an angles table in arrays allocated once, filled chunk by chunk: the stream runner
    collects the rows of many one-frame chunks here and writes them as one table (no table, dict or
    list per frame).

    The layout (DOF names, whether there are sds, and the extra columns as *groups*: a tuple of
    names with one dtype, stored as one ``(capacity, len(names))`` block) is fixed by the first
    :meth:`append`; a later append with other groups is refused.  :meth:`table` gives the filled rows
    as an :class:`AnglesTable` whose columns are views of the buffer (valid until :meth:`clear`), or
    copies (``copy=True``); its columns are in the order of an ordinary table's.
    """

    def __init__(self, capacity: int = 1024):
        self.capacity = max(int(capacity), 1)
        self.n = 0
        self.dof_names: list[str] | None = None
        self.time_s = self.q_rad = self.sd_rad = None
        self.groups: list[tuple[tuple, np.ndarray]] = []
        self._names: tuple = ()

    def __len__(self) -> int:
        return self.n

    @property
    def room(self) -> int:
        return self.capacity - self.n

    def _allocate(self, dof_names, d: int, has_sd: bool, groups) -> None:
        c = self.capacity
        self.dof_names = list(dof_names)
        self.time_s = np.empty(c)
        self.q_rad = np.empty((c, d))
        self.sd_rad = np.empty((c, d)) if has_sd else None
        self.groups = []
        for names, values, dtype in groups:
            self.groups.append((names, np.empty((c, len(names)), dtype)))
        self._names = tuple(names for names, _, _ in groups)

    def append(self, time_s, q_rad, sd_rad, groups, *, sd_max: float | None = None, dof_names=None) -> tuple[int, int]:
        """Append ``n`` rows; return their ``(start, stop)``.  ``groups``: a sequence of
        ``(names, values, dtype)``, ``values`` an ``(n, len(names))`` array (or anything that
        broadcasts to it, such as ``nan``); ``sd_max``: sds are written capped at it (NaN stays NaN)."""
        n = len(time_s)
        if self.time_s is None:
            self._allocate(dof_names, q_rad.shape[1], sd_rad is not None, groups)
        elif len(groups) != len(self._names) or any(g[0] is not k and g[0] != k for g, k in zip(groups, self._names)):
            raise RecordingFormatError("angles columns changed between chunks: "
                                       f"{[list(g[0]) for g in groups]} after {[list(k) for k in self._names]}")
        a, b = self.n, self.n + n
        if b > self.capacity:
            raise RecordingFormatError(f"AnglesBuffer: {n} rows do not fit ({self.n} of {self.capacity} used); "
                                       "write and clear it first")
        self.time_s[a:b] = time_s
        self.q_rad[a:b] = q_rad
        if self.sd_rad is not None:
            if sd_max is None:
                self.sd_rad[a:b] = sd_rad
            else:
                np.minimum(sd_rad, sd_max, out=self.sd_rad[a:b])       # NaN stays NaN
        for (_, block), (_, values, _) in zip(self.groups, groups):
            block[a:b] = values
        self.n = b
        return a, b

    def table(self, start: int = 0, stop: int | None = None, *, copy: bool = False) -> AnglesTable:
        """Rows ``start:stop`` (default: all filled) as an :class:`AnglesTable`."""
        stop = self.n if stop is None else stop
        c = (lambda x: x.copy()) if copy else (lambda x: x)
        extra = {}
        for names, block in self.groups:
            part = block[start:stop]
            if copy:
                part = np.array(part.T)     # each column contiguous
                for i, name in enumerate(names):
                    extra[name] = part[i]
            else:
                for i, name in enumerate(names):
                    extra[name] = part[:, i]
        sd = None if self.sd_rad is None else c(self.sd_rad[start:stop])
        return AnglesTable(c(self.time_s[start:stop]), c(self.q_rad[start:stop]), self.dof_names, sd, extra)

    def clear(self) -> None:
        self.n = 0


def _write(path, cols, data, fmts):
    write_text_table(path, ",".join(cols) + "\n", data, fmts, ",")
