"""Numba kernels of the recorder: order check and the time index, in one pass."""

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
def check_and_index(t: np.ndarray, previous: int, base: int, first_bin: int, step: int,
                    out: np.ndarray) -> int:
    """The order check and the time index in one pass over ``t`` (a pass reads every
    event's cache line: two passes cost 4 ns/event, one 2).

    Returns :func:`first_out_of_order` (``out`` is then unspecified), or -1 with, for
    sorted ``t``, ``out[k] = base + (number of t < first_bin + k * step)``: a merge
    walk over times and bin starts.
    """
    last = previous
    k = 0
    start = first_bin
    n_out = out.size
    for i in range(t.size):
        ti = t[i]
        if ti < last:
            return i
        last = ti
        while k < n_out and ti >= start:
            out[k] = base + i
            k += 1
            start += step
    while k < n_out:
        out[k] = base + t.size
        k += 1
    return -1
