"""The bit-flag families of accmocap, as :class:`enum.IntFlag`, and one counter for all of them.

Three families, each written as an integer column of the angles table (docs/formats.md):

* :class:`Flag` -- ``<joint>_flags``, per joint and sample, set by the capture methods;
* :class:`Status` -- ``<unit>_status``, per unit and sample, set by the pipeline before the method;
* :class:`StreamFlag` -- ``stream_flags``, per written row of a live stream, set by the runner.

The values are part of the file formats and never change.  The older module constants
(``FLAG_SINGULAR``, ``STATUS_MISSING``, ``STREAM_GAP``, ...) are the members themselves, still
importable from here and from their old modules (``accmocap.angles``, ``accmocap.capture``,
``accmocap.stream``).  A new bit goes into its family here; the counts and names follow.
"""

from __future__ import annotations

import enum

import numpy as np

__all__ = ["Flag", "Status", "StreamFlag", "flag_names", "FlagCounter",
           "FLAG_SINGULAR", "FLAG_AMBIGUOUS", "FLAG_OUT_OF_LIMITS", "FLAG_UNIT_EXCLUDED", "FLAG_NO_DATA",
           "FLAG_MOTION", "FLAG_RESET", "FLAG_DISAGREE", "FLAG_DRIFT", "FLAG_NAMES", "STATUS_OK", "STATUS_SATURATED", "STATUS_MISSING", "STATUS_FLAGGED", "STATUS_IMPLAUSIBLE",
           "STREAM_GAP", "STREAM_REJECTED_BEFORE", "STREAM_UNIT_MISSING", "STREAM_FLAG_NAMES"]


class Flag(enum.IntFlag):
    """Per joint and sample (``<joint>_flags``)."""

    SINGULAR = 1        # near a singular pose: an angle is poorly determined
    AMBIGUOUS = 2       # two solutions within the limits; chosen by continuity
    OUT_OF_LIMITS = 4   # no solution within the limits; the nearest was taken
    UNIT_EXCLUDED = 8   # at least one unit on the segment was left out for this sample
    NO_DATA = 16        # no usable unit: the previous angles are held
    MOTION = 32         # |reading| far from 1 g: motion acceleration violates the gravity-only assumption
    RESET = 64          # the model-based filter lost lock and restarted from the closed-form solution here
    DISAGREE = 128      # the model-based filter and the closed-form monitor disagree beyond their joint sd
    DRIFT = 256         # (imu) a DOF integrated from gyroscopes (about the vertical) has an sd above its bound


class Status(enum.IntFlag):
    """Per unit and sample (``<unit>_status``); 0 is a good sample."""

    OK = 0
    SATURATED = 1       # an axis at (or beyond) the unit's range
    MISSING = 2         # a value is missing (NaN)
    FLAGGED = 4         # the source flagged the sample bad
    IMPLAUSIBLE = 8     # a reading no body can produce: |f| beyond the pipeline's plausible_g (a spike, 1e300)


class StreamFlag(enum.IntFlag):
    """Per written row of a live stream (``stream_flags``)."""

    GAP = 1             # frames were lost just before this one (see stream_missed)
    REJECTED_BEFORE = 2  # input was rejected (malformed, repeated or out of order) since the previous row
    UNIT_MISSING = 4    # at least one unit sent no (or NaN) values for this frame


def _bits(family: type[enum.IntFlag]) -> list[enum.IntFlag]:
    """The single-bit members of a family, in definition order (``OK = 0`` is no bit)."""
    return [m for m in family.__members__.values() if m.value and (m.value & (m.value - 1)) == 0]


def flag_names(family: type[enum.IntFlag]) -> dict[int, str]:
    """bit value -> lower-case name, in definition order (the keys of the summaries)."""
    return {int(m.value): m.name.lower() for m in _bits(family)}


FLAG_SINGULAR = Flag.SINGULAR
FLAG_AMBIGUOUS = Flag.AMBIGUOUS
FLAG_OUT_OF_LIMITS = Flag.OUT_OF_LIMITS
FLAG_UNIT_EXCLUDED = Flag.UNIT_EXCLUDED
FLAG_NO_DATA = Flag.NO_DATA
FLAG_MOTION = Flag.MOTION
FLAG_RESET = Flag.RESET
FLAG_DISAGREE = Flag.DISAGREE
FLAG_DRIFT = Flag.DRIFT
FLAG_NAMES = flag_names(Flag)

STATUS_OK = Status.OK
STATUS_SATURATED = Status.SATURATED
STATUS_MISSING = Status.MISSING
STATUS_FLAGGED = Status.FLAGGED
STATUS_IMPLAUSIBLE = Status.IMPLAUSIBLE

STREAM_GAP = StreamFlag.GAP
STREAM_REJECTED_BEFORE = StreamFlag.REJECTED_BEFORE
STREAM_UNIT_MISSING = StreamFlag.UNIT_MISSING
STREAM_FLAG_NAMES = flag_names(StreamFlag)


class FlagCounter:
    """How many samples of each flag column have each bit of its family set, over any number of chunks.

    ``columns``: column name -> family, e.g. ``{"elbow_flags": Flag, "forearm_a_status": Status}``.
    :meth:`add` takes a chunk's columns (name -> (N,) int array; columns not listed are ignored);
    :meth:`counts` returns ``{column: {bit name: count}}``.  Chunks are kept and counted together
    when many have come (or at :meth:`counts`), so a stream of one-frame chunks does not pay one
    count per chunk.  The capture summary and the stream runner both count with this class.
    """

    def __init__(self, columns: dict[str, type[enum.IntFlag]], *, batch: int = 256):
        self.columns = dict(columns)
        self._names = {c: flag_names(f) for c, f in self.columns.items()}
        self._totals = {c: np.zeros(len(n), np.int64) for c, n in self._names.items()}
        self._bits = {c: np.array(list(n), np.int64) for c, n in self._names.items()}
        self._pending: list[dict] = []
        self._batch = int(batch)
        self.seen: set[str] = set()
        """The columns that some chunk had."""

    def add(self, chunk: dict) -> None:
        got = {c: np.asarray(chunk[c]) for c in self.columns if c in chunk}
        self.seen.update(got)
        self._pending.append(got)
        if len(self._pending) >= self._batch:
            self._flush()

    def _flush(self) -> None:
        pending, self._pending = self._pending, []
        for c, bits in self._bits.items():
            parts = [p[c].ravel() for p in pending if c in p]
            if not parts or not len(bits):
                continue
            x = np.concatenate(parts).astype(np.int64)
            # a flag column takes few distinct values: count each value once, then its bits
            values, times = np.unique(x, return_counts=True)
            self._totals[c] += ((values[:, None] & bits[None, :]) != 0).astype(np.int64).T @ times

    def counts(self) -> dict[str, dict[str, int]]:
        self._flush()
        return {c: {name: int(n) for name, n in zip(self._names[c].values(), self._totals[c])}
                for c in self.columns}
