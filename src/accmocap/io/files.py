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

from ..errors import InputFileError

__all__ = ["read_text_file", "replacing", "write_text_table"]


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
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".part")
    yield tmp
    os.replace(tmp, p)


def write_text_table(path: str | Path, header: str, data: np.ndarray, fmt, delimiter: str) -> Path:
    """Write ``header`` (text, ending in a newline) then ``data`` (N, C) with ``fmt`` (one format or
    one per column) and ``delimiter``; create the parent folder; replace the file atomically."""
    with replacing(path) as tmp, open(tmp, "w", newline="\n") as fh:
        fh.write(header)
        np.savetxt(fh, data, fmt=fmt, delimiter=delimiter)
    return Path(path)
