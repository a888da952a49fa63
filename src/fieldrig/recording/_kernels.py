"""Numba kernels of the recorder: order check and the time index, one pass each."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def first_out_of_order(t: np.ndarray, previous: int) -> int:
    """Position of the first time earlier than the one before it (``previous`` before
    ``t[0]``), or -1 when ``t`` never steps back."""
    last = previous
    for i in range(t.size):
        if t[i] < last:
            return i
        last = t[i]
    return -1


@njit(cache=True)
def index_offsets(t: np.ndarray, base: int, first_bin: int, step: int, out: np.ndarray) -> None:
    """For sorted ``t``: ``out[k] = base + (number of t < first_bin + k * step)``.

    A merge walk over times and bin starts, so one pass whatever the bin count.
    """
    i = 0
    n = t.size
    for k in range(out.size):
        start = first_bin + k * step
        while i < n and t[i] < start:
            i += 1
        out[k] = base + i
