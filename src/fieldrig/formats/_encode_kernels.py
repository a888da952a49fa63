"""Numba kernel encoding time-sorted CD events and trigger edges as EVT3 words."""

from __future__ import annotations

from numba import njit

TIME_HIGH_MAX_STEP = 1
"""Most TIME_HIGH ticks (4096 us each) between two TIME_HIGH words. OpenEB (and
fieldrig) count a wrap for any step below half the range (2048), but the peers do
not: evt3 0.4.1 misses wraps after steps above 2 ticks and faery 0.7.1 after steps
above 1. So through gaps a TIME_HIGH goes out every tick, as the sensor does
(2 bytes per 4.1 ms of gap)."""

# Encoder state indices: the clock and row the decoder will hold after our words.
ENC_TIME_HIGH = 0  # absolute time >> 12, -1 before the first time word
ENC_TIME_LOW = 1
ENC_Y = 2  # -1 before the first row
ENC_STATE_SIZE = 3

VECTOR_SPAN = 32  # VECT_12 + VECT_12 + VECT_8, the pattern OpenEB decodes as one vector


@njit(cache=True)
def _emit_time(out, nw, t, high, low):
    new_high = t >> 12
    new_low = t & 0xFFF
    if new_high != high:
        if high >= 0:
            while new_high - high > TIME_HIGH_MAX_STEP:
                high += TIME_HIGH_MAX_STEP
                out[nw] = 0x8000 | (high & 0xFFF)
                nw += 1
        out[nw] = 0x8000 | (new_high & 0xFFF)
        out[nw + 1] = 0x6000 | new_low
        nw += 2
    elif new_low != low:
        out[nw] = 0x6000 | new_low
        nw += 1
    return nw, new_high, new_low


@njit(cache=True)
def evt3_encode(xs, ys, ps, ts, trigger_ps, trigger_ts, trigger_ids, width, state, out):
    """Write EVT3 words for events and triggers merged in time order; returns the word count.

    Consecutive events sharing time, row and polarity with rising x form a run; the
    part of a run inside one 32-pixel block becomes VECT_BASE_X + VECT_12 + VECT_12 +
    VECT_8 when that is shorter than one ADDR_X per event. Bases are 32-aligned so a
    vector never reaches past a sensor whose width is a multiple of 32.
    """
    n_events = xs.size
    n_triggers = trigger_ts.size
    high = state[ENC_TIME_HIGH]
    low = state[ENC_TIME_LOW]
    row = state[ENC_Y]
    nw = 0
    i = 0
    j = 0
    while i < n_events or j < n_triggers:
        if j < n_triggers and (i >= n_events or trigger_ts[j] <= ts[i]):
            nw, high, low = _emit_time(out, nw, trigger_ts[j], high, low)
            out[nw] = 0xA000 | (trigger_ids[j] << 8) | trigger_ps[j]
            nw += 1
            j += 1
            continue
        t = ts[i]
        y = ys[i]
        p = ps[i]
        nw, high, low = _emit_time(out, nw, t, high, low)
        if y != row:
            out[nw] = y
            nw += 1
            row = y
        end = i + 1
        while end < n_events and ts[end] == t and ys[end] == y and ps[end] == p and xs[end] > xs[end - 1]:
            end += 1
        next_base = -1
        k = i
        while k < end:
            block = xs[k] // VECTOR_SPAN
            m = k + 1
            while m < end and xs[m] // VECTOR_SPAN == block:
                m += 1
            base = block * VECTOR_SPAN
            continuing = base == next_base
            vector_words = 3 if continuing else 4
            if m - k > vector_words and base + VECTOR_SPAN <= width:
                if not continuing:
                    out[nw] = 0x3000 | (p << 11) | base
                    nw += 1
                mask = 0
                for q in range(k, m):
                    mask |= 1 << (xs[q] - base)
                out[nw] = 0x4000 | (mask & 0xFFF)
                out[nw + 1] = 0x4000 | ((mask >> 12) & 0xFFF)
                out[nw + 2] = 0x5000 | ((mask >> 24) & 0xFF)
                nw += 3
                next_base = base + VECTOR_SPAN
            else:
                for q in range(k, m):
                    out[nw] = 0x2000 | (p << 11) | xs[q]
                    nw += 1
            k = m
        i = end
    state[ENC_TIME_HIGH] = high
    state[ENC_TIME_LOW] = low
    state[ENC_Y] = row
    return nw
