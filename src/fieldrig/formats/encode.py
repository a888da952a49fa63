"""EVT3 encoding: CD events and trigger edges to the words a Prophesee camera emits.

An EVT3 file cannot say how many 24-bit wraps (16.8 s each) came before its first
word, so the encoder takes times relative to the recording's epoch: the first time
written must be below 2**24 us; later times grow without bound (wraps are encoded).
Keep the absolute epoch in the recording's metadata.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np

from fieldrig.errors import FormatError
from fieldrig.events import TRIGGER_DTYPE, as_events
from fieldrig.formats import _encode_kernels as k
from fieldrig.formats.raw import format_header

EVT3_WRAP_US = 1 << 24
EVT3_WORD_DTYPE = np.dtype("<u2")


def _check_sorted(times: np.ndarray, what: str, after: int | None) -> None:
    if times.size == 0:
        return
    if after is not None and times[0] < after:
        raise FormatError(f"{what} are not time-sorted: {what}[0] at t={int(times[0])} us "
                          f"comes after t={after} us already encoded")
    if times[0] < 0:
        raise FormatError(f"{what}[0] has a negative time ({int(times[0])} us): "
                          "pass times relative to the recording epoch")
    backward = np.flatnonzero(np.diff(times) < 0)
    if backward.size:
        index = int(backward[0]) + 1
        raise FormatError(f"{what} are not time-sorted: {what}[{index}] at t={int(times[index])} us "
                          f"follows t={int(times[index - 1])} us")


def _check_range(values: np.ndarray, low: int, high: int, what: str) -> None:
    outside = np.flatnonzero((values < low) | (values >= high))
    if outside.size:
        index = int(outside[0])
        raise FormatError(f"{what}[{index}] = {int(values[index])} is outside [{low}, {high})")


class Evt3Encoder:
    """Streaming EVT3 encoder: ``encode`` chunk after chunk, concatenate the bytes.

    Chunks must follow each other in time; within a chunk events and triggers must be
    time-sorted. Events keep their order on decoding (triggers come out separately).
    """

    def __init__(self, width: int, height: int) -> None:
        if not (0 < width <= 2048 and 0 < height <= 2048):
            raise FormatError(f"EVT3 addresses are 11-bit: geometry {width}x{height} cannot be encoded")
        self.width = width
        self.height = height
        self._state = np.full(k.ENC_STATE_SIZE, -1, np.int64)
        self._last_time: int | None = None

    def header(self, entries: Mapping[str, str] | None = None) -> bytes:
        """The ``%`` header for this encoder's geometry, ending with ``% end``."""
        return format_header("EVT3", self.width, self.height, entries)

    def encode(self, events: np.ndarray, triggers: np.ndarray | None = None) -> bytes:
        """EVT3 words for ``events`` (CD dtype) and ``triggers`` (trigger dtype)."""
        events = as_events(events)
        if triggers is None:
            triggers = np.empty(0, TRIGGER_DTYPE)
        ts, trigger_ts = events["t"], triggers["t"]
        _check_sorted(ts, "events", self._last_time)
        _check_sorted(trigger_ts, "triggers", self._last_time)
        _check_range(events["x"], 0, self.width, "events x")
        _check_range(events["y"], 0, self.height, "events y")
        _check_range(events["p"], 0, 2, "events p")
        _check_range(triggers["p"], 0, 2, "triggers p")
        _check_range(triggers["id"], 0, 16, "triggers id")
        if events.size == 0 and triggers.size == 0:
            return b""
        first = min(int(times[0]) for times in (ts, trigger_ts) if times.size)
        last = max(int(times[-1]) for times in (ts, trigger_ts) if times.size)
        if self._state[k.ENC_TIME_HIGH] < 0 and first >= EVT3_WRAP_US:
            raise FormatError(
                f"first time {first} us is past the 24-bit EVT3 clock (2**24 us): an EVT3 file "
                "cannot tell how many wraps precede it; pass times relative to the recording epoch")
        start_high = max(int(self._state[k.ENC_TIME_HIGH]), first >> 12)
        gap_words = ((last >> 12) - start_high) // k.TIME_HIGH_MAX_STEP
        out = np.empty(4 * (events.size + triggers.size) + gap_words + 4, EVT3_WORD_DTYPE)
        n_words = k.evt3_encode(events["x"], events["y"], events["p"], ts,
                                triggers["p"], trigger_ts, triggers["id"],
                                self.width, self._state, out)
        self._last_time = last
        return out[:n_words].tobytes()


def write_evt3(path: str | os.PathLike, events: np.ndarray, triggers: np.ndarray | None = None,
               *, width: int, height: int, entries: Mapping[str, str] | None = None) -> None:
    """Write an EVT3 .raw file: header (``% format EVT3;height=..;width=..``, ``% end``) and words.

    Times are microseconds relative to the recording epoch (see the module docstring).
    """
    encoder = Evt3Encoder(width, height)
    words = encoder.encode(events, triggers)
    with open(path, "wb") as f:
        f.write(encoder.header(entries))
        f.write(words)
