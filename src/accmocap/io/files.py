"""Reading whole files and writing them atomically, shared by every format's reader and writer.

* :func:`read_text_file`: the file's text, or an :class:`~accmocap.errors.InputFileError` that
  names the kind of file and its path (missing, unreadable, not text).
* :func:`replacing`: a context that hands out ``<name>.part`` to write and renames it over the
  target when the block ends without an error, so that a reader (or a restarted batch) never sees
  half a file.
* :func:`write_text_table`: header text, then a numeric table (:func:`numpy.savetxt`), written
  through :func:`replacing`.  Lines end in ``\\n`` on every platform.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..errors import AccmocapError, InputFileError, OutputFileError

__all__ = ["read_text_file", "replacing", "write_text_table", "make_output_dir", "output_error"]


def output_error(path: str | Path, exc: OSError, what: str = "write") -> OutputFileError:
    """An :class:`OutputFileError` for an ``OSError`` met writing ``path``, saying why and what to do."""
    p = Path(path)
    reason = exc.strerror or str(exc)
    if isinstance(exc, (FileExistsError, NotADirectoryError)):
        blocker = next((a for a in [p, *p.parents] if a.exists() and not a.is_dir()), None)
        if blocker is not None:
            reason = f"'{blocker}' is a file, not a folder"
    elif isinstance(exc, PermissionError):
        reason = "permission denied (a read-only folder?)"
    return OutputFileError(f"cannot {what} '{p}': {reason}; choose another output location")


def make_output_dir(path: str | Path) -> Path:
    """Create the output folder ``path`` (and its parents), or an :class:`OutputFileError` saying why not."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise output_error(p, exc, "create the folder") from None
    if not p.is_dir():
        raise OutputFileError(f"cannot use '{p}' as the output folder: it is a file")
    return p


def read_text_file(path: str | Path, what: str, encoding: str | None = None) -> str:
    """The text of ``path``; ``what`` names the kind of file in error messages (``"BVH file"``)."""
    p = Path(path)
    try:
        return p.read_text(encoding=encoding)
    except FileNotFoundError:
        raise InputFileError(f"{what} '{p}' does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"cannot read {what} '{p}': {exc}") from None


@contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """``with replacing(p) as tmp:`` write ``tmp`` (``p`` + ``.part``, parent folder created); at the
    end of the block ``tmp`` replaces ``p`` in one rename.  After an error ``p`` is left as it was."""
    p = Path(path)
    make_output_dir(p.parent)
    if p.is_dir():
        raise OutputFileError(f"cannot write '{p}': it is a folder; give a file name")
    tmp = p.with_name(p.name + ".part")
    try:
        yield tmp
        os.replace(tmp, p)
    except BaseException as exc:
        try:
            tmp.unlink(missing_ok=True)     # no half-written .part left behind, whatever stopped the writing
        except OSError:
            pass
        if isinstance(exc, AccmocapError) or not isinstance(exc, OSError):   # e.g. an input error met while writing
            raise
        raise output_error(p, exc) from None


def write_text_table(path: str | Path, header: str, data: np.ndarray, fmt, delimiter: str) -> Path:
    """Write ``header`` (text, ending in a newline) then ``data`` (N, C) with ``fmt`` (one format or
    one per column) and ``delimiter``; create the parent folder; replace the file atomically."""
    with replacing(path) as tmp, open(tmp, "w", newline="\n") as fh:
        fh.write(header)
        np.savetxt(fh, data, fmt=fmt, delimiter=delimiter)
    return Path(path)
