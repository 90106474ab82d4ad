"""``accmocap import``: files as devices and datasets write them -> a recording the pipeline reads.

An *import spec* (a small TOML file, ``docs/import.md``) says how to read the files and how their
columns map onto the units' axes:

* reading: ``delimiter`` (given or sniffed), ``comment`` prefixes, ``skip_rows`` before the header,
  ``header_rows`` and which of them make the column names (``name_rows``, joined with ``/``; a blank
  cell takes the cell to its left, as spreadsheets merge cells); ``.npz`` archives by array key;
* one file for all units, or one file per unit (``file`` per unit; rows matched by time);
* per unit: ``x, y, z`` (and optionally ``gx, gy, gz``) name a column, ``"-name"`` negated, ``"#5"``
  the 6th column (0-based), ``"key:0"`` column 0 of an ``.npz`` array: sign and permutation;
* units: acceleration in ``g``, ``m/s^2`` or ``counts`` (with ``counts_per_g``); gyroscope in
  ``rad/s`` or ``deg/s``;
* time: a column in ``s``, ``ms``, ``us`` or ``ns``, a ``counter`` with ``rate_hz`` (unwrapped at
  ``counter_wrap``), or no column and ``rate_hz`` (``t = row / rate``);
* rows: repeated times merged (mean) or dropped (first kept); rows where every unit repeats its
  previous reading (sample-and-hold) kept or dropped; every such row counted;
* on request, resampled onto a uniform grid by linear interpolation between the kept samples.

What was done is returned as an :class:`ImportReport` (counts, rates, the resampling method), printed
by the CLI and written as JSON with ``--report``.  Everything here is in SI/g: time in seconds,
specific force in g (unit frame), angular rate in rad/s (unit frame).
"""

from __future__ import annotations

import csv
import fnmatch
import io as _io
import json
import tomllib
import warnings
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import AccmocapWarning, InputFileError, MissingDependencyError, RecordingFormatError
from ..kinematics.forward import G0_MPS2
from .tables import Recording

__all__ = ["ImportSpec", "ImportReport", "ImportResult", "load_import_spec", "import_recording",
           "SHIPPED_SPECS", "write_imported_csv"]

_SPEC_KEYS = {"name", "description", "model", "read", "time", "acc", "gyro", "rows", "units"}
_READ_KEYS = {"format", "delimiter", "comment", "skip_rows", "header_rows", "name_rows", "file"}
_TIME_KEYS = {"column", "unit", "rate_hz", "counter_wrap", "rate_pattern"}
_ACC_KEYS = {"unit", "counts_per_g"}
_GYRO_KEYS = {"unit"}
_ROWS_KEYS = {"repeated", "held", "resample_hz", "missing"}
_UNIT_KEYS = {"name", "file", "x", "y", "z", "gx", "gy", "gz"}
_TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
_ACC_UNITS = ("g", "m/s^2", "counts")
_GYRO_UNITS = {"rad/s": 1.0, "deg/s": np.pi / 180.0}
# read.format values read as arrays by key (not delimited text): numpy archives and loggers' own formats
_ARRAY_FORMATS = ("npz", "gt3x", "cwa", "bin")
_DELIMS = {",": ",", ";": ";", "\\t": "\t", "\t": "\t", "tab": "\t", " ": " ", "space": " ", "|": "|"}


def _shipped_dir():
    return resources.files("accmocap") / "presets" / "import"


def shipped_specs() -> list[str]:
    """Names of the import specs that ship with accmocap (``presets/import/<name>.toml``)."""
    return sorted(p.name[:-5] for p in _shipped_dir().iterdir()
                  if p.name.endswith(".toml") and not p.name.endswith(".model.toml"))


SHIPPED_SPECS = shipped_specs


@dataclass
class UnitMap:
    name: str
    file: str | None
    acc: list[str]
    gyro: list[str] | None


@dataclass
class ImportSpec:
    """A parsed import spec (fields as in ``docs/import.md``)."""

    name: str
    source: str
    description: str = ""
    model: str | None = None
    fmt: str = "csv"
    delimiter: str | None = None
    comment: list[str] = field(default_factory=list)
    skip_rows: int = 0
    header_rows: int = 1
    name_rows: list[int] | None = None
    file: str | None = None
    time_column: str | None = None
    time_unit: str = "s"
    rate_hz: float | str | None = None
    counter_wrap: float | None = None
    rate_pattern: str | None = None
    acc_unit: str = "g"
    counts_per_g: float | None = None
    gyro_unit: str = "rad/s"
    repeated: str = "error"
    held: str = "keep"
    missing: str = "error"
    resample_hz: float | None = None
    units: list[UnitMap] = field(default_factory=list)

    @property
    def all_gyro(self) -> bool:
        return all(u.gyro is not None for u in self.units) and bool(self.units)

    def model_path(self):
        """The model TOML shipped with (or named by) this spec, or None."""
        if self.model is None:
            return None
        p = Path(self.source).parent / self.model
        if p.exists():
            return p
        q = _shipped_dir() / self.model
        return q if q.is_file() else None


@dataclass
class ImportReport:
    """What the import did, counted: rows read per file, rows dropped and why, rates, resampling."""

    spec: str
    files: dict = field(default_factory=dict)           # file -> rows of data read
    rows_missing_dropped: int = 0                       # rows with an empty / non-numeric used cell
    rows_repeated_time: int = 0                         # rows whose time equals the previous row's
    repeated_action: str = "error"
    rows_unmatched_dropped: int = 0                     # rows of one file whose time no other file has
    rows_held: int = 0                                  # rows where every unit repeats its reading
    held_action: str = "keep"
    held_rows_per_unit: dict = field(default_factory=dict)   # rows where that unit repeats its reading
    samples_out: int = 0
    duration_s: float = 0.0
    rate_in_hz: float = float("nan")                    # median rate of the kept rows
    step_min_s: float = float("nan")
    step_max_s: float = float("nan")
    resampled: str = "no"                               # e.g. "linear interpolation onto 25 Hz"
    acc_unit_in: str = "g"
    gyro: bool = False
    gyro_units: list = field(default_factory=list)
    static_norm_g: float | None = None                  # median |f| of the quietest second, for a sanity line

    def lines(self) -> list[str]:
        out = [f"import '{self.spec}': {self.samples_out} samples, {self.duration_s:.3f} s, "
               f"{len(self.held_rows_per_unit)} units" + (" (with gyroscope)" if self.gyro else "")]
        for f, n in self.files.items():
            out.append(f"  read {n} rows from {f}")
        for what, n, action in (("with an empty or non-numeric cell", self.rows_missing_dropped, "dropped"),
                                ("with a repeated time", self.rows_repeated_time, self.repeated_action),
                                ("without a match in the other files", self.rows_unmatched_dropped, "dropped"),
                                ("held (every unit repeats its previous reading)", self.rows_held, self.held_action)):
            if n:
                out.append(f"  {n} rows {what}: {action}")
        part = {u: n for u, n in self.held_rows_per_unit.items() if n}
        if part:
            out.append("  rows where a unit repeats its previous reading: "
                       + ", ".join(f"{u} {n}" for u, n in part.items()))
        out.append(f"  input rate {self.rate_in_hz:.4g} Hz (steps {self.step_min_s:.4g}-{self.step_max_s:.4g} s); "
                   f"resampled: {self.resampled}; acceleration read in {self.acc_unit_in}, written in g")
        if self.static_norm_g is not None:
            out.append(f"  |f| on the quietest second: {self.static_norm_g:.4f} g")
        return out

    def to_dict(self) -> dict:
        return {"format": "accmocap-import-report", "version": 1} | asdict(self)


@dataclass
class ImportResult:
    recording: Recording
    gyro_radps: np.ndarray | None      # (N, K, 3) or None
    report: ImportReport


# ---------------------------------------------------------------------------- the spec
def load_import_spec(spec: str | Path) -> ImportSpec:
    """An import spec from a shipped name (``accmocap import --list``) or a TOML path."""
    s = str(spec)
    p = Path(s)
    if not p.suffix and not p.exists():
        q = _shipped_dir() / f"{s}.toml"
        if not q.is_file():
            raise InputFileError(f"unknown import spec '{s}': not a shipped spec ({', '.join(shipped_specs())}) "
                                 "and no such file")
        return parse_import_spec(q.read_text(), source=str(q))
    if not p.exists():
        raise InputFileError(f"import spec '{s}' does not exist")
    return parse_import_spec(p.read_text(), source=str(p))


def _err(source, msg):
    return RecordingFormatError(f"import spec {source}: {msg}")


def _keys(table, allowed, source, where):
    if not isinstance(table, dict):
        raise _err(source, f"{where} must be a table")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise _err(source, f"{where}: unknown field(s) {', '.join(map(repr, unknown))}; allowed: "
                           f"{', '.join(sorted(allowed))}")


def _choice(value, allowed, source, where):
    if value not in allowed:
        raise _err(source, f"{where} must be one of {', '.join(map(repr, allowed))}, got {value!r}")
    return value


def _positive(value, source, where, allow_str=False):
    if allow_str and isinstance(value, str):
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
        raise _err(source, f"{where} must be a positive number, got {value!r}")
    return float(value)


def parse_import_spec(text: str, source: str = "<string>") -> ImportSpec:
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _err(source, f"malformed TOML: {exc}") from None
    _keys(d, _SPEC_KEYS, source, "top level")
    rd, tm, ac, gy, rw = (d.get(k, {}) for k in ("read", "time", "acc", "gyro", "rows"))
    for t, allowed, w in ((rd, _READ_KEYS, "[read]"), (tm, _TIME_KEYS, "[time]"), (ac, _ACC_KEYS, "[acc]"),
                          (gy, _GYRO_KEYS, "[gyro]"), (rw, _ROWS_KEYS, "[rows]")):
        _keys(t, allowed, source, w)
    sp = ImportSpec(name=str(d.get("name", Path(source).stem)), source=source,
                    description=str(d.get("description", "")), model=d.get("model"))
    sp.fmt = _choice(rd.get("format", "csv"), ("csv",) + _ARRAY_FORMATS, source, "read.format")
    delim = rd.get("delimiter", "auto")
    if delim != "auto":
        if delim not in _DELIMS:
            raise _err(source, f"read.delimiter must be 'auto' or one of ',', ';', '\\t', ' ', '|', got {delim!r}")
        sp.delimiter = _DELIMS[delim]
    com = rd.get("comment", [])
    sp.comment = [com] if isinstance(com, str) else list(com)
    if not all(isinstance(c, str) and c for c in sp.comment):
        raise _err(source, f"read.comment must be a prefix string or a list of them, got {com!r}")
    for key in ("skip_rows", "header_rows"):
        v = rd.get(key, 0 if key == "skip_rows" else 1)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise _err(source, f"read.{key} must be a whole number >= 0, got {v!r}")
        setattr(sp, key, v)
    nr = rd.get("name_rows")
    if nr is not None:
        if not isinstance(nr, list) or not all(isinstance(i, int) and 0 <= i < sp.header_rows for i in nr) or not nr:
            raise _err(source, f"read.name_rows must list header lines 0..{sp.header_rows - 1}, got {nr!r}")
        sp.name_rows = nr
    sp.file = rd.get("file")
    sp.time_column = tm.get("column")
    sp.time_unit = _choice(tm.get("unit", "s"), tuple(_TIME_UNITS) + ("counter",), source, "time.unit")
    if "rate_hz" in tm:
        sp.rate_hz = _positive(tm["rate_hz"], source, "time.rate_hz", allow_str=sp.fmt in _ARRAY_FORMATS)
    if "rate_pattern" in tm:
        import re
        try:
            rx = re.compile(str(tm["rate_pattern"]))
        except re.error as exc:
            raise _err(source, f"time.rate_pattern is not a regular expression: {exc}") from None
        if rx.groups != 1:
            raise _err(source, "time.rate_pattern needs exactly one group, the rate in Hz, e.g. 'Rate: ([0-9.]+) ?Hz'")
        sp.rate_pattern = str(tm["rate_pattern"])
    if "counter_wrap" in tm:
        sp.counter_wrap = _positive(tm["counter_wrap"], source, "time.counter_wrap")
    if sp.time_column is None and sp.rate_hz is None and sp.rate_pattern is None:
        raise _err(source, "[time] needs a 'column', a 'rate_hz' (samples per second, t = row / rate) or a "
                           "'rate_pattern' (the rate read from a metadata line)")
    if sp.time_unit == "counter" and (sp.time_column is None or (sp.rate_hz is None and sp.rate_pattern is None)):
        raise _err(source, "time.unit = 'counter' needs both 'column' and 'rate_hz' or 'rate_pattern' (counts per second)")
    sp.acc_unit = _choice(ac.get("unit", "g"), _ACC_UNITS, source, "acc.unit")
    if sp.acc_unit == "counts":
        if "counts_per_g" not in ac:
            raise _err(source, "acc.unit = 'counts' needs acc.counts_per_g (the reading of 1 g)")
        sp.counts_per_g = _positive(ac["counts_per_g"], source, "acc.counts_per_g")
    sp.gyro_unit = _choice(gy.get("unit", "rad/s"), tuple(_GYRO_UNITS), source, "gyro.unit")
    sp.repeated = _choice(rw.get("repeated", "error"), ("error", "merge", "drop"), source, "rows.repeated")
    sp.held = _choice(rw.get("held", "keep"), ("keep", "drop"), source, "rows.held")
    sp.missing = _choice(rw.get("missing", "error"), ("error", "drop"), source, "rows.missing")
    if "resample_hz" in rw:
        sp.resample_hz = _positive(rw["resample_hz"], source, "rows.resample_hz")
    units = d.get("units")
    if not isinstance(units, list) or not units:
        raise _err(source, "needs at least one [[units]] table (name, x, y, z)")
    names = set()
    for i, u in enumerate(units):
        _keys(u, _UNIT_KEYS, source, f"units[{i}]")
        for k in ("name", "x", "y", "z"):
            if k not in u:
                raise _err(source, f"units[{i}] needs '{k}'")
        if u["name"] in names:
            raise _err(source, f"units[{i}]: unit name '{u['name']}' is used twice")
        names.add(u["name"])
        g = [u.get(k) for k in ("gx", "gy", "gz")]
        if any(v is not None for v in g) and not all(v is not None for v in g):  # per unit: all three or none
            raise _err(source, f"units[{i}] ('{u['name']}'): give all of gx, gy, gz or none")
        cols = [u["x"], u["y"], u["z"]] + [v for v in g if v is not None]
        if not all(isinstance(c, str) and c.strip("+-") for c in cols):
            raise _err(source, f"units[{i}] ('{u['name']}'): columns must be names (\"acc_x\", \"-acc_x\", "
                               f"\"#5\"), got {cols!r}")
        sp.units.append(UnitMap(str(u["name"]), u.get("file"), [u["x"], u["y"], u["z"]],
                                None if g[0] is None else g))
    if len({u.file for u in sp.units}) > 1 and any(u.file is None for u in sp.units):
        raise _err(source, "either every [[units]] names its 'file' or none does")
    return sp


# ---------------------------------------------------------------------------- reading files
@dataclass
class _Table:
    path: str
    names: list[str]
    lines: list[tuple[int, list[str]]] | None      # (file line number, cells) for text files
    arrays: dict | None                             # npz
    meta: list[str] = field(default_factory=list)   # comment and skipped lines (for time.rate_pattern)


def _sniff(sample: str, path: str) -> str:
    try:
        return csv.Sniffer().sniff(sample, delimiters=",;\t| ").delimiter
    except csv.Error:
        counts = {d: sample.count(d) for d in ",;\t|"}
        best = max(counts, key=counts.get)
        if counts[best] == 0:
            raise RecordingFormatError("cannot tell the delimiter; give read.delimiter in the spec "
                                       "(or the delimiter option)", path=path) from None
        return best


def _read_gt3x(path: Path) -> _Table:
    """An ActiGraph .gt3x file through ``pygt3x`` (optional extra ``loggers``): arrays ``time`` (s, Unix
    time of each sample), ``X``, ``Y``, ``Z`` (g, the device's calibrated acceleration), ``rate`` (Hz)."""
    from .._optional import require
    FileReader = require("pygt3x.reader", "pygt3x", "loggers", "reading ActiGraph .gt3x").FileReader
    try:
        # pygt3x's own use of pandas raises pandas' deprecation warnings: not the user's concern
        with warnings.catch_warnings(), FileReader(str(path)) as reader:
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.simplefilter("ignore", FutureWarning)
            df = reader.to_pandas()
            rate = float(reader.info.sample_rate)
    except (OSError, KeyError, ValueError) as exc:
        raise InputFileError(f"cannot read '{path}' as an ActiGraph .gt3x file: {exc}") from None
    arrays = {"time": np.asarray(df.index, float), "X": df["X"].to_numpy(float), "Y": df["Y"].to_numpy(float),
              "Z": df["Z"].to_numpy(float), "rate": np.array(rate)}
    return _Table(str(path), list(arrays), None, arrays)


_LOGGERS = {"cwa": "Axivity .cwa", "bin": "GENEActiv .bin"}


def _not_a(path: Path, fmt: str) -> str:
    return f"cannot read '{path}' as {'an' if fmt == 'cwa' else 'a'} {_LOGGERS[fmt]} file"


def _skdh_io(fmt: str):
    """``skdh.io`` (scikit-digital-health, optional extra ``loggers``), or one line saying how to get it."""
    from .._optional import require
    try:
        return require("skdh.io", "scikit-digital-health", "loggers", f"reading {_LOGGERS[fmt]}")
    except OSError as exc:      # installed, but a compiled part of it or of its dependencies cannot load
        raise MissingDependencyError(
            f"reading {_LOGGERS[fmt]} needs the optional package 'scikit-digital-health', which is installed "
            f"but cannot be imported ({exc}); reinstall it: pip uninstall scikit-digital-health, then "
            f"pip install \"accmocap[loggers]\""
        ) from None


# GENEActiv .bin: what skdh's reader (0.17) takes from the header, as it reads it: line 20 (the rate),
# then after the line "Calibration Data" these, one a line (a blank line and "Memory Status" between
# "Lux:" and "Number of Pages:"), then one line and the first page, "Recorded Data"
_GENEACTIV_CALIBRATION = ("x gain:", "x offset:", "y gain:", "y offset:", "z gain:", "z offset:", "Volts:",
                          "Lux:", None, None, "Number of Pages:", None, "Recorded Data")


def _check_logger_file(path: Path, fmt: str) -> None:
    """The layout skdh's compiled readers take for granted, checked first: on a file that is not one
    they end the process (a segmentation fault, a Fortran end-of-file) or never return."""
    bad = _not_a(path, fmt)
    try:
        with open(path, "rb") as f:
            if fmt == "cwa":
                head = f.read(1536)
            else:
                lines = [f.readline(65536) for _ in range(20)]
                if all(ln.endswith(b"\n") for ln in lines):
                    while lines[-1].endswith(b"\n") and not lines[-1].startswith(b"Calibration Data") \
                            and len(lines) < 1000:
                        lines.append(f.readline(65536))
                    lines += [f.readline(65536) for _ in _GENEACTIV_CALIBRATION]
    except OSError as exc:
        raise InputFileError(f"cannot read '{path}': {exc.strerror}") from None
    if fmt == "cwa":
        # a 1024-byte 'MD' metadata header, then 512-byte data blocks, the first an 'AX' block
        if len(head) < 1536:
            raise InputFileError(f"{bad}: {len(head)} bytes, shorter than its header and one data block (1536)")
        if head[:2] != b"MD" or head[1024:1026] != b"AX":
            raise InputFileError(f"{bad}: no 'MD' header block followed by an 'AX' data block")
        return
    # a text header (59 lines as the logger writes it), then pages of 10 lines ("Recorded Data", ...,
    # 300 samples in hex); skdh reads the header in pieces of at most 254 bytes, its first 20 lines by place
    if any(b"\0" in ln for ln in lines[:20]):
        raise InputFileError(f"{bad}: it is not text (a GENEActiv .bin is a text file)")
    for n, ln in enumerate(lines[:20], 1):
        if len(ln) > 254 or not ln.endswith(b"\n"):
            raise InputFileError(f"{bad}: line {n} is cut off or longer than 254 characters")
    cal = len(lines) - len(_GENEACTIV_CALIBRATION)
    if not lines[cal - 1].startswith(b"Calibration Data"):
        raise InputFileError(f"{bad}: no line 'Calibration Data' in its header")
    want = {20: "Measurement Frequency:"} | {cal + i + 1: k for i, k in enumerate(_GENEACTIV_CALIBRATION) if k}
    for n, key in want.items():
        ln = lines[n - 1]
        if not ln.startswith(key.encode()) or len(ln) > 254 or not ln.endswith(b"\n"):
            raise InputFileError(f"{bad}: line {n} is not '{key}...' (a line of at most 254 characters)")
    for n, key in want.items():      # the rate, the gains (g = (raw * 100 - offset) / gain), the pages
        if "gain" in key or key in ("Measurement Frequency:", "Number of Pages:"):
            try:
                v = float(lines[n - 1].split(b":", 1)[1].split()[0])
            except (IndexError, ValueError):
                v = 0.0
            if not v >= 1:
                raise InputFileError(f"{bad}: line {n} ('{key}') has no positive number")


def _read_logger(path: Path, fmt: str) -> _Table:
    """An Axivity .cwa or GENEActiv .bin file through scikit-digital-health's ``skdh.io.ReadCwa`` /
    ``ReadBin`` (optional extra ``loggers``): arrays ``time`` (s, the logger's clock as Unix time, no
    time zone applied), ``X``, ``Y``, ``Z`` (g: the file's scale, or for GENEActiv its calibration gain
    and offset, applied by skdh), ``rate`` (Hz); for an Axivity AX6 also ``GX``, ``GY``, ``GZ`` (deg/s)."""
    skio = _skdh_io(fmt)
    _check_logger_file(path, fmt)
    reader = skio.ReadCwa() if fmt == "cwa" else skio.ReadBin()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            # tz_name "UTC": the clock's readings as they are (skdh warns on naive times without one)
            r = reader.predict(file=str(path), tz_name="UTC")
    except Exception as exc:    # skdh's readers raise RuntimeError, OSError, ValueError and their own
        raise InputFileError(f"{_not_a(path, fmt)}: {exc}") from None
    for w in caught:   # what skdh says about the file (e.g. "Found an empty block"), not its extension check
        if issubclass(w.category, RuntimeWarning):
            warnings.warn(f"'{path}': {w.message} (scikit-digital-health)", AccmocapWarning, stacklevel=4)
    acc = np.asarray(r.get("accel", np.empty((0, 3))), float)
    time = np.asarray(r.get("time", np.empty(0)), float)
    if acc.ndim != 2 or acc.shape[1] != 3 or len(acc) == 0 or len(time) != len(acc):
        raise InputFileError(f"{_not_a(path, fmt)}: no acceleration samples in it")
    arrays = {"time": time, "X": acc[:, 0], "Y": acc[:, 1], "Z": acc[:, 2], "rate": np.array(float(r["fs"]))}
    if "gyro" in r:
        gyro = np.asarray(r["gyro"], float)
        arrays.update(GX=gyro[:, 0], GY=gyro[:, 1], GZ=gyro[:, 2])
    return _Table(str(path), list(arrays), None, arrays)


def _read_table(path: Path, sp: ImportSpec, delimiter: str | None) -> _Table:
    if sp.fmt == "gt3x":
        return _read_gt3x(path)
    if sp.fmt in _LOGGERS:
        return _read_logger(path, sp.fmt)
    if sp.fmt == "npz":
        try:
            z = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputFileError(f"cannot read '{path}' as a numpy .npz archive: {exc}") from None
        return _Table(str(path), list(z.files), None, {k: z[k] for k in z.files})
    try:
        text = path.read_text(encoding="utf-8-sig", errors="strict")
    except UnicodeDecodeError:
        text = path.read_text(encoding="latin-1")
    except OSError as exc:
        raise InputFileError(f"cannot read '{path}': {exc.strerror}") from None
    raw = text.splitlines()
    kept = [(i + 1, ln) for i, ln in enumerate(raw)
            if ln.strip() and not any(ln.lstrip().startswith(c) for c in sp.comment)]
    meta = [ln for ln in raw if any(ln.lstrip().startswith(c) for c in sp.comment)] + \
        [ln for _, ln in kept[:sp.skip_rows]]
    kept = kept[sp.skip_rows:]
    if len(kept) <= sp.header_rows:
        raise RecordingFormatError(f"has {len(kept)} non-comment lines after skipping {sp.skip_rows}; expected "
                                   f"{sp.header_rows} header line(s) and data", path=str(path))
    d = delimiter or sp.delimiter or _sniff("\n".join(ln for _, ln in kept[:20]), str(path))
    rows = [(n, next(csv.reader([ln], delimiter=d))) for n, ln in kept]
    if d == " ":
        rows = [(n, [c for c in r if c != ""]) for n, r in rows]
    head, body = rows[:sp.header_rows], rows[sp.header_rows:]
    ncol = max(len(r) for _, r in rows)
    names = [f"#{i}" for i in range(ncol)]
    if sp.header_rows:
        use = sp.name_rows if sp.name_rows is not None else list(range(sp.header_rows))
        parts = [[] for _ in range(ncol)]
        for k in use:
            cells = [c.strip() for c in head[k][1]] + [""] * (ncol - len(head[k][1]))
            last = ""
            for i, c in enumerate(cells):
                if c:
                    last = c
                elif k != use[-1]:     # a blank upper cell belongs to the group on its left
                    c = last
                if c:
                    parts[i].append(c)
        names = ["/".join(p) if p else f"#{i}" for i, p in enumerate(parts)]
    return _Table(str(path), names, body, None, meta)


def _resolve(tab: _Table, ref: str, sp: ImportSpec):
    """(sign, column index or npz (key, col)) for a column reference."""
    s = ref.strip()
    sign = 1.0
    if s not in tab.names and s[0] in "+-" and len(s) > 1:    # a sign, unless the header has that name
        sign = -1.0 if s[0] == "-" else 1.0
        s = s[1:]
    if tab.arrays is not None:
        key, _, col = s.partition(":")
        if key not in tab.arrays:
            raise RecordingFormatError(f"has no array '{key}' (arrays: {', '.join(tab.names)})", path=tab.path)
        a = tab.arrays[key]
        if col == "":
            if a.ndim != 1:
                raise RecordingFormatError(f"array '{key}' has shape {a.shape}; name a column as '{key}:0'",
                                           path=tab.path)
            return sign, (key, None)
        if a.ndim != 2 or not col.isdigit() or int(col) >= a.shape[1]:
            raise RecordingFormatError(f"'{s}': array '{key}' has shape {a.shape}; no column {col}", path=tab.path)
        return sign, (key, int(col))
    if s in tab.names:
        if tab.names.count(s) > 1:
            raise RecordingFormatError(f"column name '{s}' appears {tab.names.count(s)} times; name it by "
                                       f"position ('#{tab.names.index(s)}')", path=tab.path, row=None)
        return sign, tab.names.index(s)
    if s.startswith("#") and s[1:].isdigit() and int(s[1:]) < len(tab.names):
        return sign, int(s[1:])
    raise RecordingFormatError(
        f"has no column '{s}' (columns: {', '.join(tab.names)}); a spec names a column by its header, "
        "'-name' for the negated column, or '#N' for the N-th (0-based)", path=tab.path)


def _numeric(tab: _Table, cols: list, refs: list[str], sp: ImportSpec, report: ImportReport) -> np.ndarray:
    """(N, len(cols)) floats of the used columns; NaN where a cell is empty or not a number, after the
    missing-cell rule (error or drop) was applied by the caller."""
    if tab.arrays is not None:
        out = []
        for key, c in cols:
            a = np.asarray(tab.arrays[key], float)
            out.append(a if c is None else a[:, c])
        n = {len(x) for x in out}
        if len(n) != 1:
            raise RecordingFormatError(f"arrays {', '.join(k for k, _ in cols)} have different lengths {sorted(n)}",
                                       path=tab.path)
        return np.column_stack(out)
    data = np.full((len(tab.lines), len(cols)), np.nan)
    for i, (line, cells) in enumerate(tab.lines):
        for j, c in enumerate(cols):
            if c < len(cells):
                s = cells[c].strip()
                if s:
                    try:
                        data[i, j] = float(s)
                    except ValueError:
                        if sp.missing == "error":
                            raise RecordingFormatError(
                                f"'{s}' is not a number; fix the cell, or set rows.missing = \"drop\" to drop such "
                                "rows (counted)", path=tab.path, row=line, column=refs[j]) from None
    return data


def _line_of(tab: _Table, i: int) -> int | None:
    return tab.lines[i][0] if tab.lines is not None else i + 1


def import_recording(spec: ImportSpec, inputs: list[str | Path], *, delimiter: str | None = None,
                     resample_hz: float | None = None, units: str | None = None,
                     counts_per_g: float | None = None) -> ImportResult:
    """Read ``inputs`` (a folder, or the files) as ``spec`` says; return the recording and the report.

    ``delimiter``, ``resample_hz``, ``units`` (acceleration unit) and ``counts_per_g`` override the
    spec."""
    sp = spec
    if units is not None:
        sp.acc_unit = _choice(units, _ACC_UNITS, "--units", "the unit")
    if counts_per_g is not None:
        sp.counts_per_g = float(counts_per_g)
    if sp.acc_unit == "counts" and not sp.counts_per_g:
        raise RecordingFormatError("readings in counts need counts_per_g (the reading of 1 g)")
    if resample_hz is not None:
        sp.resample_hz = float(resample_hz)
    report = ImportReport(spec=sp.name, repeated_action=sp.repeated, held_action=sp.held, acc_unit_in=sp.acc_unit)
    files = _assign_files(sp, [Path(p) for p in inputs])
    per_file = {}
    for fname, path in files.items():
        tab = _read_table(path, sp, delimiter)
        us = [u for u in sp.units if (u.file or None) == fname] if fname is not None else list(sp.units)
        refs = [r for u in us for r in u.acc + (u.gyro or [])]
        resolved = [_resolve(tab, r, sp) for r in refs]
        tref = None
        if sp.time_column is not None:
            tref = _resolve(tab, sp.time_column, sp)
        cols = [c for _, c in resolved] + ([tref[1]] if tref else [])
        vals = _numeric(tab, cols, refs + ([sp.time_column] if tref else []), sp, report)
        signs = np.array([s for s, _ in resolved])
        report.files[str(path)] = int(len(vals))
        bad = ~np.isfinite(vals).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            j = int(np.flatnonzero(~np.isfinite(vals[i]))[0])
            name = (refs + [sp.time_column])[j]
            if sp.missing == "error":
                raise RecordingFormatError(
                    f"is empty or not a number ({int(bad.sum())} such rows in this file); fix the file, or set "
                    "rows.missing = \"drop\" in the spec to drop them (counted)", path=str(path),
                    row=_line_of(tab, i), column=name)
            report.rows_missing_dropped += int(bad.sum())
        rows_idx = np.flatnonzero(~bad)
        vals = vals[~bad]
        t = _time(sp, tab, vals[:, -1] if tref else None, rows_idx, str(path))
        x = vals[:, :len(refs)] * signs
        t, x = _repeated(sp, t, x, tab, rows_idx, report, str(path))
        per_file[fname] = (t, x, us)
    t, blocks = _match(per_file, report)
    # assemble (N, K, 3) in spec order
    col = {}
    for (fname, (_, _, us)), blk in zip(per_file.items(), blocks):
        k = 0
        for u in us:
            col[u.name] = (blk[:, k:k + 3], None if u.gyro is None else blk[:, k + 3:k + 6])
            k += 3 + (3 if u.gyro is not None else 0)
    acc = np.stack([col[u.name][0] for u in sp.units], axis=1)
    has_gyro = np.array([u.gyro is not None for u in sp.units])
    gyro = (np.stack([col[u.name][1] if u.gyro is not None else np.full((len(t), 3), np.nan) for u in sp.units],
                     axis=1) if has_gyro.any() else None)
    # sample-and-hold rows
    same = np.zeros((len(t), len(sp.units)), bool)
    same[1:] = np.all(acc[1:] == acc[:-1], axis=2)
    report.held_rows_per_unit = {u.name: int(same[:, k].sum()) for k, u in enumerate(sp.units)}
    held = same.all(axis=1)
    report.rows_held = int(held.sum())
    if sp.held == "drop" and held.any():
        keep = ~held
        t, acc = t[keep], acc[keep]
        gyro = None if gyro is None else gyro[keep]
    if len(t) < 2:
        raise RecordingFormatError(f"import '{sp.name}' kept {len(t)} sample(s); a recording needs at least 2")
    steps = np.diff(t)
    report.rate_in_hz = float(1.0 / np.median(steps))
    report.step_min_s, report.step_max_s = float(steps.min()), float(steps.max())
    if sp.resample_hz is not None:
        n = int(np.floor((t[-1] - t[0]) * sp.resample_hz + 1e-9)) + 1
        tu = t[0] + np.arange(n) / sp.resample_hz
        acc = np.stack([np.stack([np.interp(tu, t, acc[:, k, a]) for a in range(3)], axis=1)
                        for k in range(acc.shape[1])], axis=1)
        if gyro is not None:
            gyro = np.stack([np.stack([np.interp(tu, t, gyro[:, k, a]) for a in range(3)], axis=1)
                             for k in range(gyro.shape[1])], axis=1)
        report.resampled = (f"linear interpolation onto {sp.resample_hz:g} Hz ({n} samples; largest input step "
                            f"{report.step_max_s:.4g} s)")
        t = tu
    scale = {"g": 1.0, "m/s^2": 1.0 / G0_MPS2, "counts": 1.0 / (sp.counts_per_g or 1.0)}[sp.acc_unit]
    f_g = acc * scale
    if gyro is not None:
        gyro = gyro * _GYRO_UNITS[sp.gyro_unit]
    report.gyro = gyro is not None
    report.gyro_units = [u.name for u, h in zip(sp.units, has_gyro) if h]
    report.samples_out = int(len(t))
    report.duration_s = float(t[-1] - t[0])
    report.static_norm_g = _quietest_norm(t, f_g)
    rec = Recording(t, f_g, [u.name for u in sp.units], gyro, has_gyro if gyro is not None else None)
    return ImportResult(rec, gyro, report)


def _assign_files(sp: ImportSpec, inputs: list[Path]) -> dict:
    """{spec file name (or None): path} from a folder or a list of files."""
    if not inputs:
        raise InputFileError("give the input: a folder or the file(s) to import")
    for p in inputs:
        if not p.exists():
            raise InputFileError(f"input '{p}' does not exist")
    wanted = sorted({u.file for u in sp.units if u.file}) or ([sp.file] if sp.file else [])
    cands = []
    for p in inputs:
        cands += sorted(q for q in p.iterdir() if q.is_file()) if p.is_dir() else [p]
    if not wanted:
        if sp.fmt in _ARRAY_FORMATS and len(cands) > 1:
            cands = [q for q in cands if q.suffix.lower() == "." + sp.fmt]
        if len(cands) != 1:
            raise InputFileError(f"spec '{sp.name}' reads one file; got {len(cands)} ({', '.join(map(str, cands[:5]))}"
                                 f"{', ...' if len(cands) > 5 else ''}); name the file")
        return {None: cands[0]}
    out = {}
    for w in wanted:
        hits = [q for q in cands if fnmatch.fnmatch(q.name, w)]
        if len(hits) != 1:
            raise InputFileError(f"spec '{sp.name}' needs one file matching '{w}'; found {len(hits)} in "
                                 f"{', '.join(map(str, inputs))}")
        out[w] = hits[0]
    if sp.file and not any(u.file for u in sp.units):
        return {None: out[sp.file]}
    return out


def _time(sp: ImportSpec, tab: _Table, tcol, rows_idx, path) -> np.ndarray:
    if tcol is None:
        rate = _rate(sp, tab)
        return rows_idx / rate
    if sp.time_unit == "counter":
        c = np.asarray(tcol, float)
        if sp.counter_wrap:
            d = np.diff(c)
            d = np.where(d < -sp.counter_wrap / 2, d + sp.counter_wrap, d)
            c = np.concatenate([[c[0]], c[0] + np.cumsum(d)])
        return c / _rate(sp, tab)
    return np.asarray(tcol, float) * _TIME_UNITS[sp.time_unit]


def _rate(sp, tab) -> float:
    r = sp.rate_hz
    if sp.rate_pattern is not None:
        import re
        rx = re.compile(sp.rate_pattern)
        for ln in tab.meta:
            m = rx.search(ln)
            if m:
                try:
                    v = float(m.group(1))
                except ValueError:
                    continue
                if np.isfinite(v) and v > 0:
                    return v
        if r is None:
            raise RecordingFormatError(f"no metadata line matches time.rate_pattern '{sp.rate_pattern}' (the rate); "
                                       "give time.rate_hz", path=tab.path)
    if isinstance(r, str):
        if tab.arrays is None or r not in tab.arrays:
            raise RecordingFormatError(f"time.rate_hz names '{r}', not an array of the file", path=tab.path)
        r = float(np.asarray(tab.arrays[r]).reshape(-1)[0])
    return float(r)


def _repeated(sp, t, x, tab, rows_idx, report, path):
    d = np.diff(t)
    back = np.flatnonzero(d < 0)
    if len(back):
        i = int(back[0]) + 1
        raise RecordingFormatError(f"time {float(t[i])!r} s goes back (previous row {float(t[i - 1])!r} s); the rows must be in "
                                   "time order", path=path, row=_line_of(tab, int(rows_idx[i])))
    rep = np.flatnonzero(d == 0) + 1
    if not len(rep):
        return t, x
    report.rows_repeated_time += len(rep)
    if sp.repeated == "error":
        i = int(rep[0])
        raise RecordingFormatError(
            f"time {float(t[i])!r} s repeats the previous row's ({len(rep)} such rows); set rows.repeated = \"merge\" "
            "(mean) or \"drop\" (first kept) in the spec", path=path, row=_line_of(tab, int(rows_idx[i])))
    start = np.ones(len(t), bool)
    start[rep] = False
    grp = np.cumsum(start) - 1
    if sp.repeated == "drop":
        return t[start], x[start]
    n = np.bincount(grp)
    xm = np.stack([np.bincount(grp, weights=x[:, j]) / n for j in range(x.shape[1])], axis=1)
    return t[start], xm


def _match(per_file: dict, report: ImportReport):
    """Common times of every file (exact to 1 ns); rows of a file without a match are dropped (counted)."""
    items = list(per_file.values())
    if len(items) == 1:
        return items[0][0], [items[0][1]]
    keys = [np.round(t * 1e9).astype(np.int64) for t, _, _ in items]
    if all(len(k) == len(keys[0]) and np.array_equal(k, keys[0]) for k in keys):
        return items[0][0], [x for _, x, _ in items]
    common = keys[0]
    for k in keys[1:]:
        common = np.intersect1d(common, k)
    if len(common) < 2:
        raise RecordingFormatError("the files share fewer than 2 sample times; check time.column / rate_hz")
    blocks = []
    for k, (t, x, _) in zip(keys, items):
        m = np.isin(k, common)
        report.rows_unmatched_dropped += int((~m).sum())
        blocks.append(x[m])
    return common / 1e9, blocks


def _quietest_norm(t, f_g) -> float | None:
    """Median |f| over units in the quietest one-second window (a units sanity line), or None."""
    n = len(t)
    if n < 4:
        return None
    rate = 1.0 / np.median(np.diff(t))
    w = max(int(round(rate)), 2)
    if n < w:
        return None
    norm = np.linalg.norm(f_g, axis=2)                    # (N, K)
    best, where = np.inf, 0
    for s in range(0, n - w + 1, max(w // 2, 1)):
        v = float(np.std(norm[s:s + w], axis=0).max())
        if v < best:
            best, where = v, s
    return float(np.median(norm[where:where + w]))


def write_imported_csv(path: str | Path, result: ImportResult, *, gyro: bool = True) -> None:
    """The recording CSV (``docs/formats.md``): time, then ``<unit>_x,_y,_z`` in g, and (``gyro``, where
    the source has them) each unit's gyroscope columns ``<unit>_gx,_gy,_gz`` in rad/s, unit frame."""
    from .tables import write_recording_csv
    rec = result.recording
    if not gyro and rec.omega_radps is not None:
        rec = Recording(rec.time_s, rec.f_g, list(rec.unit_names))
    write_recording_csv(path, rec)


def write_report(path: str | Path, report: ImportReport) -> None:
    Path(path).write_text(json.dumps(report.to_dict(), indent=2))
