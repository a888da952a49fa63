"""Numba kernels decoding EVT3 and EVT2 words into the CD and trigger dtypes.

A kernel writes into output arrays the caller sized from an estimate; when one is
full it stops at a word boundary with OUTPUT_FULL and the caller continues with
room for the rest (sized by the exact count of ``evt3_bounds``). So a chunk is read
once, not counted first, which matters when it does not fit in cache. The decoder
state lives in a small int64 array owned by the Python class, so chunks of any size
continue where the previous one stopped. Semantics follow OpenEB's decoders; see
docs/formats.md.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.cpython.unsafe.numbers import trailing_zeros

# Error codes returned by the kernels (0 means none).
ERROR_UNKNOWN_WORD = 1
ERROR_X_OUTSIDE = 2
ERROR_Y_OUTSIDE = 3
ERROR_TIME_BACKWARD = 4
ERROR_BROKEN_COUNTER = 5
OUTPUT_FULL = -1  # not an error: an output array is full, call again with room for the rest

MAX_EVENTS_PER_WORD = 12

# Indices of the counts kept in the stats array (cumulative over chunks).
STAT_UNKNOWN_WORDS = 0
STAT_OUTSIDE_EVENTS = 1
STAT_TIME_BACKWARD_WORDS = 2
STAT_BROKEN_COUNTER_WORDS = 3
STAT_EM_EVENTS = 4
STAT_ROWLESS_EVENTS = 5
STAT_WORDS_BEFORE_TIME_HIGH = 6
STAT_SYSTEM_WORDS = 7
STAT_SIZE = 8

# EVT3 state indices.
E3_STARTED = 0  # a TIME_HIGH has been seen
E3_TIME_HIGH = 1
E3_TIME_LOW = 2
E3_LOOPS = 3  # completed 24-bit wraps
E3_MAX_TIME = 4  # latest time reached, for the backward-step check
E3_Y = 5
E3_ROW_KIND = 6  # ROW_NONE, ROW_CD, ROW_EM
E3_BASE_X = 7
E3_VECT_POLARITY = 8
E3_STATE_SIZE = 9

ROW_NONE = 0
ROW_CD = 1
ROW_EM = 2

# EVT2 state indices.
E2_STARTED = 0
E2_BASE_TIME = 1  # TIME_HIGH << 6 plus the wraps seen
E2_LOOP_SHIFT = 2
E2_MAX_BASE_TIME = 3
E2_STATE_SIZE = 4

EVT3_TIME_HIGH_HALF_RANGE = 2048
EVT2_MAX_TIMESTAMP = ((1 << 28) - 1) << 6
EVT2_TIME_LOOP = EVT2_MAX_TIMESTAMP + (1 << 6)
EVT2_LOOP_THRESHOLD = 10000  # as OpenEB: a TIME_HIGH this close to a full wrap is a loop

ERC_IN_COUNT = 0x014
ERC_OUT_COUNT = 0x016


VECT_COUNTS = ((np.arange(4096)[:, None] >> np.arange(12)) & 1).sum(axis=1).astype(np.uint8)
"""Bits set in each 12-bit vector validity mask."""


@njit(cache=True)
def evt3_bounds(words, counts):
    """Upper bounds on the CD events, trigger edges and counters a chunk can yield."""
    n_events = 0
    n_triggers = 0
    n_counters = 0
    for i in range(words.size):
        w = words[i]
        kind = w >> 12
        if kind == 0x4:
            n_events += counts[w & 0xFFF]
        elif kind == 0x2:
            n_events += 1
        elif kind == 0x5:
            n_events += counts[w & 0xFF]
        elif kind == 0xA:
            n_triggers += 1
        elif kind == 0xE:
            n_counters += 1
    return n_events, n_triggers, n_counters


@njit(cache=True)
def evt3_decode(words, state, stats, width, height, tolerance, strict,
                counts, events, triggers, counters):
    """Decode EVT3 words into ``events``, ``triggers`` and ``counters``.

    Returns (n_events, n_triggers, n_counters, stop, status): ``stop`` is the index
    of the erroneous word, or else the number of words consumed, which falls short
    of the chunk for a counter whose CONTINUED words are not in it yet, or when
    status is OUTPUT_FULL. In strict mode the first error stops decoding;
    otherwise it is counted in ``stats`` and decoding goes on.
    """
    n = words.size
    ne = 0
    nt = 0
    nc = 0
    i = 0
    started = state[E3_STARTED]
    high = state[E3_TIME_HIGH]
    low = state[E3_TIME_LOW]
    loops = state[E3_LOOPS]
    max_time = state[E3_MAX_TIME]
    y = state[E3_Y]
    row_kind = state[E3_ROW_KIND]
    base_x = state[E3_BASE_X]
    vect_polarity = state[E3_VECT_POLARITY]
    status = 0

    if not started:
        # As OpenEB: nothing is decoded before the first TIME_HIGH anchors the clock.
        while i < n and (words[i] >> 12) != 0x8:
            i += 1
        stats[STAT_WORDS_BEFORE_TIME_HIGH] += i
        if i < n:
            started = 1
            first_high = words[i] & 0xFFF
            high = first_high - 1 if first_high > 0 else 0
            low = 0
            loops = 0
            max_time = first_high << 12

    now = (loops << 24) | (high << 12) | low
    row_ok = row_kind == ROW_CD and y < height
    event_limit = events.size - MAX_EVENTS_PER_WORD

    while i < n:
        w = words[i]
        kind = w >> 12
        if kind == 0x2:  # EVT_ADDR_X
            x = w & 0x7FF
            if row_ok and x < width:
                if ne == events.size:
                    status = OUTPUT_FULL
                    break
                e = events[ne]
                e.x = x
                e.y = y
                e.p = (w >> 11) & 1
                e.t = now
                ne += 1
            elif row_ok or row_kind == ROW_CD:
                stats[STAT_OUTSIDE_EVENTS] += 1
                if strict:
                    status = ERROR_X_OUTSIDE if row_ok else ERROR_Y_OUTSIDE
                    break
            elif row_kind == ROW_EM:
                stats[STAT_EM_EVENTS] += 1
            else:
                stats[STAT_ROWLESS_EVENTS] += 1
        elif kind == 0x0:  # EVT_ADDR_Y (CD); the 12th bit (origin) makes y >= 2048
            y = w & 0xFFF
            row_kind = ROW_CD
            row_ok = y < height
        elif kind == 0x4 or kind == 0x5:  # VECT_12 / VECT_8
            if ne > event_limit:
                status = OUTPUT_FULL
                break
            if kind == 0x4:
                mask = w & 0xFFF
                span = 12
            else:
                mask = w & 0xFF
                span = 8
            if mask != 0:
                if row_ok and base_x + span <= width:  # the usual case, no bound check per event
                    bits = np.uint32(mask)
                    while bits:
                        e = events[ne]
                        e.x = base_x + trailing_zeros(bits)
                        e.y = y
                        e.p = vect_polarity
                        e.t = now
                        ne += 1
                        bits &= bits - np.uint32(1)
                elif row_ok:
                    bits = np.uint32(mask)
                    while bits:
                        x = base_x + trailing_zeros(bits)
                        bits &= bits - np.uint32(1)
                        if x < width:
                            e = events[ne]
                            e.x = x
                            e.y = y
                            e.p = vect_polarity
                            e.t = now
                            ne += 1
                        else:
                            stats[STAT_OUTSIDE_EVENTS] += 1
                            if strict:
                                status = ERROR_X_OUTSIDE
                    if status:
                        break
                elif row_kind == ROW_CD:
                    stats[STAT_OUTSIDE_EVENTS] += counts[mask]
                    if strict:
                        status = ERROR_Y_OUTSIDE
                        break
                elif row_kind == ROW_EM:
                    stats[STAT_EM_EVENTS] += counts[mask]
                else:
                    stats[STAT_ROWLESS_EVENTS] += counts[mask]
            base_x += span
        elif kind == 0x6:  # EVT_TIME_LOW: taken as given, never clamped
            new_low = w & 0xFFF
            new_now = (loops << 24) | (high << 12) | new_low
            if new_now + tolerance < max_time:
                stats[STAT_TIME_BACKWARD_WORDS] += 1
                if strict:
                    status = ERROR_TIME_BACKWARD
                    break
            else:
                low = new_low
                now = new_now
                if now > max_time:
                    max_time = now
        elif kind == 0x3:  # VECT_BASE_X
            base_x = w & 0x7FF
            vect_polarity = (w >> 11) & 1
        elif kind == 0x8:  # EVT_TIME_HIGH
            new_high = w & 0xFFF
            new_loops = loops + (1 if high >= EVT3_TIME_HIGH_HALF_RANGE + new_high else 0)
            new_low = low if new_high == high else 0
            new_now = (new_loops << 24) | (new_high << 12) | new_low
            if new_now + tolerance < max_time:
                stats[STAT_TIME_BACKWARD_WORDS] += 1
                if strict:
                    status = ERROR_TIME_BACKWARD
                    break
            else:
                high = new_high
                loops = new_loops
                low = new_low
                now = new_now
                if now > max_time:
                    max_time = now
        elif kind == 0xA:  # EXT_TRIGGER
            if nt == triggers.size:
                status = OUTPUT_FULL
                break
            trigger = triggers[nt]
            trigger.p = w & 1
            trigger.t = now
            trigger.id = (w >> 8) & 0xF
            nt += 1
        elif kind == 0x1:  # EVT_ADDR_Y of an exposure-measurement row: not CD
            row_kind = ROW_EM
            row_ok = False
        elif kind == 0xE:  # OTHERS
            sub_type = w & 0xFFF
            if sub_type in (ERC_IN_COUNT, ERC_OUT_COUNT):
                if i + 3 >= n:
                    break  # the CONTINUED words come with the next chunk
                w1 = words[i + 1]
                w2 = words[i + 2]
                w3 = words[i + 3]
                if nc == counters.size:
                    status = OUTPUT_FULL
                    break
                if (w1 >> 12) == 0xF and (w2 >> 12) == 0xF and (w3 >> 12) == 0x7:
                    counter = counters[nc]
                    counter.t = now
                    counter.count = (w1 & 0xFFF) | ((w2 & 0xFFF) << 12) | ((w3 & 0xF) << 24)
                    counter.output = sub_type == ERC_OUT_COUNT
                    nc += 1
                    i += 3
                else:
                    stats[STAT_BROKEN_COUNTER_WORDS] += 1
                    if strict:
                        status = ERROR_BROKEN_COUNTER
                        break
            else:
                stats[STAT_SYSTEM_WORDS] += 1
        elif kind == 0x7 or kind == 0xF or kind == 0xD:  # stray CONTINUED, IMU
            stats[STAT_SYSTEM_WORDS] += 1
        else:  # 0x9, 0xB, 0xC are not EVT3 word types
            stats[STAT_UNKNOWN_WORDS] += 1
            if strict:
                status = ERROR_UNKNOWN_WORD
                break
        i += 1

    state[E3_STARTED] = started
    state[E3_TIME_HIGH] = high
    state[E3_TIME_LOW] = low
    state[E3_LOOPS] = loops
    state[E3_MAX_TIME] = max_time
    state[E3_Y] = y
    state[E3_ROW_KIND] = row_kind
    state[E3_BASE_X] = base_x
    state[E3_VECT_POLARITY] = vect_polarity
    return ne, nt, nc, i, status


@njit(cache=True)
def evt2_decode(words, state, stats, width, height, tolerance, strict, events, triggers):
    """Decode EVT2 words; returns (n_events, n_triggers, stop, status) as ``evt3_decode``.

    ``events`` must have room for one event per word.
    """
    n = words.size
    ne = 0
    nt = 0
    i = 0
    started = state[E2_STARTED]
    base_time = state[E2_BASE_TIME]
    loop_shift = state[E2_LOOP_SHIFT]
    max_base_time = state[E2_MAX_BASE_TIME]
    status = 0

    if not started:
        while i < n and (words[i] >> 28) != 0x8:
            i += 1
        stats[STAT_WORDS_BEFORE_TIME_HIGH] += i
        if i < n:
            started = 1
            base_time = np.int64(words[i] & 0xFFFFFFF) << 6
            max_base_time = base_time

    while i < n:
        w = words[i]
        kind = w >> 28
        if kind <= 1:  # CD_OFF, CD_ON
            x = (w >> 11) & 0x7FF
            y = w & 0x7FF
            if x < width and y < height:
                e = events[ne]
                e.x = x
                e.y = y
                e.p = kind
                e.t = base_time + ((w >> 22) & 0x3F)
                ne += 1
            else:
                stats[STAT_OUTSIDE_EVENTS] += 1
                if strict:
                    status = ERROR_X_OUTSIDE if x >= width else ERROR_Y_OUTSIDE
                    break
        elif kind == 0x8:  # EVT_TIME_HIGH
            new_base = (np.int64(w & 0xFFFFFFF) << 6) + loop_shift
            if new_base < base_time and base_time - new_base >= EVT2_MAX_TIMESTAMP - EVT2_LOOP_THRESHOLD:
                new_base += EVT2_TIME_LOOP
                loop_shift += EVT2_TIME_LOOP
            if new_base + tolerance < max_base_time:
                stats[STAT_TIME_BACKWARD_WORDS] += 1
                if strict:
                    status = ERROR_TIME_BACKWARD
                    break
            else:
                base_time = new_base
                if base_time > max_base_time:
                    max_base_time = base_time
        elif kind == 0xA:  # EXT_TRIGGER
            if nt == triggers.size:
                status = OUTPUT_FULL
                break
            trigger = triggers[nt]
            trigger.p = w & 1
            trigger.t = base_time + ((w >> 22) & 0x3F)
            trigger.id = (w >> 8) & 0x1F
            nt += 1
        elif kind == 0xE or kind == 0xF or kind == 0xD:  # OTHERS, CONTINUED, IMU
            stats[STAT_SYSTEM_WORDS] += 1
        else:
            stats[STAT_UNKNOWN_WORDS] += 1
            if strict:
                status = ERROR_UNKNOWN_WORD
                break
        i += 1

    state[E2_STARTED] = started
    state[E2_BASE_TIME] = base_time
    state[E2_LOOP_SHIFT] = loop_shift
    state[E2_MAX_BASE_TIME] = max_base_time
    return ne, nt, i, status
