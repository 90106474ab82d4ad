"""The text line protocol of live sources (serial, UDP, stdin, replayed files): one CSV line per frame.

Small firmware can print it with ``printf``; the full description is in ``docs/formats.md``
("Serial/UDP line protocol").  In short, for a model with K units:

* ``t,u1x,u1y,u1z,...,uKx,uKy,uKz``                (3K + 1 fields)
* ``seq,t,u1x,...,uKz``                            (3K + 2 fields: a frame counter first)
* ``seq,t,u1x,...,uKz,bad``                        (3K + 3 fields: and a bit mask of units flagged bad)

``t`` in seconds (or milliseconds with a ``time_ms`` header), readings in g in each unit's own
frame, in model unit order.  Units with a gyroscope add their angular velocity in rad/s (unit frame)
right after their own three readings: ``...,uKx,uKy,uKz,uKgx,uKgy,uKgz``.  Without a header a line
of 6K + 1, 6K + 2 or 6K + 3 fields means every unit has one; a mix needs the header
(``<unit>_gx,<unit>_gy,<unit>_gz`` after that unit's columns).  An empty field or ``nan`` marks a missing value (a unit that stopped
sending).  A header line naming the columns (``[seq,]time|time_ms,<unit>_x,...[,bad]``, the same
names as a recording CSV) is optional; lines starting with ``#`` are comments.  A line that does not
parse is *malformed*: it is counted, with its line number and reason, and skipped; it never stops
the stream.

The layout is declared once, never guessed line by line: by a header line, by the source's declared
``layout`` (``stream --layout``), or else by the first data line, which fixes it for the rest of
the stream.  A later line that does not fit it (a line that lost a field, half a line split over
two datagrams) is malformed, so a lost field never turns a sequence number into a time.
Numbers are plain ASCII decimals (``1_5`` and fullwidth digits are malformed); a sequence number
is 0 to 2**63 - 1, a bad mask 0 to 2**K - 1, a time at most 1e12 s in magnitude.
"""

from __future__ import annotations

import math
import re

from ..errors import SourceError
from ..io.tables import recording_columns
from ..model.body import BodyModel

__all__ = ["LineParser", "ParsedFrame", "format_line", "header_line", "LAYOUTS", "MAX_TIME_S"]

_MAX_EXAMPLES = 5
_NUMERIC_LINE = re.compile(r"[0-9eE+\-., \tnaNAifIF]*")   # the characters a data line may hold (ASCII only)
_SEQ_MAX = 2 ** 63 - 1
MAX_TIME_S = 1e12
MAX_VALUE = 1e6
"""Largest reading magnitude accepted (g, or rad/s for a gyroscope): beyond it a value is a corrupt field
(no body-worn sensor measures a million g), and it would overflow the methods' arithmetic."""
"""Largest time magnitude accepted, seconds (about 31,700 years): beyond it a time is a corrupt field."""

LAYOUTS = {"t": (False, False), "seq,t": (True, False), "seq,t,bad": (True, True)}
"""Declarable layouts (``stream --layout``): name -> (has_seq, has_bad)."""


class ParsedFrame:
    """One parsed line: ``time_s`` (s), ``values_g`` (list of 3K floats, NaN = missing),
    ``seq`` (int or None), ``bad_mask`` (int, bit k = unit k flagged bad by the sender),
    ``rejected`` (malformed lines just before this one), ``gyro_radps`` (None when the line has no
    gyroscope fields, else a list of 3K floats in rad/s, NaN for units without a gyroscope)."""

    __slots__ = ("time_s", "values_g", "seq", "bad_mask", "rejected", "gyro_radps")

    def __init__(self, time_s, values_g, seq, bad_mask, rejected=0, gyro_radps=None):
        self.time_s, self.values_g, self.seq, self.bad_mask = time_s, values_g, seq, bad_mask
        self.rejected = rejected
        self.gyro_radps = gyro_radps


def _gyro_layout(has_gyro) -> tuple[list[int], list[int], int]:
    """Positions, among a line's value fields, of the 3K accelerometer values and of the gyroscope
    values of the units in ``has_gyro`` (3 per such unit), and the number of value fields."""
    acc, gyr, i = [], [], 0
    for h in has_gyro:
        acc += [i, i + 1, i + 2]
        i += 3
        if h:
            gyr += [i, i + 1, i + 2]
            i += 3
    return acc, gyr, i


class LineParser:
    """Parse protocol lines for one model; counts what it rejects.

    Attributes (counters): ``lines`` (non-empty lines seen), ``comments``, ``headers``,
    ``malformed`` (rejected lines) and ``examples`` (the first few rejections: line number and reason).
    """

    def __init__(self, model: BodyModel, source: str = "source", layout: str | None = None):
        self.model = model
        self.source = source
        self.k = len(model.units)
        self.n_values = 3 * self.k
        self._unit_cols = [c for u in model.units for c in u.columns]
        self.lines = 0
        self.comments = 0
        self.headers = 0
        self.malformed = 0
        self.examples: list[str] = []
        # layout: None = not declared yet (the first header or data line fixes it); else
        # (has_seq, time_scale, has_bad)
        self._layout: tuple[bool, float, bool] | None = None
        # gyroscope fields: None = none (3K values); else (units with a gyroscope, accelerometer
        # positions, gyroscope positions, number of value fields)
        self._gyro = None
        self._gyro_all = (tuple([True] * self.k),) + _gyro_layout([True] * self.k)
        self._gyro_fixed = False   # whether gyroscope fields are decided (a header or the first data line)
        self._declared = layout is not None
        if layout is not None:
            if layout not in LAYOUTS:
                raise SourceError(f"unknown line layout '{layout}'; expected one of {', '.join(LAYOUTS)}")
            has_seq, has_bad = LAYOUTS[layout]
            self._layout = (has_seq, 1.0, has_bad)
        self._since = 0   # malformed lines since the last frame returned

    def reject(self, reason: str) -> None:
        self.malformed += 1
        self._since += 1
        if len(self.examples) < _MAX_EXAMPLES:
            self.examples.append(f"{self.source} line {self.lines}: {reason}")

    def _header(self, fields: list[str]) -> None:
        names = [f.strip() for f in fields]
        has_seq = bool(names) and names[0] == "seq"
        rest = names[1:] if has_seq else names
        has_bad = bool(rest) and rest[-1] == "bad"
        if has_bad:
            rest = rest[:-1]
        if not rest or rest[0] not in ("time", "time_ms", "time_s"):
            self.reject(f"header must start with [seq,]time or time_ms, got '{','.join(names[:3])[:40]}...'")
            return
        gyro = None
        if rest[1:] != self._unit_cols:
            has = [f"{u}_gx" in rest for u in self.model.unit_names]
            if any(has) and rest[1:] == recording_columns(self.model.unit_names, has)[1:]:
                gyro = (tuple(has),) + _gyro_layout(has)
            else:
                exp = ",".join(self._unit_cols[:3])
                self.reject(f"header columns {','.join(rest[1:4])[:40]}... do not match model '{self.model.name}' "
                            f"units (expected {exp},... in model order, each unit's _gx,_gy,_gz right after "
                            "its own columns if it has a gyroscope)")
                return
        if self._declared and (has_seq, has_bad) != self._layout[::2]:
            self.reject("header's columns differ from the declared --layout")
            return
        self.headers += 1
        self._layout = (has_seq, 1e-3 if rest[0] == "time_ms" else 1.0, has_bad)
        self._gyro = gyro
        self._gyro_fixed = True

    def parse(self, line) -> ParsedFrame | None:
        """One line (str or bytes, with or without the newline) -> a frame, or None (blank,
        comment, header or malformed; counted)."""
        if isinstance(line, (bytes, bytearray)):
            try:
                line = line.decode("ascii")
            except UnicodeDecodeError:
                self.lines += 1
                self.reject("not ASCII text (wrong baud rate?)")
                return None
        line = line.strip()
        if not line:
            return None
        self.lines += 1
        if line[0] == "#":
            self.comments += 1
            return None
        fields = line.split(",")
        first = fields[0].strip()
        if first and (first[0].isalpha() and first.lower() not in ("nan", "inf", "-inf")):
            self._header(fields)
            return None
        n = len(fields)
        nv = self.n_values
        if self._layout is not None:
            has_seq, scale, has_bad = self._layout
            gyro = self._gyro
            nf = nv if gyro is None else gyro[3]
            need = nf + 1 + has_seq + has_bad
            if (n != need and gyro is None and not self._gyro_fixed and nv
                    and n == 2 * nv + 1 + has_seq + has_bad):
                # a declared layout without a header: the first data line says whether every unit
                # sends its gyroscope too (6K values); it then holds for the lines after it
                gyro = self._gyro = self._gyro_all
                nf, need = 2 * nv, n
            self._gyro_fixed = True
            if n != need:
                self.reject(f"has {n} fields; the layout ({self._layout_name()}) needs {need}")
                return None
        else:
            scale = 1.0
            gyro, nf = None, nv
            if nv + 1 <= n <= nv + 3:
                pass
            elif 2 * nv + 1 <= n <= 2 * nv + 3 and nv:
                gyro, nf = self._gyro_all, 2 * nv
            else:
                self.reject(f"has {n} fields; expected {nv + 1} (t + 3 x {self.k} units), {nv + 2} (seq first) "
                            f"or {nv + 3} (and a bad mask last); with gyroscopes on every unit {2 * nv + 1}, "
                            f"{2 * nv + 2} or {2 * nv + 3}")
                return None
            has_seq, has_bad = n - nf >= 2, n - nf == 3
            self._layout = (has_seq, scale, has_bad)    # the first data line fixes the layout
            self._gyro = gyro
        i = 0
        seq = None
        try:
            if has_seq:
                seq = int(fields[0])
                i = 1
            t = float(fields[i]) * scale
        except ValueError:
            self.reject(f"sequence number or time '{','.join(fields[:i + 1])[:40]}' is not a number")
            return None
        if not math.isfinite(t) or abs(t) > MAX_TIME_S:
            self.reject(f"time '{fields[i].strip()[:24]}' is not a finite number of at most {MAX_TIME_S:g} s")
            return None
        if seq is not None and not 0 <= seq <= _SEQ_MAX:
            self.reject(f"sequence number '{fields[0].strip()[:24]}' is outside 0 to 2**63 - 1")
            return None
        vals = fields[i + 1:i + 1 + nf]
        try:
            try:
                values = list(map(float, vals))        # every field a number: the usual line, fast
            except ValueError:                        # an empty field (missing value), or not a number
                values = [float(v) if v.strip() else math.nan for v in vals]
        except ValueError:
            cols = self._unit_cols if gyro is None else recording_columns(self.model.unit_names, gyro[0])[1:]
            for c, v in enumerate(vals):
                try:
                    float(v) if v.strip() else None
                except ValueError:
                    self.reject(f"value '{v.strip()[:20]}' of column {cols[c]} is not a number")
                    return None
            return None  # pragma: no cover - unreachable
        # NaN compares False: a missing value stays missing.  min/max skip a NaN unless it comes first, and
        # then the comparison fails too: the exact test below runs only when the quick one is not passed
        if values and not (min(values) >= -MAX_VALUE and max(values) <= MAX_VALUE) \
                and any(abs(v) > MAX_VALUE for v in values):
            c = next(c for c, v in enumerate(values) if abs(v) > MAX_VALUE)
            self.reject(f"value '{vals[c].strip()[:24]}' is beyond +-{MAX_VALUE:g} (g or rad/s): a corrupt field")
            return None
        gyro_radps = None
        if gyro is not None:
            has, acc, gyr, _ = gyro
            gyro_radps = [math.nan] * nv
            it = iter(gyr)
            for k, h in enumerate(has):
                if h:
                    for a in range(3):
                        gyro_radps[3 * k + a] = values[next(it)]
            values = [values[j] for j in acc]
        bad = 0
        if has_bad:
            try:
                bad = int(fields[-1]) if fields[-1].strip() else 0
            except ValueError:
                self.reject(f"bad mask '{fields[-1].strip()[:24]}' is not an integer")
                return None
            if not 0 <= bad < (1 << self.k):
                self.reject(f"bad mask '{fields[-1].strip()[:24]}' is outside 0 to 2**{self.k} - 1 "
                            f"(one bit per unit, {self.k} units)")
                return None
        if _NUMERIC_LINE.fullmatch(line) is None:    # Python's int/float also take 1_5 and non-ASCII digits
            bad_char = next(ch for ch in line if _NUMERIC_LINE.fullmatch(ch) is None)
            self.reject(f"character {bad_char!r} is not part of a plain decimal number")
            return None
        frame = ParsedFrame(t, values, seq, bad, self._since, gyro_radps)
        self._since = 0
        return frame

    def _layout_name(self) -> str:
        has_seq, scale, has_bad = self._layout
        vals = ",values" if self._gyro is None else ",values with gyroscopes"
        return ("seq," if has_seq else "") + ("time_ms" if scale != 1.0 else "t") + vals + (",bad" if has_bad else "")

    def counts(self) -> dict:
        return {"lines": self.lines, "comments": self.comments, "headers": self.headers,
                "malformed": self.malformed, "malformed_examples": list(self.examples)}


def format_line(time_s: float, values_g, seq: int | None = None, bad_mask: int | None = None,
                gyro_radps=None, has_gyro=None) -> str:
    """One protocol line (what firmware would print), values in g with 5 decimals, NaN as empty.
    A bad mask needs a sequence number (the 3K + 3 layout).

    ``gyro_radps`` (optional, 3K values in rad/s): each unit's angular velocity, written with 6
    decimals right after that unit's readings, for the units in ``has_gyro`` (K booleans; default
    every unit; a mix needs the header line of :func:`header_line`)."""
    if bad_mask is not None and seq is None:
        raise SourceError("format_line: a bad mask needs a sequence number (layout seq,t,values,bad)")
    parts = [] if seq is None else [str(int(seq))]
    parts.append(f"{time_s:.6f}")
    if gyro_radps is None:
        parts.extend("" if v != v else f"{v:.5f}" for v in values_g)
    else:
        k = len(values_g) // 3
        has = [True] * k if has_gyro is None else list(has_gyro)
        for u in range(k):
            parts.extend("" if v != v else f"{v:.5f}" for v in values_g[3 * u:3 * u + 3])
            if has[u]:
                parts.extend("" if v != v else f"{v:.6f}" for v in gyro_radps[3 * u:3 * u + 3])
    if bad_mask is not None:
        parts.append(str(int(bad_mask)))
    return ",".join(parts)


def header_line(model: BodyModel, has_gyro=None, *, seq: bool = False, time_ms: bool = False,
                bad: bool = False) -> str:
    """The protocol header for ``model``: ``[seq,]time|time_ms,<unit>_x,_y,_z[,<unit>_gx,_gy,_gz],...[,bad]``,
    gyroscope columns for the units in ``has_gyro`` (K booleans; default none)."""
    cols = recording_columns(model.unit_names, has_gyro)
    cols[0] = "time_ms" if time_ms else "time"
    return ",".join((["seq"] if seq else []) + cols + (["bad"] if bad else []))
