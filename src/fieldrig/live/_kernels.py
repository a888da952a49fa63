"""Numba kernels of the live path (checked against NumPy references in tests/test_live_kernels.py).

The live extractor's kernels keep the GIL: each runs for well under a millisecond, and a
kernel that released it would wait to get it back behind the camera threads, which on
a loaded 2-core machine cost the extractor several times the kernel's own time (on the
simulated shot: 450 ms of wall time for 60 ms of work). Kernels of the camera threads
(clock conversion) release it.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def local_to_master_inplace(t: np.ndarray, offset_us: float, drift: float, reference_us: float) -> None:
    """``t += rint(offset + drift * (t - reference))`` in place (ClockModel.to_master)."""
    for i in range(t.shape[0]):
        t[i] += np.int64(np.rint(offset_us + drift * (t[i] - reference_us)))



@numba.njit(cache=True, nogil=True)
def time_cuts(t: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """``np.searchsorted(t, ends)`` (left) for sorted ``t``, without copying a strided ``t``."""
    out = np.empty(ends.shape[0], np.int64)
    for j in range(ends.shape[0]):
        lo, hi = 0, t.shape[0]
        while lo < hi:
            mid = (lo + hi) // 2
            if t[mid] < ends[j]:
                lo = mid + 1
            else:
                hi = mid
        out[j] = lo
    return out


@numba.njit(cache=True)
def accumulate_dt(hist: np.ndarray, cells: np.ndarray, x: np.ndarray, y: np.ndarray, t: np.ndarray,
                  t0: np.int64, t_bin_us: np.int64, keep_every: np.int64,
                  block: np.int64) -> tuple[int, int]:
    """Add each pixel's first event from ``t0`` on to the d-t histograms of every sector,
    ``hist[t_bin, cell]``; ``t`` is sorted (a packet in master time).

    As offline (measure's ``first_events_per_pixel = 1``): the front is the first
    disturbance to reach a pixel, its later events trail it. ``cells[y, x]`` is the
    pixel's column of ``hist`` (sector * n_d + distance bin), or ``cells``' dtype maximum
    for a pixel outside every sector or already counted: the kernel writes that once it
    counts a pixel, so a later event (the front's OFF half, the products cloud, a hot
    pixel) costs one load of a table that stays in cache. Events before ``t0`` (the flash)
    are passed by a binary search; the first past the last time bin ends the pass, and
    neither marks its pixel.

    Thinned (``keep_every`` > 1, while the extractor is behind): only the first
    ``block`` events of every ``keep_every * block`` are read, and each pixel counted
    adds ``keep_every``, so a column's counts estimate the full ones and the leading-edge
    thresholds keep their meaning. Returns (pixels counted, events passed over by thinning).
    """
    n_t = hist.shape[0]
    n = t.shape[0]
    none = cells.dtype.type(np.iinfo(cells.dtype).max)
    weight = hist.dtype.type(keep_every)
    t_end = t0 + n_t * t_bin_us
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) // 2
        if t[mid] < t0:
            lo = mid + 1
        else:
            hi = mid
    added = 0
    passed_over = 0
    for start in range(lo, n, block * keep_every):
        for i in range(start, min(n, start + block)):
            cell = cells[y[i], x[i]]
            if cell == none:
                continue
            if t[i] >= t_end:
                return added, passed_over
            cells[y[i], x[i]] = none
            hist[(t[i] - t0) // t_bin_us, cell] += weight
            added += 1
        gap_end = min(n, start + block * keep_every)
        if start + block < gap_end:
            if t[gap_end - 1] >= t_end:  # the window ends in this gap: count up to it
                while gap_end > start + block and t[gap_end - 1] >= t_end:
                    gap_end -= 1
                return added, passed_over + gap_end - (start + block)
            passed_over += gap_end - (start + block)
    return added, passed_over


@numba.njit(cache=True)
def leading_edges(hist: np.ndarray, n_d: int, active: np.ndarray, min_count: int,
                  fraction: float) -> np.ndarray:
    """Per sector ``s`` (where ``active[s]``) and time row of ``hist[t, s * n_d + d]``: the
    outermost d bin whose count reaches ``max(min_count, fraction * the row's max)``;
    -1 where none does or the sector is not active. One call for every sector of a camera."""
    out = np.full((active.shape[0], hist.shape[0]), -1, np.int64)
    for s in range(active.shape[0]):
        if not active[s]:
            continue
        base = s * n_d
        for kt in range(hist.shape[0]):
            peak = 0
            for kd in range(n_d):
                if hist[kt, base + kd] > peak:
                    peak = hist[kt, base + kd]
            threshold = max(float(min_count), fraction * peak)
            for kd in range(n_d - 1, -1, -1):
                if hist[kt, base + kd] >= threshold:
                    out[s, kt] = kd
                    break
    return out


@numba.njit(cache=True)
def accept_front_points(edge: np.ndarray, radius_of_bin: np.ndarray, exit_bin: int,
                        floor_bin: int, tail: np.ndarray, window: int, behind_bins: int,
                        min_radius: float) -> tuple[np.ndarray, int, bool, np.ndarray]:
    """The leading edges (d bin per new column, -1 for none) a sector's front accepts.

    A point is taken unless it has no edge, lies more than ``behind_bins`` behind
    ``floor_bin`` or below ``min_radius``; an edge at or past ``exit_bin`` ends the
    front (``left``). After each point the floor rises to the median of the newest
    ``window`` accepted bins at most (``tail``: up to ``window - 1`` bins before, oldest
    first; an even count takes the mean of the middle two, truncated). Returns the
    accepted columns' positions in ``edge``, the new floor, ``left`` and the new tail.
    """
    recent = np.empty(window, np.int64)
    count = 0
    for value in tail:
        recent[count] = value
        count += 1
    taken = np.empty(edge.size, np.int64)
    n = 0
    left = False
    ordered = np.empty(window, np.int64)
    for i in range(edge.size):
        kd = edge[i]
        if kd < 0 or kd < floor_bin - behind_bins:
            continue
        if radius_of_bin[kd] < min_radius:
            continue
        if kd >= exit_bin:
            left = True
            break
        taken[n] = i
        n += 1
        if count == window:  # drop the oldest
            for j in range(window - 1):
                recent[j] = recent[j + 1]
            count -= 1
        recent[count] = kd
        count += 1
        ordered[:count] = np.sort(recent[:count])
        if count % 2:
            median = ordered[count // 2]
        else:
            median = np.int64((ordered[count // 2 - 1] + ordered[count // 2]) / 2.0)
        floor_bin = max(floor_bin, median)
    keep = min(count, window - 1)
    return taken[:n], floor_bin, left, recent[count - keep:count].copy()
