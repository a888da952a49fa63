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
                  sector_lut: np.ndarray, distance_px: np.ndarray, t0: np.int64,
                  d_bin_px: float, t_bin_us: np.int64) -> int:
    """Add events to the per-sector d-t histograms ``hist[sector, d_bin, t_bin]``.

    ``sector_lut[y, x]`` is the pixel's sector (-1: none), ``distance_px[y, x]`` its
    distance to B. Events before ``t0`` or outside the histogram are left out.
    Returns how many events were added.
    """
    n_d = hist.shape[1]
    n_t = hist.shape[2]
    added = 0
    for i in range(t.shape[0]):
        if t[i] < t0:
            continue
        kt = (t[i] - t0) // t_bin_us
        if kt >= n_t:
            continue
        s = sector_lut[y[i], x[i]]
        if s < 0:
            continue
        kd = int(distance_px[y[i], x[i]] / d_bin_px)
        if kd >= n_d:
            continue
        if hist[s, kd, kt] < 65535:
            hist[s, kd, kt] += 1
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
