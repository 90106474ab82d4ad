"""A progress bar for long batch work (tqdm, on stderr, only on a terminal)."""

from __future__ import annotations

import sys

from tqdm import tqdm

from ..capture.pipeline import BLOCK_FRAMES


def run_with_progress(pipeline, recording, chunk_frames: int = BLOCK_FRAMES):
    """``pipeline.run`` in chunks (same result) with a progress bar when stderr is a terminal."""
    n = len(recording)
    with tqdm(total=n, unit="frame", desc="capture", disable=not sys.stderr.isatty() or n < 50000,
              file=sys.stderr, leave=False) as bar:
        return pipeline.run(recording, chunk_size=chunk_frames, progress=bar.update)


def progress_bar():
    """A tqdm bar of frames on stderr (shown only on a terminal, after the first seconds); its ``update(n)``
    is the ``progress`` callback of :func:`accmocap.capture.capture_files`."""
    return tqdm(total=None, unit="frame", desc="capture", disable=not sys.stderr.isatty(), file=sys.stderr,
                leave=False, delay=2.0)
