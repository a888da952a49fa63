"""Numba kernels of the measurement chain: whole arrays in, whole arrays out.

Each kernel has a plain NumPy reference in tests/naive.py that the tests check it
against. The Python that owns their state is in polar.py, extract.py and
uncertainty.py.
"""

from __future__ import annotations

import numba
import numpy as np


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
def dt_histogram(d: np.ndarray, t: np.ndarray, d0: float, d_bin: float, n_d: int,
                 t0: int, t_bin: int, n_t: int) -> np.ndarray:
    """The d-t histogram: (n_d, n_t) int32 counts; row k is d in [d0 + k d_bin, ...)."""
    hist = np.zeros((n_d, n_t), np.int32)
    for i in range(d.size):
        kd = int(np.floor((d[i] - d0) / d_bin))
        kt = (t[i] - t0) // t_bin
        if 0 <= kd < n_d and 0 <= kt < n_t:
            hist[kd, kt] += 1
    return hist


@numba.njit(cache=True)
def box_density(d_index: np.ndarray, t_index: np.ndarray, hist: np.ndarray,
                radius_d: int, radius_t: int) -> np.ndarray:
    """Eq. 8: events in the (2 radius_d + 1) x (2 radius_t + 1) bins around each event.

    ``hist`` is the d-t histogram the indices point into; a summed-area table makes
    each lookup O(1). Windows are clipped at the histogram's edges.
    """
    n_d, n_t = hist.shape
    area = np.zeros((n_d + 1, n_t + 1), np.int64)
    for i in range(n_d):
        row = 0
        for j in range(n_t):
            row += hist[i, j]
            area[i + 1, j + 1] = area[i, j + 1] + row
    out = np.empty(d_index.size, np.int64)
    for k in range(d_index.size):
        i0 = max(d_index[k] - radius_d, 0)
        i1 = min(d_index[k] + radius_d + 1, n_d)
        j0 = max(t_index[k] - radius_t, 0)
        j1 = min(t_index[k] + radius_t + 1, n_t)
        out[k] = area[i1, j1] - area[i0, j1] - area[i1, j0] + area[i0, j0]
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
def _limb_radius(xa: float, ya: float, xb: float, yb: float, xo: float, yo: float,
                 f: float, zeta: float) -> float:
    ca2 = (xo - xa) ** 2 + (yo - ya) ** 2 + f * f
    cb2 = (xo - xb) ** 2 + (yo - yb) ** 2 + f * f
    ab2 = (xa - xb) ** 2 + (ya - yb) ** 2
    c = (ca2 + cb2 - ab2) / (2.0 * np.sqrt(ca2 * cb2))
    c = min(1.0, max(-1.0, c))
    return zeta * np.sin(np.arccos(c))


@numba.njit(cache=True)
def radius_bounds(xa: np.ndarray, ya: np.ndarray, xb: float, yb: float, xo: float, yo: float,
                  f: float, zeta: float, err_f: float, err_o: float, err_a: float,
                  err_pi: float, err_zeta: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 21: least and greatest radius over the corners of the error box, per point.

    The box is f +- err_f, (xo, yo) +- err_o, A +- err_a (both axes), the
    reprojection error +- err_pi applied to A and B together (both axes), and
    zeta +- err_zeta: 2^8 corners per point.
    """
    n = xa.size
    lo = np.empty(n)
    hi = np.empty(n)
    s = np.empty(8)
    for i in range(n):
        best_lo = np.inf
        best_hi = -np.inf
        for corner in range(256):
            for b in range(8):
                s[b] = 1.0 if (corner >> b) & 1 else -1.0
            pix = s[5] * err_pi
            piy = s[6] * err_pi
            r = _limb_radius(xa[i] + s[3] * err_a + pix, ya[i] + s[4] * err_a + piy,
                             xb + pix, yb + piy, xo + s[1] * err_o, yo + s[2] * err_o,
                             f + s[0] * err_f, zeta + s[7] * err_zeta)
            best_lo = min(best_lo, r)
            best_hi = max(best_hi, r)
        lo[i] = best_lo
        hi[i] = best_hi
    return lo, hi
