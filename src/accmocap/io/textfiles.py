"""Reading and writing whole text files, shared by the readers and writers of every format here.

* :func:`read_text_file`: the file's text, or an :class:`~accmocap.errors.InputFileError` that
  names the kind of file and its path (missing, unreadable, not text).
* :func:`write_text_table`: header text, then a numeric table (:func:`numpy.savetxt`), written to
  ``<name>.part`` and renamed over the target, so that a reader never sees half a file.  Lines end
  in ``\\n`` on every platform.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputFileError

__all__ = ["read_text_file", "write_text_table"]


def read_text_file(path: str | Path, what: str, encoding: str | None = None) -> str:
    """The text of ``path``; ``what`` names the kind of file in error messages (``"BVH file"``)."""
    p = Path(path)
    try:
        return p.read_text(encoding=encoding)
    except FileNotFoundError:
        raise InputFileError(f"{what} '{p}' does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"cannot read {what} '{p}': {exc}") from None


def write_text_table(path: str | Path, header: str, data: np.ndarray, fmt, delimiter: str) -> Path:
    """Write ``header`` (text, ending in a newline) then ``data`` (N, C) with ``fmt`` (one format or
    one per column) and ``delimiter``; create the parent folder; replace the file atomically."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".part")
    with open(tmp, "w", newline="\n") as fh:
        fh.write(header)
        np.savetxt(fh, data, fmt=fmt, delimiter=delimiter)
    tmp.replace(p)
    return p
