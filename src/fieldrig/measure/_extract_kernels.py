"""Numba kernels of the front extraction (extract.py): rate histograms, the pixel
census and sector grouping, the ROI (Eq. 5-7) and the slope-iterative search (Eq. 8-11).

Each kernel has a plain NumPy reference in tests/naive.py that the tests check it against.
"""

from __future__ import annotations

import numba
import numpy as np

from fieldrig.measure._polar_kernels import limb_radius, pixel_distance
from fieldrig.measure._stats_kernels import first_at_or_after, median_inplace, percentile_inplace


@numba.njit(cache=True)
def pixel_counts(x: np.ndarray, y: np.ndarray, t: np.ndarray, t_min: int, t_max: int,
                 width: int, height: int) -> np.ndarray:
    """Events per pixel in [t_min, t_max), as a (height, width) int32 image.

    Out-of-frame events are ignored.
    """
    counts = np.zeros((height, width), np.int32)
    for i in range(x.size):
        if t[i] < t_min or t[i] >= t_max:
            continue
        xi = x[i]
        yi = y[i]
        if xi < width and yi < height:
            counts[yi, xi] += 1
    return counts


@numba.njit(cache=True)
def rate_histogram(t: np.ndarray, t0: int, bin_us: int, n_bins: int) -> np.ndarray:
    """Events per time bin [t0 + k bin_us, t0 + (k+1) bin_us); events outside are ignored."""
    hist = np.zeros(n_bins, np.int64)
    for i in range(t.size):
        k = (t[i] - t0) // bin_us
        if 0 <= k < n_bins:
            hist[k] += 1
    return hist


@numba.njit(cache=True)
def _sector_pass(x, y, t, sector_of_pixel, t_min, t_max, first_k, seen, counts, index, fill):
    height, width = sector_of_pixel.shape
    for i in range(x.size):
        if t[i] < t_min or t[i] >= t_max or x[i] >= width or y[i] >= height:
            continue
        s = sector_of_pixel[y[i], x[i]]
        if s < 0:
            continue
        if first_k > 0:
            if seen[y[i], x[i]] >= first_k:
                continue
            seen[y[i], x[i]] += 1
        if index.size == 0:
            counts[s + 1] += 1
        else:
            index[fill[s]] = i
            fill[s] += 1


@numba.njit(cache=True)
def sector_split(x: np.ndarray, y: np.ndarray, t: np.ndarray, sector_of_pixel: np.ndarray,
                 t_min: int, t_max: int, n_sectors: int,
                 first_k: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the events grouped by sector (a stable counting sort).

    ``sector_of_pixel`` is (height, width) int16, -1 where a pixel belongs to no
    sector (or is masked). Events outside [t_min, t_max) are dropped, and with
    ``first_k`` > 0 so is every event of a pixel after its first ``first_k``
    (events must be in time order). Returns ``offsets`` (n_sectors + 1) and
    ``index``: sector s holds ``index[offsets[s]:offsets[s + 1]]``, in input order.
    """
    counts = np.zeros(n_sectors + 1, np.int64)
    seen = np.zeros(sector_of_pixel.shape, np.int32)
    none = np.empty(0, np.int64)
    _sector_pass(x, y, t, sector_of_pixel, t_min, t_max, first_k, seen, counts, none, none)
    offsets = np.cumsum(counts)
    fill = offsets[:-1].copy()
    index = np.empty(offsets[-1], np.int64)
    if index.size:
        seen[:] = 0
        _sector_pass(x, y, t, sector_of_pixel, t_min, t_max, first_k, seen, counts, index, fill)
    return offsets, index


@numba.njit(cache=True)
def box_density(d_index: np.ndarray, t_index: np.ndarray, n_d: int, n_t: int,
                radius_d: int, radius_t: int) -> np.ndarray:
    """Eq. 8: events in the (2 radius_d + 1) x (2 radius_t + 1) bins of the d-t
    histogram around each event, the histogram (n_d, n_t) counting the events whose
    bin lies in it and windows clipped at its edges.

    The histogram is kept only between each t column's lowest and highest occupied
    d bin: the ROI is a band along the front, so that is a few percent of the full
    (n_d, n_t) grid, which would cost more to clear than to fill.
    """
    n = d_index.size
    low = np.full(n_t, n_d, np.int64)
    high = np.full(n_t, -1, np.int64)
    for e in range(n):
        i = d_index[e]
        j = t_index[e]
        if 0 <= i < n_d and 0 <= j < n_t:
            low[j] = min(low[j], i)
            high[j] = max(high[j], i)
    # column j's rows low[j]..high[j] as running sums: cells[base[j] + k] counts the
    # events of rows low[j] .. low[j] + k - 1, so a window's column is one difference.
    base = np.zeros(n_t + 1, np.int64)
    for j in range(n_t):
        base[j + 1] = base[j] + (high[j] - low[j] + 2 if high[j] >= low[j] else 0)
    cells = np.zeros(base[n_t], np.int64)
    for e in range(n):
        i = d_index[e]
        j = t_index[e]
        if 0 <= i < n_d and 0 <= j < n_t:
            cells[base[j] + i - low[j] + 1] += 1
    for j in range(n_t):
        for k in range(base[j] + 1, base[j + 1]):
            cells[k] += cells[k - 1]
    out = np.empty(n, np.int64)
    for e in range(n):
        i0 = max(d_index[e] - radius_d, 0)
        i1 = min(d_index[e] + radius_d + 1, n_d)
        j0 = max(t_index[e] - radius_t, 0)
        j1 = min(t_index[e] + radius_t + 1, n_t)
        total = 0
        for j in range(j0, j1):
            r0 = max(i0, low[j])
            r1 = min(i1, high[j] + 1)
            if r1 > r0:
                total += cells[base[j] + r1 - low[j]] - cells[base[j] + r0 - low[j]]
        out[e] = total
    return out


@numba.njit(cache=True)
def slope_walk(d: np.ndarray, t: np.ndarray, start: int, stop: int, step: int,
               reference_d: float, reference_t: float, benchmark_d: float, benchmark_t: float,
               k_tau: float, rho: float, rebase: float, keep: np.ndarray) -> None:
    """Algorithm 1 over events ``start, start + step, ... (stop excluded)`` in time order.

    An event is kept (``keep[i] = True``) when its slope to the reference event is
    within ``rho`` of ``k_tau`` (Eq. 10-11). Once a kept event lies more than
    ``rebase`` (along d) from the benchmark event, the reference slope becomes the
    slope between the two, the benchmark becomes the reference and the event the
    new benchmark.
    """
    for i in range(start, stop, step):
        dt = t[i] - reference_t
        if dt == 0:
            continue
        k = (d[i] - reference_d) / dt
        if abs(k - k_tau) <= rho:
            keep[i] = True
            if abs(d[i] - benchmark_d) > rebase and t[i] != benchmark_t:
                k_tau = (d[i] - benchmark_d) / (t[i] - benchmark_t)
                reference_d = benchmark_d
                reference_t = benchmark_t
                benchmark_d = d[i]
                benchmark_t = t[i]



@numba.njit(cache=True)
def sorted_rate_histogram(t: np.ndarray, t0: int, bin_us: int, n_bins: int) -> np.ndarray:
    """:func:`rate_histogram` of time-ordered ``t`` by a binary search per bin edge
    (no pass over the events, no division per event)."""
    hist = np.zeros(n_bins, np.int64)
    lo = first_at_or_after(t, t0)
    for k in range(n_bins):
        hi = first_at_or_after(t, t0 + (k + 1) * bin_us)
        hist[k] = hi - lo
        lo = hi
    return hist


COUNT_BITS = 10
"""The low bits of :func:`pixel_census`'s per-pixel state count events (saturating;
the rest in an overflow table), the high bits hold the pixel's sector + 1."""


@numba.njit(cache=True)
def pixel_census(x: np.ndarray, y: np.ndarray, t: np.ndarray, sector_of_pixel: np.ndarray,
                 state: np.ndarray, first: int, first_k: int, hot_events: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """One pass over a camera's events: the hot pixels, (height, width) bool, those with
    more than ``hot_events`` events over all of them; each in-sector pixel's
    (``sector_of_pixel`` >= 0) first ``first_k`` events from index ``first`` on, in
    input order: their indices, pixels (y width + x), times (read with the event's
    pixel, from the same record) and sectors; and whether ``t`` never decreases (the
    first events mean something only then).

    ``state`` is scratch, one unsigned integer per pixel wide enough for the sector
    count above :data:`COUNT_BITS` (uint16 up to 62 sectors): sector and count in one
    word, so each event costs one random access to a table that fits in L2.
    """
    height, width = sector_of_pixel.shape
    sectors = sector_of_pixel.ravel()
    size = height * width
    full = (1 << COUNT_BITS) - 1
    for p in range(size):
        state[p] = (sectors[p] + 1) << COUNT_BITS
    overflow = np.zeros(size, np.int32)  # untouched pages are never faulted in
    capacity = first_k * size + 1  # + 1: every event is written at n, kept or not
    kept = np.empty(capacity, np.int64)
    kept_pixel = np.empty(capacity, np.int32)
    kept_t = np.empty(capacity, t.dtype)
    kept_sector = np.empty(capacity, np.int16)
    n = 0
    ordered = True
    saturated = False
    # Events from ``first`` on before the earlier ones: the running count is then the
    # number of the pixel's events seen since ``first``, so one per-pixel word serves
    # the counts, the sector test and the first events.
    start = min(max(first, 0), x.size)
    previous = t[start] if start < x.size else 0
    for i in range(start, x.size):
        xi = np.int64(x[i])
        yi = np.int64(y[i])
        ti = t[i]
        ordered &= ti >= previous
        previous = ti
        if xi < width and yi < height:
            pixel = yi * width + xi
            s = state[pixel]
            count = s & full
            # written every time, kept by advancing n: no branch to mispredict
            kept[n] = i
            kept_pixel[n] = pixel
            kept_t[n] = ti
            kept_sector[n] = (s >> COUNT_BITS) - 1
            keep = (s > full) & (count < first_k)
            if count == full:
                keep &= count + overflow[pixel] < first_k
            n += keep
            if count < full:
                state[pixel] = s + 1
            else:
                overflow[pixel] += 1
                saturated = True
    previous = t[0] if start > 0 else 0
    for i in range(start):
        xi = np.int64(x[i])
        yi = np.int64(y[i])
        ti = t[i]
        ordered &= ti >= previous
        previous = ti
        if xi < width and yi < height:
            pixel = yi * width + xi
            s = state[pixel]
            if s & full < full:
                state[pixel] = s + 1
            else:
                overflow[pixel] += 1
                saturated = True
    if 0 < start < x.size:
        ordered &= t[start] >= t[start - 1]
    hot = np.empty(size, np.bool_)
    for p in range(size):  # branch-free: vectorises
        hot[p] = (state[p] & full) > hot_events
    if saturated:  # rare: the counts past the word's, so that overflow stays untouched else
        for p in range(size):
            if state[p] & full == full:
                hot[p] = full + overflow[p] > hot_events
    return hot.reshape(height, width), kept[:n], kept_pixel[:n], kept_t[:n], kept_sector[:n], ordered


@numba.njit(cache=True)
def _row_of(pixel: int, width: int, inverse_width: float) -> int:
    """pixel // width by a multiplication (an integer division costs tens of cycles):
    the float quotient is off by far less than one row, and a step either way fixes it."""
    v = np.int64(pixel * inverse_width)
    if v * width > pixel:
        v -= 1
    elif (v + 1) * width <= pixel:
        v += 1
    return v


@numba.njit(cache=True)
def group_by_sector(index: np.ndarray, pixel: np.ndarray, t: np.ndarray, sector: np.ndarray,
                    hot: np.ndarray, xb: float, yb: float, n_sectors: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Events (``index``, ``pixel`` = y width + x, time ``t`` and ``sector`` each, as
    :func:`pixel_census` gives them) grouped by sector, a stable counting sort; events
    of ``hot`` pixels ((height, width) bool) are dropped. Returns ``offsets``
    (n_sectors + 1) and, sector s in ``[offsets[s]:offsets[s + 1]]``, the grouped
    indices, pixels, each event's distance d to B = (xb, yb) (as PolarMap.distance_px,
    without reading its table) and its time."""
    width = hot.shape[1]
    hot_pixel = hot.ravel()
    counts = np.zeros(n_sectors + 1, np.int64)
    mine = np.empty(index.size, np.int16)  # the sector, -1 for a hot pixel's event
    for j in range(index.size):
        s = -1 if hot_pixel[pixel[j]] else sector[j]
        mine[j] = s
        counts[s + 1] += 1
    counts[0] = 0
    offsets = np.cumsum(counts)
    fill = offsets[:-1].copy()
    grouped = np.empty(offsets[-1], np.int64)
    grouped_pixel = np.empty(offsets[-1], np.int32)
    grouped_d = np.empty(offsets[-1])
    grouped_t = np.empty(offsets[-1], t.dtype)
    inverse_width = 1.0 / width
    for j in range(index.size):
        s = mine[j]
        if s >= 0:
            p = pixel[j]
            k = fill[s]
            grouped[k] = index[j]
            grouped_pixel[k] = p
            v = _row_of(p, width, inverse_width)
            grouped_d[k] = pixel_distance(p - v * width, v, xb, yb)
            grouped_t[k] = t[j]
            fill[s] = k + 1
    return offsets, grouped, grouped_pixel, grouped_d, grouped_t


@numba.njit(cache=True)
def front_points(pixel: np.ndarray, front: np.ndarray, t: np.ndarray, width: int,
                 xb: float, yb: float, xo: float, yo: float, focal: float,
                 zeta: float) -> tuple[np.ndarray, np.ndarray]:
    """Time (float64) and radius (Eq. 12-14, as PolarMap.radius_m without its table)
    of the events ``front`` (positions into ``pixel`` = y width + x and ``t``)."""
    n = front.size
    t_out = np.empty(n)
    u = np.empty(n)
    v = np.empty(n)
    inverse_width = 1.0 / width
    for k in range(n):
        j = front[k]
        t_out[k] = t[j]
        row = _row_of(pixel[j], width, inverse_width)
        u[k] = pixel[j] - row * width
        v[k] = row
    r_out = np.empty(n)
    for k in range(n):  # a loop of its own, so that it vectorises
        r_out[k] = limb_radius(u[k], v[k], xb, yb, xo, yo, focal, zeta)
    return t_out, r_out


# --- ROI (Eq. 5-7) and slope-iterative extraction (Eq. 8-11) of every sector --------------

@numba.njit(cache=True)
def _window_point(d, t, d_lo, d_hi, bin_us, window_us):
    """Reference point of one annular monitoring window: the median (t, d) of its
    events in the densest ``window_us`` span; (NaN, NaN) with under 5 events."""
    n = 0
    t_min = 0
    t_max = 0
    for i in range(d.size):
        if d[i] >= d_lo and d[i] <= d_hi:
            if n == 0 or t[i] < t_min:
                t_min = t[i]
            if n == 0 or t[i] > t_max:
                t_max = t[i]
            n += 1
    if n < 5:
        return np.nan, np.nan
    n_bins = (t_max - t_min) // bin_us + 1
    hist = np.zeros(n_bins, np.int64)
    for i in range(d.size):
        if d[i] >= d_lo and d[i] <= d_hi:
            hist[(t[i] - t_min) // bin_us] += 1
    span = max(1, window_us // bin_us)
    best = -1
    end = 0
    moving = 0
    for e in range(n_bins + span - 1):  # moving[e]: bins e - span + 1 .. e
        if e < n_bins:
            moving += hist[e]
        if e - span >= 0:
            moving -= hist[e - span]
        if moving > best:
            best = moving
            end = e
    lo = t_min + (end - span + 1) * bin_us
    hi = t_min + (end + 1) * bin_us
    tw = np.empty(n)
    dw = np.empty(n)
    k = 0
    for i in range(d.size):
        if d[i] >= d_lo and d[i] <= d_hi and t[i] >= lo and t[i] < hi:
            tw[k] = t[i]
            dw[k] = d[i]
            k += 1
    if k < 5:
        return np.nan, np.nan
    return median_inplace(tw[:k]), median_inplace(dw[:k])


@numba.njit(cache=True)
def _gaps(d, t, t1, d1, slope, epsilon, out):
    """How far below the band's upper edge each (d, t) lies (Roi.gap)."""
    for i in range(d.size):
        out[i] = d1 + (t[i] - t1) * slope + epsilon - d[i]


@numba.njit(cache=True)
def _band_width(gap, d, t, t1, d1, t2, d2, band_lo, band_hi, growth):
    """q' by expansion (Eq. 6): widen the band in 2 px steps until a step adds less
    than ``growth`` of the events inside (gaps of the events in the ROI's span)."""
    n_steps = int(np.ceil((band_hi + 1e-9 - band_lo) / 2.0))
    delta = (band_lo + 2.0) - band_lo  # np.arange's values: start + i delta
    steps = np.empty(n_steps)
    for k in range(n_steps):
        steps[k] = band_lo + k * delta
    first_step = np.zeros(n_steps + 1, np.int64)
    for i in range(d.size):
        g = gap[i]
        if g >= 0 and t[i] >= t1 and t[i] <= t2 and d[i] >= d1 and d[i] <= d2:
            # the first step >= g (steps are band_lo + 2 k), exactly
            k = n_steps if g > steps[n_steps - 1] else max(int(np.ceil((g - band_lo) / 2.0)), 0)
            while k > 0 and steps[k - 1] >= g:
                k -= 1
            while k < n_steps and steps[k] < g:
                k += 1
            first_step[k] += 1
    inside_prev = first_step[0]
    for k in range(1, n_steps):
        inside = inside_prev + first_step[k]
        if inside - inside_prev < growth * max(inside_prev, 1):
            return steps[k - 1]
        inside_prev = inside
    return steps[n_steps - 1]


@numba.njit(cache=True)
def _slope_iterative(d, t, t1, d1, t2, d2, band, gap, d_bin, t_bin, radius_d, radius_t,
                     seed_separation, slope_tolerance, rebase, front, seeds):
    """Eq. 8-11 and Algorithm 1 on the ROI's candidates: marks S' in ``front``, the
    seeds (t', d', t'', d'') in ``seeds``; returns the size of S'."""
    front[:] = False
    n_c = 0
    for i in range(d.size):
        if (gap[i] >= 0 and gap[i] <= band and t[i] >= t1 and t[i] <= t2 and d[i] >= d1
                and d[i] <= d2):
            n_c += 1
    if n_c < 2:
        return 0
    candidates = np.empty(n_c, np.int64)
    k = 0
    for i in range(d.size):
        if (gap[i] >= 0 and gap[i] <= band and t[i] >= t1 and t[i] <= t2 and d[i] >= d1
                and d[i] <= d2):
            candidates[k] = i
            k += 1
    dc = d[candidates]
    tc = t[candidates]
    d0 = d1 - band
    n_d = int(np.ceil((d2 - d0) / d_bin)) + 1
    t0 = int(t1)
    n_t = (int(t2) - t0) // t_bin + 1
    d_index = np.empty(n_c, np.int64)
    t_index = np.empty(n_c, np.int64)
    for j in range(n_c):
        d_index[j] = int(np.floor((dc[j] - d0) / d_bin))
        t_index[j] = (tc[j] - t0) // t_bin
    density = box_density(d_index, t_index, n_d, n_t, radius_d, radius_t)
    first = np.argmax(density)
    separation = seed_separation * (t2 - t1)
    second = -1
    for j in range(n_c):
        if abs(tc[j] - tc[first]) >= separation and (second < 0 or density[j] > density[second]):
            second = j
    if second < 0:
        return 0
    a, b = (first, second) if tc[first] <= tc[second] else (second, first)
    ta, da, tb, db = float(tc[a]), dc[a], float(tc[b]), dc[b]
    k_tau = (db - da) / (tb - ta)
    if k_tau <= 0:
        return 0
    rho = slope_tolerance * k_tau
    keep = np.zeros(n_c, np.bool_)
    for j in range(n_c):  # middle set S2: slope to the farther of the two seeds
        if tc[j] >= ta and tc[j] <= tb:
            near_a = (tc[j] - ta) >= (tb - tc[j])
            ref_d = da if near_a else db
            ref_t = ta if near_a else tb
            if tc[j] != ref_t and abs((dc[j] - ref_d) / (tc[j] - ref_t) - k_tau) <= rho:
                keep[j] = True
    keep[a] = True
    keep[b] = True
    tcf = tc.astype(np.float64)
    start = first_at_or_after(tcf, ta) - 1  # S1: back in time from t'
    slope_walk(dc, tcf, start, -1, -1, db, tb, da, ta, k_tau, rho, rebase, keep)
    start = first_at_or_after(tcf, np.nextafter(tb, np.inf))  # S3: forward from t''
    slope_walk(dc, tcf, start, n_c, 1, da, ta, db, tb, k_tau, rho, rebase, keep)
    size = 0
    for j in range(n_c):
        if keep[j]:
            front[candidates[j]] = True
            size += 1
    seeds[0], seeds[1], seeds[2], seeds[3] = ta, da, tb, db
    return size


@numba.njit(cache=True)
def extract_fronts(d: np.ndarray, t: np.ndarray, offsets: np.ndarray, todo: np.ndarray,
                   d_start: np.ndarray, d_end: np.ndarray, window_width: float, bin_us: int,
                   window_us: int, band_lo: float, band_hi: float, growth: float,
                   tolerance: float, d_bin: float, radius_d: int, radius_t: int,
                   seed_separation: float, slope_tolerance: float, rebase: float,
                   min_front: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The ROI (Eq. 5-7) and the front S' (Eq. 8-11, Algorithm 1) of every sector.

    Sector s holds ``d[offsets[s]:offsets[s + 1]]``, ``t[...]`` (time order); only
    sectors with ``todo[s]`` are searched, their monitoring windows starting at
    ``d_start[s]`` and ending at ``d_end[s]``. Returns per sector a status (0: ok,
    1: no front in the monitoring windows, 2: too few front events, -1: not
    searched), the ROI (t1, d1, t2, d2, q', epsilon; NaN if none), the seeds
    (t', d', t'', d''; NaN if none) and, per event, whether it is in S'.
    """
    n_sectors = offsets.size - 1
    status = np.full(n_sectors, -1, np.int64)
    rois = np.full((n_sectors, 6), np.nan)
    seeds = np.full((n_sectors, 4), np.nan)
    front = np.zeros(d.size, np.bool_)
    for s in range(n_sectors):
        if not todo[s]:
            continue
        # Every window and the ROI lie within [d_start, d_end], and the ROI within [t1, t2]:
        # the passes below go over the sector's events there only (in order, so the
        # result is that of all of them; the census ahead of the front is most of a
        # live chain's sector).
        reach = _within(d, offsets[s], offsets[s + 1], d_start[s], d_end[s])
        ds = d[reach]
        ts = t[reach]
        w = window_width
        t1, d1 = _window_point(ds, ts, d_start[s], d_start[s] + w, bin_us, window_us)
        t2, d2 = _window_point(ds, ts, d_end[s] - w, d_end[s], bin_us, window_us)
        mid = 0.5 * (d_start[s] + d_end[s])
        tm, dm = _window_point(ds, ts, mid - w / 2, mid + w / 2, bin_us, window_us)
        if np.isnan(t1) or np.isnan(t2) or np.isnan(tm) or not (t2 > tm > t1):
            status[s] = 1
            continue
        span = _within(ts, 0, ts.size, t1, t2)
        reach = reach[span]
        ds = ds[span]
        ts = ts[span]
        line_mid = d1 + (tm - t1) * (d2 - d1) / (t2 - t1)
        # epsilon starts from the measured sag of the (decelerating) front above its chord.
        epsilon = max(dm - line_mid, 0.0) + tolerance
        slope = (d2 - d1) / (t2 - t1)
        gap = np.empty(ds.size)
        mine = np.zeros(ds.size, np.bool_)
        seed = np.full(4, np.nan)
        band = band_hi
        status[s] = 0
        for _ in range(2):  # Eq. 7: one correction of epsilon from the extracted front
            _gaps(ds, ts, t1, d1, slope, epsilon, gap)
            band = _band_width(gap, ds, ts, t1, d1, t2, d2, band_lo, band_hi, growth)
            size = _slope_iterative(ds, ts, t1, d1, t2, d2, band, gap, d_bin, bin_us, radius_d,
                                    radius_t, seed_separation, slope_tolerance, rebase, mine,
                                    seed)
            if size < min_front:
                status[s] = 2
                break
            # The 2nd and 98th percentiles of the front's gaps stand for min and max.
            front_gap = gap[mine]
            near = percentile_inplace(front_gap, 2.0)
            far = percentile_inplace(front_gap, 98.0)
            corrected = epsilon
            if near < tolerance and far + (tolerance - near) <= band - tolerance:
                corrected = epsilon + (tolerance - near)
            elif far > band - tolerance and near - (far - band + tolerance) >= tolerance:
                corrected = epsilon - (far - band + tolerance)
            if abs(corrected - epsilon) < 0.5:
                break
            epsilon = corrected
        rois[s, 0], rois[s, 1], rois[s, 2], rois[s, 3] = t1, d1, t2, d2
        rois[s, 4], rois[s, 5] = band, epsilon
        if status[s] == 0:
            seeds[s] = seed
            for j in range(mine.size):
                if mine[j]:
                    front[reach[j]] = True
    return status, rois, seeds, front


@numba.njit(cache=True)
def _within(values: np.ndarray, start: int, stop: int, lo: float, hi: float) -> np.ndarray:
    """The indices i in [start, stop) with lo <= values[i] <= hi, in order."""
    out = np.empty(stop - start, np.int64)
    n = 0
    for i in range(start, stop):
        out[n] = i
        n += (values[i] >= lo) & (values[i] <= hi)
    return out[:n]
