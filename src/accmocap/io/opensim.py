"""OpenSim motion files: ``.mot`` and ``.sto`` (Storage, ``version=1``), angles in degrees.

Header, as OpenSim's ``Storage`` reads it::

    <name>
    version=1
    nRows=<N>
    nColumns=<1 + columns>      (time counts)
    inDegrees=yes
    endheader
    time<TAB>shoulder_1<TAB>...

then one tab-separated row per sample.  ``.mot`` holds time and the joint angles; ``.sto`` also
the standard deviations (``<dof>_sd``, degrees) when the table has them.  Column names are the
model's DOF names (``<joint>_<k>``), or an OpenSim model's coordinate names through a mapping
file (``names``, :mod:`accmocap.io.osim_names`).  NaN angles are written as ``NaN`` (OpenSim
reads it) with a warning.  OpenSim's own ``TimeSeriesTable`` and ``Storage`` read every file this
writes (``tests/test_opensim_files.py``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import AccmocapWarning, RecordingFormatError, warn
from .files import write_text_table
from .mot import read_mot
from .osim_names import OsimNames
from .tables import AnglesTable

__all__ = ["write_opensim", "read_opensim", "read_opensim_angles"]


def write_opensim(path: str | Path, table: AnglesTable, *, kind: str | None = None, name: str | None = None,
                  decimals: int = 8, names: OsimNames | None = None) -> Path:
    """Write ``table`` as an OpenSim ``.mot`` or ``.sto`` (``kind``; default from the suffix).

    ``names``: accmocap DOF -> OpenSim coordinate (and sign); DOFs it leaves out keep their names
    (a warning lists them).  Time must increase strictly as written (``decimals`` digits).
    """
    p = Path(path)
    kind = (kind or p.suffix.lstrip(".")).lower()
    if kind not in ("mot", "sto"):
        raise RecordingFormatError(f"OpenSim kind must be 'mot' or 'sto', got '{kind}'", path=str(p))
    dofs = list(table.dof_names)
    sign = np.ones(len(dofs))
    labels = dofs
    if names is not None:
        names.check_against(dof_names=dofs)
        labels = [names.coordinate(d)[0] for d in dofs]
        sign = np.array([names.coordinate(d)[1] for d in dofs])
        unmapped = [d for d in dofs if d not in names.coordinates]
        if unmapped:
            warn(f"{p.name}: {len(unmapped)} DOF(s) not in the mapping file {names.source} keep accmocap's names: "
                 f"{', '.join(unmapped)}", AccmocapWarning)
    time_s = np.asarray(table.time_s, float)
    t_written = np.round(time_s, decimals)
    bad = np.nonzero(~(np.diff(t_written) > 0))[0]
    if len(bad):
        k = int(bad[0])
        raise RecordingFormatError(
            f"time {time_s[k + 1]!r} s does not increase strictly after {time_s[k]!r} s as written with {decimals} "
            "decimals; OpenSim needs strictly increasing time: remove the repeated sample or pass more decimals",
            path=str(p), row=k + 1)
    cols = ["time"] + labels
    parts = [time_s[:, None], np.degrees(table.q_rad) * sign]
    if kind == "sto" and table.sd_rad is not None:
        cols += [f"{d}_sd" for d in labels]
        parts.append(np.degrees(table.sd_rad))
    data = np.hstack(parts)
    nan = int(np.isnan(data[:, 1:1 + len(table.dof_names)]).sum())
    if nan:
        warn(f"{nan} NaN angle samples written as NaN in {p.name}; OpenSim tools may need them filled",
             AccmocapWarning)
    header = [name or p.stem, "version=1", f"nRows={data.shape[0]}", f"nColumns={data.shape[1]}",
              "inDegrees=yes", "endheader", "\t".join(cols)]
    return write_text_table(p, "\n".join(header) + "\n", data, f"%.{decimals}f", "\t")


def read_opensim(path: str | Path) -> tuple[dict[str, str], list[str], np.ndarray]:
    """Read an OpenSim ``.mot``/``.sto`` (version 1, or the older SIMM header): ``(header, columns, data)``.

    ``header`` maps ``key -> value`` for the ``key=value`` lines before ``endheader`` (the first
    line, the file's name, is ``header["name"]``); ``columns`` starts with ``time``; ``data`` (N, C)
    holds the values as written.  The parsing and its checks (``nRows``/``nColumns``, numeric rows,
    increasing time) are :func:`accmocap.io.mot.read_mot`'s.
    """
    # in_degrees=True only stops read_mot's degrees/radians detection (and its warning): the values
    # come back as written, and read_opensim_angles decides the unit from the header
    mot = read_mot(path, in_degrees=True)
    return dict(mot.header), ["time"] + list(mot.columns), np.column_stack([mot.time_s, mot.values])


def read_opensim_angles(path: str | Path, dof_names: list[str] | None = None) -> AnglesTable:
    """An :class:`AnglesTable` (radians) from a ``.mot``/``.sto`` with a ``time`` column.

    ``dof_names``: the columns to take (default: every column except ``time`` and ``*_sd``).
    """
    header, cols, data = read_opensim(path)        # read_mot checks that the first column is time
    names = dof_names or [c for c in cols[1:] if not c.endswith("_sd")]
    missing = [d for d in names if d not in cols]
    if missing:
        raise RecordingFormatError(f"columns {', '.join(missing)} are missing (has {', '.join(cols)})", path=str(path))
    deg = header.get("inDegrees", "yes").lower() == "yes"
    conv = np.radians if deg else (lambda x: x)
    q = conv(data[:, [cols.index(d) for d in names]])
    sd = None
    if all(f"{d}_sd" in cols for d in names):
        sd = conv(data[:, [cols.index(f"{d}_sd") for d in names]])
    return AnglesTable(data[:, 0], q, list(names), sd)
