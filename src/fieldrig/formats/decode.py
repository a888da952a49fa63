"""Streaming EVT3 and EVT2 decoders: bytes in, CD events and trigger edges out.

A decoder carries its whole state (clock, row, vector base, a partial word or an
incomplete counter sequence, byte offset) between calls, so a file or a camera's
packets can be fed in chunks of any size, split anywhere, and decode to exactly
what the whole stream decodes to. The word loops are the numba kernels of
``_kernels.py``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from fieldrig.errors import FormatError
from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE
from fieldrig.formats import _kernels as k

ERC_COUNTER_DTYPE = np.dtype([("t", "<i8"), ("count", "<i8"), ("output", "?")])
"""Event-rate controller counters: time (us), CD events counted, and whether the
count is of the events the controller let out (True) or of those coming in (False)."""

DEFAULT_TIME_TOLERANCE_US = 1000
"""How far a time word may step back before it is a format error. Real sensors step
back by a few microseconds (an 11 us step in the Gen4.1 sample); those are kept."""

ADDRESS_LIMIT = 2048
"""Coordinates are 11-bit: the sensor bound used when the geometry is unknown."""

_SKIP_NAMES = {
    k.STAT_UNKNOWN_WORDS: "unknown_words",
    k.STAT_OUTSIDE_EVENTS: "outside_sensor_events",
    k.STAT_TIME_BACKWARD_WORDS: "time_backward_words",
    k.STAT_BROKEN_COUNTER_WORDS: "broken_counter_words",
    k.STAT_EM_EVENTS: "em_events",
    k.STAT_ROWLESS_EVENTS: "rowless_events",
    k.STAT_WORDS_BEFORE_TIME_HIGH: "words_before_time_high",
    k.STAT_SYSTEM_WORDS: "system_words",
}


class RawDecodeError(FormatError):
    """Bytes that break the format, located by source and byte offset."""

    def __init__(self, source: str, offset: int, reason: str, word: str | None = None) -> None:
        self.source = source
        self.offset = offset
        self.reason = reason
        self.word = word
        where = f"{source}: byte offset {offset}"
        super().__init__(f"{where}: {reason}" + (f" (word {word})" if word else ""))


def _as_bytes_array(chunk: bytes | bytearray | memoryview | np.ndarray) -> np.ndarray:
    if isinstance(chunk, np.ndarray):
        return np.ascontiguousarray(chunk).reshape(-1).view(np.uint8)
    return np.frombuffer(chunk, np.uint8)


class _StreamDecoder(ABC):
    """What both formats share: chunk joining, output allocation, errors, counts."""

    format_name: ClassVar[str]
    word_dtype: ClassVar[np.dtype]
    state_size: ClassVar[int]

    def __init__(
        self,
        width: int | None = None,
        height: int | None = None,
        *,
        strict: bool = True,
        time_tolerance_us: int = DEFAULT_TIME_TOLERANCE_US,
        source: str = "<stream>",
        byte_offset: int = 0,
    ) -> None:
        self.width = width
        self.height = height
        self.strict = strict
        self.time_tolerance_us = int(time_tolerance_us)
        self.source = source
        self.byte_offset = byte_offset
        """Source offset of the next byte ``decode`` will receive."""
        self._state = np.zeros(self.state_size, np.int64)
        self._stats = np.zeros(k.STAT_SIZE, np.int64)
        self._pending = np.empty(0, np.uint8)
        self._truncated_bytes = 0
        self._counters: list[np.ndarray] = []

    @property
    def word_bytes(self) -> int:
        return self.word_dtype.itemsize

    @property
    def _geometry(self) -> tuple[int, int]:
        return (self.width or ADDRESS_LIMIT, self.height or ADDRESS_LIMIT)

    @property
    def skipped(self) -> dict[str, int]:
        """Counts of what was dropped so far, by reason (errors only in lenient mode).

        ``em_events``, ``rowless_events``, ``words_before_time_high`` and
        ``system_words`` are dropped as OpenEB drops them, in either mode.
        """
        counts = {name: int(self._stats[index]) for index, name in _SKIP_NAMES.items()}
        counts["truncated_bytes"] = self._truncated_bytes
        return counts

    def pop_counters(self) -> np.ndarray:
        """The event-rate counters decoded since the last call (ERC_COUNTER_DTYPE)."""
        counters = (np.concatenate(self._counters) if self._counters
                    else np.empty(0, ERC_COUNTER_DTYPE))
        self._counters = []
        return counters

    def decode(self, chunk: bytes | bytearray | memoryview | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Decode the next chunk of the stream into (events, triggers).

        Bytes that do not complete a word or a multi-word sequence are kept for
        the next call. Raises ``RawDecodeError`` on bad bytes in strict mode.
        """
        data = _as_bytes_array(chunk)
        data_start = self.byte_offset - self._pending.size
        self.byte_offset += data.size
        if self._pending.size:
            data = np.concatenate([self._pending, data])
        n_words = data.size // self.word_bytes
        words = data[: n_words * self.word_bytes].view(self.word_dtype)
        events, triggers, consumed = self._decode_words(words, data_start)
        self._pending = data[consumed * self.word_bytes:].copy()
        return events, triggers

    def finish(self) -> None:
        """End of stream: bytes still pending are a truncation (an error in strict mode)."""
        if not self._pending.size:
            return
        offset = self.byte_offset - self._pending.size
        if self.strict:
            what = ("a partial word" if self._pending.size < self.word_bytes
                    else "an event-rate counter without its CONTINUED words")
            raise RawDecodeError(self.source, offset,
                                 f"stream ends inside {what} ({self._pending.size} bytes left)")
        self._truncated_bytes += int(self._pending.size)
        self._pending = np.empty(0, np.uint8)

    def _raise(self, error: int, words: np.ndarray, index: int, data_start: int) -> None:
        word = int(words[index])
        width, height = self._geometry
        reasons = {
            k.ERROR_UNKNOWN_WORD: f"unknown {self.format_name} word type 0x{word >> (self.word_bytes * 8 - 4):x}",
            k.ERROR_X_OUTSIDE: f"event x outside the {width}x{height} sensor",
            k.ERROR_Y_OUTSIDE: f"event row outside the {width}x{height} sensor",
            k.ERROR_TIME_BACKWARD: f"time steps back by more than {self.time_tolerance_us} us",
            k.ERROR_BROKEN_COUNTER: "event-rate counter not followed by its CONTINUED words",
        }
        raise RawDecodeError(self.source, data_start + index * self.word_bytes, reasons[error],
                             f"0x{word:0{self.word_bytes * 2}x}")

    def _decode_words(self, words: np.ndarray, data_start: int) -> tuple[np.ndarray, np.ndarray, int]:
        """Decode whole words; returns (events, triggers, words consumed).

        Outputs are sized from an estimate; should one fill up, the rest of the
        words are decoded into outputs sized by an exact count and joined.
        """
        parts = []
        position = 0
        exact = False
        while True:
            rest = words[position:]
            events, triggers, counters = (np.empty(n, dtype) for n, dtype in zip(
                self._capacities(rest, exact), (EVENT_DTYPE, TRIGGER_DTYPE, ERC_COUNTER_DTYPE),
                strict=True))
            n_events, n_triggers, n_counters, stop, status = self._run_kernel(
                rest, events, triggers, counters)
            if status > 0:
                self._raise(status, rest, stop, data_start + position * self.word_bytes)
            parts.append((events[:n_events], triggers[:n_triggers], counters[:n_counters]))
            position += stop
            if status != k.OUTPUT_FULL:
                break
            exact = True
        if len(parts) == 1:
            events, triggers, counters = parts[0]
        else:
            events, triggers, counters = (np.concatenate(column) for column in zip(*parts, strict=True))
        if counters.size:
            self._counters.append(counters)
        return events, triggers, position

    @abstractmethod
    def _capacities(self, words: np.ndarray, exact: bool) -> tuple[int, int, int]:
        """Output sizes (events, triggers, counters): estimated, or enough for sure."""

    @abstractmethod
    def _run_kernel(self, words: np.ndarray, events: np.ndarray, triggers: np.ndarray,
                    counters: np.ndarray) -> tuple[int, int, int, int, int]:
        """The format's kernel: (n_events, n_triggers, n_counters, stop, status)."""


SAMPLE_WORDS = 1 << 16
"""Words counted exactly to estimate the output sizes of a larger chunk."""


def _estimate(sample_counts: tuple[int, ...], sample_size: int, n_words: int) -> list[int]:
    """Scale counts over the first ``sample_size`` words to ``n_words``, with a margin."""
    scale = n_words / max(sample_size, 1)
    return [int(count * scale * 1.25) + 64 for count in sample_counts]


class Evt3Decoder(_StreamDecoder):
    """Streaming EVT 3.0 decoder with OpenEB's semantics (docs/formats.md)."""

    format_name = "EVT3"
    word_dtype = np.dtype("<u2")
    state_size = k.E3_STATE_SIZE

    def _capacities(self, words: np.ndarray, exact: bool) -> tuple[int, int, int]:
        if exact or words.size <= SAMPLE_WORDS:
            n_events, n_triggers, n_counters = k.evt3_bounds(words, k.VECT_COUNTS)
            return n_events + k.MAX_EVENTS_PER_WORD, n_triggers, n_counters
        sample = k.evt3_bounds(words[:SAMPLE_WORDS], k.VECT_COUNTS)
        n_events, n_triggers, n_counters = _estimate(sample, SAMPLE_WORDS, words.size)
        return (min(n_events, k.MAX_EVENTS_PER_WORD * (words.size + 1)), n_triggers, n_counters)

    def _run_kernel(self, words: np.ndarray, events: np.ndarray, triggers: np.ndarray,
                    counters: np.ndarray) -> tuple[int, int, int, int, int]:
        width, height = self._geometry
        return k.evt3_decode(words, self._state, self._stats, width, height,
                             self.time_tolerance_us, self.strict, k.VECT_COUNTS,
                             events, triggers, counters)


class Evt2Decoder(_StreamDecoder):
    """Streaming EVT 2.0 decoder with OpenEB's semantics (docs/formats.md)."""

    format_name = "EVT2"
    word_dtype = np.dtype("<u4")
    state_size = k.E2_STATE_SIZE

    def _capacities(self, words: np.ndarray, exact: bool) -> tuple[int, int, int]:
        # One event at most per word; only trigger edges need a count.
        if exact or words.size <= SAMPLE_WORDS:
            return words.size, int(np.count_nonzero((words >> 28) == 0xA)), 0
        sample = (int(np.count_nonzero((words[:SAMPLE_WORDS] >> 28) == 0xA)),)
        return words.size, _estimate(sample, SAMPLE_WORDS, words.size)[0], 0

    def _run_kernel(self, words: np.ndarray, events: np.ndarray, triggers: np.ndarray,
                    counters: np.ndarray) -> tuple[int, int, int, int, int]:
        width, height = self._geometry
        n_events, n_triggers, stop, status = k.evt2_decode(
            words, self._state, self._stats, width, height, self.time_tolerance_us, self.strict,
            events, triggers)
        return n_events, n_triggers, 0, stop, status
