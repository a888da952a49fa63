"""Number the pulses of the controller's train in one camera's trigger edges.

The train's widths carry a 20-bit LFSR code (fieldrig.pulsebox.train), so every
pulse can be named from the camera's own edges, without any host clock:
edges -> (rising time, width) pairs -> pulses placed on the period grid (glitches
and extra edges rejected, missing pulses left as holes) -> bits -> pulse numbers
from clean 20-bit windows -> one number per grid slot, checked against the code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldrig.pulsebox.train import CODE_PERIOD, PulseTrain, code_bits
from fieldrig.sync._kernels import assign_slots

EVT3_WRAP_US = 1 << 24
"""EVT3 time wraps every 2^24 us; decoders unwrap it, but a jump back this big means one did not."""
GRID_TOLERANCE = 0.1
"""An edge further than this fraction of a period from the grid is not a pulse."""
MAX_GAP_PULSES = 200
"""Across a longer hole in the edges the pulse code, not the period count, numbers pulses.

At 1 ms and 2 x 50 ppm of relative drift, 200 periods drift by 20 us: far inside tolerance.
"""


@dataclass(frozen=True)
class NumberedPulses:
    """One camera's pulses that could be named: pulse number and local rising time."""

    number: np.ndarray
    """Pulse number, increasing; unwrapped past the code's period of 2^20 - 1 pulses."""
    t_local: np.ndarray
    """Rising-edge time in the camera's local clock (us, wrap-corrected)."""
    edges: int
    """Trigger edges on the channel."""
    rising: int
    rejected: int
    """Rising edges that are not a pulse of the train (bad width, off the grid, wrong bit)."""
    missing: int
    """Pulses absent between the first and last named pulse."""
    wrap_corrections: int
    unnamed_segments: int
    """Stretches of edges in which no 20 clean consecutive pulses could be read."""


def unwrap_time(t: np.ndarray) -> tuple[np.ndarray, int]:
    """Undo EVT3 24-bit wraps that a decoder left in: ``(t, number of wraps added)``."""
    t = np.asarray(t, dtype=np.int64)
    if len(t) < 2:
        return t, 0
    jumps = np.diff(t) < -(EVT3_WRAP_US // 2)
    if not jumps.any():
        return t, 0
    wraps = np.concatenate([[0], np.cumsum(jumps)])
    return t + wraps * EVT3_WRAP_US, int(jumps.sum())


def rising_widths(triggers: np.ndarray, channel: int) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Rising-edge times and pulse widths (-1 where the next edge is not a fall).

    Returns ``(t_rise, width, edges on the channel, wrap corrections)``.
    """
    edges = triggers[triggers["id"] == channel]
    t, wraps = unwrap_time(edges["t"])
    order = np.argsort(t, kind="stable")
    t, p = t[order], edges["p"][order]
    rise = np.flatnonzero(p == 1)
    width = np.full(len(rise), -1, np.int64)
    has_next = rise + 1 < len(t)
    nxt = rise[has_next] + 1
    falls = p[nxt] == 0
    width[np.flatnonzero(has_next)[falls]] = t[nxt[falls]] - t[rise[has_next][falls]]
    return t[rise], width, len(t), wraps


def number_pulses(triggers: np.ndarray, train: PulseTrain, channel: int = 0) -> NumberedPulses:
    """Name every pulse of the train that this camera's edges show clearly."""
    t_rise, width, n_edges, wraps = rising_widths(triggers, channel)
    bits = train.bits_from_widths(width)
    good = bits >= 0
    t_good, bits_good = t_rise[good], bits[good]
    slot, segment = assign_slots(t_good, float(train.period_us), GRID_TOLERANCE,
                                 MAX_GAP_PULSES, 3)
    numbers = np.full(len(t_good), -1, np.int64)
    unnamed = 0
    code = code_bits()
    for seg in np.unique(segment[segment >= 0]):
        members = np.flatnonzero(segment == seg)
        offset = _segment_offset(slot[members], bits_good[members])
        if offset is None:
            unnamed += 1
            continue
        n = slot[members] + offset
        agrees = code[n % CODE_PERIOD] == bits_good[members]
        numbers[members[agrees]] = n[agrees]
    named = numbers >= 0
    number, t_named = _unwrap_code(numbers[named], t_good[named], train.period_us)
    missing = int(number[-1] - number[0] + 1 - len(number)) if len(number) else 0
    return NumberedPulses(number=number, t_local=t_named, edges=n_edges, rising=len(t_rise),
                          rejected=len(t_rise) - len(number), missing=missing,
                          wrap_corrections=wraps, unnamed_segments=unnamed)


def _segment_offset(slots: np.ndarray, bits: np.ndarray) -> int | None:
    """Pulse number of slot 0 in one segment: the value most clean windows agree on."""
    grid = np.full(int(slots[-1]) + 1, -1, np.int8)
    grid[slots] = bits
    ids = PulseTrain.identify(grid)
    starts = np.flatnonzero(ids >= 0)
    if len(starts) == 0:
        return None
    offsets = (ids[starts] - starts) % CODE_PERIOD
    values, counts = np.unique(offsets, return_counts=True)
    best = int(np.argmax(counts))
    # A window misread by a glitch that still looks clean gives a stray offset; the
    # code is only trusted when most windows agree.
    if counts[best] * 2 <= len(starts):
        return None
    return int(values[best])


def _unwrap_code(number: np.ndarray, t: np.ndarray, period_us: int) -> tuple[np.ndarray, np.ndarray]:
    """Make numbers increase through the code's wrap, guided by the elapsed local time."""
    if len(number) == 0:
        return number, t
    order = np.argsort(t, kind="stable")
    number, t = number[order], t[order]
    expected = number[0] + np.rint((t - t[0]) / period_us).astype(np.int64)
    cycles = np.rint((expected - number) / CODE_PERIOD).astype(np.int64)
    number = number + cycles * CODE_PERIOD
    keep = np.concatenate([[True], np.diff(number) > 0])  # a repeated number is an extra edge
    return number[keep], t[keep]
