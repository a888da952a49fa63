"""Numba kernels of the live path (checked against NumPy references in tests/test_live_kernels.py).

The live extractor's kernels keep the GIL: each runs for well under a millisecond, and a
kernel that released it would wait to get it back behind the camera threads, which on
a loaded 2-core machine cost the extractor several times the kernel's own time (on the
simulated shot: 450 ms of wall time for 60 ms of work). The camera threads' clock
conversion releases it, and so does the revisit at a shot's close: tens of millions of
events in a row, during which the camera threads must keep their pace.
"""

from __future__ import annotations

import numba
import numpy as np

from fieldrig.measure._stats_kernels import first_at_or_after, kth_smallest_inplace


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
def collect_first_events(seen: np.ndarray, sector_of_pixel: np.ndarray, x: np.ndarray,
                         y: np.ndarray, t: np.ndarray, t0: np.int64, t_end: np.int64,
                         keep_every: np.int64, block: np.int64, out_pixel: np.ndarray,
                         out_t: np.ndarray, out_sector: np.ndarray, n: np.int64
                         ) -> tuple[int, int]:
    """Append each in-sector pixel's first event in [``t0``, ``t_end``) to ``out_*`` from
    position ``n`` on; ``t`` is sorted (a packet in master time). The census of measure's
    ``pixel_census`` with one first event per pixel, taken a packet at a time.

    ``seen`` holds a bit per pixel (``seen[y, x // 64]``, bit ``x % 64``), set once its
    first event is taken, so a later event (the front's OFF half, the products cloud, a
    hot pixel) costs one bit test in a map that stays in cache. Pixels outside every
    sector (``sector_of_pixel`` < 0) are passed. Events before ``t0`` (the flash) are
    passed by a binary search; the first at or past ``t_end`` ends the pass, and neither
    marks its pixel.

    Thinned (``keep_every`` > 1, while the extractor is behind): only the first
    ``block`` events of every ``keep_every * block`` are read. Returns (the new ``n``,
    events passed over by thinning within the window).
    """
    size = t.shape[0]
    lo = first_at_or_after(t, t0)
    passed_over = 0
    for start in range(lo, size, block * keep_every):
        for i in range(start, min(size, start + block)):
            if t[i] >= t_end:
                return n, passed_over
            xi, yi = x[i], y[i]
            bit = np.uint64(1) << np.uint64(xi & 63)
            if seen[yi, xi >> 6] & bit:
                continue
            seen[yi, xi >> 6] |= bit
            sector = sector_of_pixel[yi, xi]
            if sector < 0:
                continue
            out_pixel[n] = np.int32(yi) * sector_of_pixel.shape[1] + xi
            out_t[n] = t[i]
            out_sector[n] = sector
            n += 1
        gap_end = min(size, start + block * keep_every)
        if start + block < gap_end:
            if t[gap_end - 1] >= t_end:  # the window ends in this gap: count up to it
                while gap_end > start + block and t[gap_end - 1] >= t_end:
                    gap_end -= 1
                return n, passed_over + gap_end - (start + block)
            passed_over += gap_end - (start + block)
    return n, passed_over


@numba.njit(cache=True, nogil=True)
def revisit_first_events(settled: np.ndarray, index: np.ndarray, seen: np.ndarray,
                         sector_of_pixel: np.ndarray, by_time: np.ndarray, x: np.ndarray,
                         y: np.ndarray, t: np.ndarray, spans: np.ndarray, t0: np.int64,
                         t_end: np.int64, out_pixel: np.ndarray, out_t: np.ndarray,
                         out_sector: np.ndarray, n: np.int64) -> int:
    """Read again, in full, the slices that :func:`collect_first_events` read thinned
    (``spans``: rows of [start, stop) into ``x``, ``y``, ``t``, in time order): a pixel not
    taken yet is appended (from position ``n``); one taken from a later event gets this
    earlier time. ``index[y * width + x]`` is the pixel's position in ``out_*`` (-1: none),
    kept up to date. Afterwards ``out_*`` is the census of reading everything, except for
    its order: sort it by time. Returns the new ``n``.

    Most events cannot change anything: their pixel is outside every sector, or its first
    event is already at or before them. ``settled`` (zeros, a bit per pixel as ``seen``)
    marks such pixels, so the event costs one test in a map that stays in cache instead of
    two lookups in frame-sized tables: a pixel is settled once its census time is at most
    the newest time read (``by_time``: the census positions before the revisit in time
    order, marked as the reading passes them). An event older than the newest read
    (slices out of order) takes the full path, so the result does not depend on the order.
    """
    width = sector_of_pixel.shape[1]
    ahead = 0
    newest = np.iinfo(np.int64).min
    for j in range(spans.shape[0]):
        start, stop = spans[j, 0], spans[j, 1]
        for i in range(start + first_at_or_after(t[start:stop], t0), stop):
            ti = t[i]
            if ti >= t_end:
                break
            if ti > newest:
                newest = ti
                while ahead < by_time.shape[0] and out_t[by_time[ahead]] <= ti:
                    p = out_pixel[by_time[ahead]]
                    px = p % width
                    settled[p // width, px >> 6] |= np.uint64(1) << np.uint64(px & 63)
                    ahead += 1
            xi, yi = x[i], y[i]
            bit = np.uint64(1) << np.uint64(xi & 63)
            if settled[yi, xi >> 6] & bit and ti >= newest:
                continue
            sector = sector_of_pixel[yi, xi]
            if sector >= 0:
                p = np.int64(yi) * width + xi
                k = index[p]
                if k < 0:
                    index[p] = n
                    seen[yi, xi >> 6] |= bit
                    out_pixel[n] = p
                    out_t[n] = ti
                    out_sector[n] = sector
                    n += 1
                elif ti < out_t[k]:
                    out_t[k] = ti
            settled[yi, xi >> 6] |= bit  # its census time is now at most this event's
    return n


@numba.njit(cache=True)
def count_pixel_events(counts: np.ndarray, x: np.ndarray, y: np.ndarray, step: np.int32) -> None:
    """``counts[y, x] += step`` for every event inside the (height, width) frame (measure's
    pixel census counts only those)."""
    height, width = counts.shape
    for i in range(x.shape[0]):
        if x[i] < width and y[i] < height:
            counts[y[i], x[i]] += step


@numba.njit(cache=True)
def binned_track(t: np.ndarray, r: np.ndarray, bin_us: float) -> tuple[np.ndarray, np.ndarray]:
    """A sector's front points (``t`` in time order, radius ``r``) as one point per bin of
    ``bin_us`` from ``t[0]``: the bin's mean time and the lower median of its radii."""
    n = t.shape[0]
    t_out = np.empty(n)
    r_out = np.empty(n)
    buffer = np.empty(n)
    bins = 0
    start = 0
    while start < n:
        edge = np.floor((t[start] - t[0]) / bin_us)
        end = start + 1
        while end < n and np.floor((t[end] - t[0]) / bin_us) == edge:
            end += 1
        count = end - start
        total = 0.0
        for i in range(start, end):
            total += t[i]
            buffer[i - start] = r[i]
        t_out[bins] = total / count
        r_out[bins] = kth_smallest_inplace(buffer[:count], (count - 1) // 2)
        bins += 1
        start = end
    return t_out[:bins], r_out[:bins]
