"""Numba kernels of the clock sync (state lives in fieldrig.sync.pulses)."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def assign_slots(t_rise: np.ndarray, period_us: float, tolerance: float,
                 max_gap: int, restart_after: int) -> tuple[np.ndarray, np.ndarray]:
    """Place rising edges on the pulse grid: ``(slot, segment)`` per edge, -1 if rejected.

    Walks the edges in time order. An edge ``k`` periods after the last accepted one
    (``k`` rounded, ``|k - round(k)| <= tolerance``) gets slot ``last + k``; an edge off
    the grid (a glitch, an extra edge) or in the same slot is rejected. A gap longer
    than ``max_gap`` periods, or ``restart_after`` rejections in a row (the anchor was
    itself a glitch), starts a new segment at slot 0: across long gaps the count of
    periods is not trusted, and the pulse code numbers each segment again. The local
    period is re-estimated from the segment's own edges so that clock drift never
    accumulates into a wrong slot.
    """
    n = len(t_rise)
    slot = np.full(n, -1, np.int64)
    segment = np.full(n, -1, np.int64)
    if n == 0:
        return slot, segment
    seg = 0
    seg_t0 = t_rise[0]
    last_t = t_rise[0]
    last_slot = 0
    period = period_us
    rejected_in_row = 0
    slot[0] = 0
    segment[0] = 0
    for i in range(1, n):
        dt = t_rise[i] - last_t
        k = dt / period
        kr = np.floor(k + 0.5)
        if kr > max_gap or rejected_in_row >= restart_after:
            seg += 1
            seg_t0 = t_rise[i]
            last_t = t_rise[i]
            last_slot = 0
            period = period_us
            rejected_in_row = 0
            slot[i] = 0
            segment[i] = seg
            continue
        if kr < 1 or abs(k - kr) > tolerance:
            rejected_in_row += 1
            continue
        rejected_in_row = 0
        last_slot += np.int64(kr)
        last_t = t_rise[i]
        slot[i] = last_slot
        segment[i] = seg
        if last_slot >= 16:
            period = (last_t - seg_t0) / last_slot
    return slot, segment
