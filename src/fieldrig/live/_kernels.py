"""Numba kernels of the live path (checked against NumPy references in tests/test_live_kernels.py).

The live extractor's kernels keep the GIL: each runs for well under a millisecond, and a
kernel that released it would wait to get it back behind the camera threads, which on
a loaded 2-core machine cost the extractor several times the kernel's own time (on the
simulated shot: 450 ms of wall time for 60 ms of work). The camera threads' clock
conversion releases it.
"""

from __future__ import annotations

import numba
import numpy as np

from fieldrig.measure.extract import first_at_or_after


@numba.njit(cache=True, nogil=True)
def local_to_master_inplace(t: np.ndarray, offset_us: float, drift: float, reference_us: float) -> None:
    """``t += rint(offset + drift * (t - reference))`` in place (ClockModel.to_master)."""
    for i in range(t.shape[0]):
        t[i] += np.int64(np.rint(offset_us + drift * (t[i] - reference_us)))



@numba.njit(cache=True)
def time_cuts(t: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """``np.searchsorted(t, ends)`` (left) for sorted ``t``, without copying a strided ``t``."""
    out = np.empty(ends.shape[0], np.int64)
    for j in range(ends.shape[0]):
        out[j] = first_at_or_after(t, ends[j])
    return out


@numba.njit(cache=True)
def accumulate_dt(hist: np.ndarray, peak: np.ndarray, outer: np.ndarray,
                  column_weight: np.ndarray, seen: np.ndarray, cells: np.ndarray, x: np.ndarray,
                  y: np.ndarray, t: np.ndarray, t0: np.int64, t_bin_us: np.int64, n_t: np.int64,
                  n_d: np.int64, keep_every: np.int64, block: np.int64) -> tuple[int, int]:
    """Add each pixel's first event from ``t0`` on, within ``n_t`` time bins, to the d-t
    histograms of every sector; ``t`` is sorted (a packet in master time).

    Time bin ``kt`` is row ``kt % len(hist)`` of ``hist[row, cell]`` (cell = sector *
    ``n_d`` + distance bin): a ring, whose rows :func:`advance_fronts` clears once done.
    ``peak[row, sector]`` follows the largest count of the sector's column and
    ``outer[row, sector]`` its outermost non-empty bin (-1: none), so that finding a
    column's leading edge does not scan its empty bins; ``column_weight[row]`` is the
    largest weight (``keep_every``) a pixel counted in the column had.

    As offline (measure's ``first_events_per_pixel = 1``): the front is the first
    disturbance to reach a pixel, its later events trail it. ``seen`` holds a bit per
    pixel (``seen[y, x // 64]``, bit ``x % 64``), set once its first event is taken, so a
    later event (the front's OFF half, the products cloud, a hot pixel) costs one bit test
    in a map of 112 kB per camera that stays in cache, also when events scatter over the
    frame. ``cells[y, x]`` is the pixel's column of ``hist`` (sector * n_d + distance
    bin), or ``cells``' dtype maximum outside every sector. Events before ``t0`` (the
    flash) are passed by a binary search; the first past the last time bin ends the pass,
    and neither marks its pixel.

    Thinned (``keep_every`` > 1, while the extractor is behind): only the first
    ``block`` events of every ``keep_every * block`` are read, and each pixel counted
    adds ``keep_every``, so a column's counts estimate the full ones and the leading-edge
    thresholds keep their meaning. Returns (pixels counted, events passed over by thinning).
    """
    ring = hist.shape[0]
    n = t.shape[0]
    none = cells.dtype.type(np.iinfo(cells.dtype).max)
    weight = hist.dtype.type(keep_every)
    t_end = t0 + n_t * t_bin_us
    lo = first_at_or_after(t, t0)
    added = 0
    passed_over = 0
    for start in range(lo, n, block * keep_every):
        for i in range(start, min(n, start + block)):
            xi, yi = x[i], y[i]
            bit = np.uint64(1) << np.uint64(xi & 63)
            if seen[yi, xi >> 6] & bit:
                continue
            if t[i] >= t_end:
                return added, passed_over
            seen[yi, xi >> 6] |= bit
            cell = cells[yi, xi]
            if cell == none:
                continue
            row = (t[i] - t0) // t_bin_us % ring
            hist[row, cell] += weight
            if weight > column_weight[row]:
                column_weight[row] = weight
            sector = cell // n_d
            if hist[row, cell] > peak[row, sector]:
                peak[row, sector] = hist[row, cell]
            if cell - sector * n_d > outer[row, sector]:
                outer[row, sector] = cell - sector * n_d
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
def advance_fronts(hist: np.ndarray, peak: np.ndarray, outer: np.ndarray,
                   column_weight: np.ndarray, first_column: int, n_new: int, n_d: int,
                   radius_of_bin: np.ndarray, exit_bin: np.ndarray, start_us: float,
                   t_bin_us: float, min_count: int, min_samples: int, fraction: float,
                   behind_bins: int, floor_window: int, min_radius: float,
                   recent: int, min_points: int, max_speed: float, bins: np.ndarray, t: np.ndarray,
                   r: np.ndarray, count: np.ndarray, floor_bin: np.ndarray, left: np.ndarray,
                   last_column: np.ndarray, estimate: np.ndarray, has_estimate: np.ndarray) -> None:
    """Grow every sector's front of one camera by new time columns of its d-t histogram.

    Columns ``first_column`` to ``first_column + n_new`` are taken from the rings
    ``hist``, ``peak``, ``outer`` and ``column_weight`` as :func:`accumulate_dt` fills
    them, and their rows are cleared for reuse. Per sector ``s`` not ``left`` and column:
    the leading edge is the outermost d bin whose count reaches
    ``max(min_count, min_samples * the column's weight, fraction * the column's peak)``
    (thinned, one pixel read weighs ``keep_every``: a lone noise pixel must not pass). It is taken as a front point
    (``bins``, ``t`` its column's centre in us, ``r`` = ``radius_of_bin[s, d]``, appended at
    ``count[s]``) unless it lies more than ``behind_bins`` behind ``floor_bin[s]`` or below
    ``min_radius``; one at or past ``exit_bin[s]`` ends the front (``left``). After each
    point the floor rises to the median of the newest ``floor_window`` points' bins at most
    (an even count takes the mean of the middle two, truncated). A sector that grew and
    holds ``min_points`` gets a new estimate when the line through its newest ``recent``
    points has a slope in (0, ``max_speed``) m/s: ``estimate[s]`` = (radius on the line at
    the newest point, speed m/s, newest point's time, points); otherwise its last stands.
    All state is updated in place.
    """
    ring = hist.shape[0]
    for s in range(left.shape[0]):
        if left[s]:
            continue
        base = s * n_d
        grew = False
        for k in range(n_new):
            row = (first_column + k) % ring
            threshold = max(float(min_count), float(min_samples * column_weight[row]),
                            fraction * peak[row, s])
            if peak[row, s] < threshold:
                continue  # no bin reaches the threshold (most columns of most sectors)
            edge = -1
            for d in range(outer[row, s], -1, -1):
                if hist[row, base + d] >= threshold:
                    edge = d
                    break
            if edge < 0 or edge < floor_bin[s] - behind_bins or radius_of_bin[s, edge] < min_radius:
                continue
            if edge >= exit_bin[s]:
                left[s] = True
                break
            n = count[s]
            bins[s, n] = edge
            t[s, n] = start_us + (first_column + k + 0.5) * t_bin_us
            r[s, n] = radius_of_bin[s, edge]
            count[s] = n + 1
            ordered = np.sort(bins[s, max(0, n + 1 - floor_window):n + 1])
            m = ordered.shape[0]
            if m % 2:
                median = ordered[m // 2]
            else:
                median = np.int64((ordered[m // 2 - 1] + ordered[m // 2]) / 2.0)
            floor_bin[s] = max(floor_bin[s], median)
            last_column[s] = first_column + k
            grew = True
        n = count[s]
        if not grew or n < min_points:
            continue
        lo = n - min(recent, n)
        tm = t[s, lo:n].mean()
        rm = r[s, lo:n].mean()
        stt = 0.0
        str_ = 0.0
        for i in range(lo, n):
            stt += (t[s, i] - tm) ** 2
            str_ += (t[s, i] - tm) * (r[s, i] - rm)
        slope = str_ / stt
        speed = slope * 1e6
        if 0.0 < speed < max_speed:
            estimate[s, 0] = rm + slope * (t[s, n - 1] - tm)
            estimate[s, 1] = speed
            estimate[s, 2] = t[s, n - 1]
            estimate[s, 3] = n
            has_estimate[s] = True
    for k in range(n_new):
        row = (first_column + k) % ring
        for s in range(left.shape[0]):  # up to each sector's outermost bin: nothing lies beyond
            if outer[row, s] >= 0:
                hist[row, s * n_d:s * n_d + outer[row, s] + 1] = 0
        column_weight[row] = 0
        peak[row] = 0
        outer[row] = -1
