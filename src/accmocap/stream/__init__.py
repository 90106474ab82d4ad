"""Streaming: live sources, the streaming runner, and pipeline state save/restore.

The capture pipeline is one code path for batch and streaming (``CapturePipeline.step``); this
stage feeds it from live sources frame by frame (or chunk by chunk), screens irregular input,
writes angles as they come and keeps the counts that make the summary balance.
See ``docs/streaming.md``; the line protocol is in ``docs/formats.md``.
"""

from .protocol import LineParser, format_line
from .runner import (STREAM_FLAG_NAMES, STREAM_GAP, STREAM_REJECTED_BEFORE, STREAM_UNIT_MISSING, AnglesCsvWriter,
                     StreamRunner, StreamSummary)
from .sources import (FileSource, Frames, LineSource, PipeSource, SerialSource, SimSource, Source, UDPSource,
                      open_source)
from ..io.state import StateError, load_state, save_state

__all__ = ["LineParser", "format_line", "StreamRunner", "StreamSummary", "AnglesCsvWriter", "STREAM_GAP",
           "STREAM_REJECTED_BEFORE", "STREAM_UNIT_MISSING", "STREAM_FLAG_NAMES", "Frames", "Source", "LineSource",
           "PipeSource", "SerialSource", "UDPSource", "FileSource", "SimSource", "open_source", "save_state",
           "load_state", "StateError"]
