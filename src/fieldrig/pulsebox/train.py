"""The pulse train the controller sends into every camera's trigger-in.

Pulse ``n`` rises at ``epoch + n * period_us``. Its width codes one bit of a
maximal-length 20-bit LFSR sequence: ``width_us`` for 0, ``2 * width_us`` for 1.
Any 20 consecutive pulses therefore name their own position in a cycle of
2^20 - 1 pulses (17.5 min at 1 kHz), so cameras whose clocks differ by seconds
can match pulses without host clocks, and a missing or extra edge costs only the
windows that contain it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np

CODE_BITS = 20
CODE_PERIOD = (1 << CODE_BITS) - 1
_TAP = 17  # x^20 + x^17 + 1 is primitive: the sequence has the full period


@numba.njit(cache=True)
def _lfsr_sequence(n_bits: int, degree: int, tap: int) -> np.ndarray:
    bits = np.empty(n_bits, np.uint8)
    bits[:degree] = 0
    bits[0] = 1  # any nonzero seed
    for i in range(degree, n_bits):
        bits[i] = bits[i - degree] ^ bits[i - degree + tap]
    return bits


@lru_cache(maxsize=1)
def code_bits() -> np.ndarray:
    """The code: one bit per pulse, period CODE_PERIOD (read-only)."""
    bits = _lfsr_sequence(CODE_PERIOD, CODE_BITS, _TAP)
    bits.setflags(write=False)
    return bits


@lru_cache(maxsize=1)
def _window_index() -> np.ndarray:
    """Lookup: value of the 20-bit window starting at pulse n (MSB first) -> n."""
    bits = code_bits().astype(np.int64)
    padded = np.concatenate([bits, bits[: CODE_BITS - 1]])
    values = np.zeros(CODE_PERIOD, np.int64)
    for k in range(CODE_BITS):
        values = (values << 1) | padded[k : k + CODE_PERIOD]
    index = np.full(1 << CODE_BITS, -1, np.int64)
    index[values] = np.arange(CODE_PERIOD)
    return index


@dataclass(frozen=True)
class PulseTrain:
    """Timing of the controller's pulse train (master clock, microseconds from its epoch)."""

    period_us: int = 1000
    width_us: int = 100

    def widths(self, first: int, count: int) -> np.ndarray:
        """Widths in microseconds of pulses ``first .. first + count - 1``."""
        n = (np.arange(first, first + count) % CODE_PERIOD).astype(np.int64)
        return self.width_us * (1 + code_bits()[n].astype(np.int64))

    def rising_edges(self, first: int, count: int) -> np.ndarray:
        return (np.arange(first, first + count, dtype=np.int64)) * self.period_us

    def pulses_between(self, t0_us: float, t1_us: float) -> tuple[int, int]:
        """``(first, count)`` of the pulses that rise in ``[t0_us, t1_us)``."""
        first = max(0, int(np.ceil(t0_us / self.period_us)))
        last = int(np.ceil(t1_us / self.period_us))
        return first, max(0, last - first)

    def bits_from_widths(self, widths_us: np.ndarray) -> np.ndarray:
        """Observed widths to bits; -1 where a width is neither code (a glitch)."""
        w = np.asarray(widths_us, dtype=float) / self.width_us
        bits = np.full(len(w), -1, np.int8)
        bits[np.abs(w - 1.0) < 0.3] = 0
        bits[np.abs(w - 2.0) < 0.3] = 1
        return bits

    @staticmethod
    def identify(bits: np.ndarray) -> np.ndarray:
        """Pulse number (mod CODE_PERIOD) of each pulse that starts a clean 20-bit window.

        ``bits[i]`` are the bits of consecutive pulses; the result has one entry per
        ``i`` (``-1`` where the window starting at ``i`` contains a glitch or runs out).
        """
        bits = np.asarray(bits, dtype=np.int64)
        n = len(bits)
        out = np.full(n, -1, np.int64)
        if n < CODE_BITS:
            return out
        windows = n - CODE_BITS + 1
        values = np.zeros(windows, np.int64)
        bad = np.zeros(windows, bool)
        for k in range(CODE_BITS):
            b = bits[k : k + windows]
            bad |= b < 0
            values = (values << 1) | np.where(b < 0, 0, b)
        found = _window_index()[values]
        out[:windows] = np.where(bad, -1, found)
        return out
