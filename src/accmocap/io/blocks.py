"""Reading a recording CSV block by block, so that memory does not grow with the recording's length.

:func:`iter_recording_blocks` yields :class:`~accmocap.io.tables.Recording` blocks of at most
``block_rows`` rows with the checks of :func:`~accmocap.io.tables.read_recording_csv` (the header
against the model (gyroscope columns as :func:`~accmocap.io.tables.read_recording_csv` takes them),
every cell a plain finite number, time strictly increasing, also across blocks),
and the same error messages, naming the file, the line (the header is line 1) and the column.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Iterator

from ..errors import InputFileError, RecordingFormatError
from ..model.body import BodyModel
from .tables import Recording, _fast_parse, _slow_parse, check_reading_range, recording_from_rows, recording_layout

__all__ = ["iter_recording_blocks", "BLOCK_ROWS"]

BLOCK_ROWS = 131_072
"""Rows per block read by :func:`iter_recording_blocks` (about 25 MB of text for the ``arm`` preset;
peak memory of ``capture`` is a few blocks, whatever the recording's length:
``benchmarks/bench_memory.py``)."""


def iter_recording_blocks(path: str | Path, model: BodyModel, block_rows: int = BLOCK_ROWS) -> Iterator[Recording]:
    """Blocks of the recording CSV ``path`` (units matching ``model``), in order; see the module docstring.
    A file with a header and no data rows is an error, as in :func:`read_recording_csv`."""
    p = Path(path)
    what = "recording"
    if p.is_dir():
        raise InputFileError(f"{what} '{p}' is a folder, not a CSV file")
    try:
        fh = open(p, encoding="utf-8-sig")      # universal newlines: \r\n reads as \n, as read_text does
    except FileNotFoundError:
        raise InputFileError(f"{what} '{p}' does not exist") from None
    except OSError as exc:
        raise InputFileError(f"cannot read {what} '{p}': {exc}") from None
    with fh:
        try:
            first_line = fh.readline()
        except (OSError, UnicodeDecodeError) as exc:
            raise InputFileError(f"cannot read {what} '{p}': {exc}") from None
        first_line = first_line.rstrip("\r\n")
        if not first_line.strip():
            raise RecordingFormatError(f"{what} is empty; expected a header row and data rows", path=str(p))
        import csv
        header = [c.strip() for c in next(csv.reader([first_line]))]
        layout = recording_layout(header, model, str(p))
        ncol = len(header)
        line_no = 2            # file line of the next row read
        carried: list[str] = []   # blank lines at the end of the last block: an error unless the file ends
        last_t = None
        any_rows = False
        while True:
            try:
                new = list(itertools.islice(fh, block_rows))
            except (OSError, UnicodeDecodeError) as exc:
                raise InputFileError(f"cannot read {what} '{p}' near line {line_no}: {exc}") from None
            at_end = len(new) < block_rows
            lines = carried + new        # each line with its newline (the last one of the file may lack it)
            start_line = line_no - len(carried)
            line_no += len(new)
            carried = []
            while lines and not lines[-1].strip():
                carried.insert(0, lines.pop())
            if at_end:
                carried = []
            if not lines:
                if at_end:
                    break
                continue
            any_rows = True
            body = "".join(lines)
            if not body.endswith("\n"):
                body += "\n"
            del new, lines             # the text is held once, not twice, while it is parsed
            data = _fast_parse(body, ncol, False)
            if data is None:
                data = _slow_parse(body, header, str(p), False, first_line=start_line)
            del body                   # and not at all while the block is captured and the next one read
            check_reading_range(data, header, str(p), start_line)
            t = data[:, 0]
            if last_t is not None and not t[0] > last_t:
                raise RecordingFormatError(
                    f"time {float(t[0])!r} does not increase (previous row has {last_t!r}); time must increase "
                    "strictly; sort the rows or remove the repeated sample", path=str(p), row=start_line,
                    column="time")
            import numpy as np
            bad = np.nonzero(np.diff(t) <= 0)[0]
            if len(bad):
                i = int(bad[0])
                raise RecordingFormatError(
                    f"time {float(t[i + 1])!r} does not increase (previous row has {float(t[i])!r}); time must "
                    "increase strictly; sort the rows or remove the repeated sample", path=str(p),
                    row=start_line + i + 1, column="time")
            last_t = float(t[-1])
            yield recording_from_rows(data, layout, model)
            if at_end:
                break
        if not any_rows:
            raise RecordingFormatError(f"{what} has a header but no data rows", path=str(p))
