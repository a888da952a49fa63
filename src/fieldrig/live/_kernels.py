"""Numba kernels of the live path (checked against NumPy references in tests/test_live_kernels.py)."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def local_to_master_inplace(t: np.ndarray, offset_us: float, drift: float, reference_us: float) -> None:
    """``t += rint(offset + drift * (t - reference))`` in place (ClockModel.to_master)."""
    for i in range(t.shape[0]):
        t[i] += np.int64(np.rint(offset_us + drift * (t[i] - reference_us)))



@numba.njit(cache=True, nogil=True)
def accumulate_dt(hist: np.ndarray, x: np.ndarray, y: np.ndarray, t: np.ndarray,
                  cell_lut: np.ndarray, t0: np.int64, t_bin_us: np.int64) -> int:
    """Add events to the d-t histograms of every sector, ``hist[cell, t_bin]``.

    ``cell_lut[y, x]`` is the pixel's row of ``hist`` (sector * n_d + distance bin;
    -1 for none), so each event costs one lookup. Events before ``t0`` or past the
    last time bin are left out; counts saturate at 65535. Returns the events added.
    """
    n_t = hist.shape[1]
    added = 0
    for i in range(t.shape[0]):
        if t[i] < t0:
            continue
        kt = (t[i] - t0) // t_bin_us
        if kt >= n_t:
            continue
        cell = cell_lut[y[i], x[i]]
        if cell < 0:
            continue
        if hist[cell, kt] < 65535:
            hist[cell, kt] += 1
        added += 1
    return added


@numba.njit(cache=True, nogil=True)
def leading_edge(hist: np.ndarray, n_t: int, min_count: int, fraction: float) -> np.ndarray:
    """Per time column of one sector's ``hist[d, t]`` (first ``n_t`` columns): the outermost
    d bin whose count reaches ``max(min_count, fraction * column max)``; -1 where none does."""
    out = np.full(n_t, -1, np.int64)
    for kt in range(n_t):
        peak = 0
        for kd in range(hist.shape[0]):
            if hist[kd, kt] > peak:
                peak = hist[kd, kt]
        threshold = max(float(min_count), fraction * peak)
        for kd in range(hist.shape[0] - 1, -1, -1):
            if hist[kd, kt] >= threshold:
                out[kt] = kd
                break
    return out
