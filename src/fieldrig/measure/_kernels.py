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


@numba.njit(cache=True, error_model="numpy")
def _limb_radius(xa: float, ya: float, xb: float, yb: float, xo: float, yo: float,
                 f: float, zeta: float) -> float:
    """Eq. 12-14, r = zeta sin(theta), with sin(theta) = |CA x CB| / (|CA| |CB|):
    the same angle as Eq. 13's arccos, without its loss of precision near 0.
    numpy's error model (the divisor is never 0: f > 0): without Python's
    zero-division check the loops that call it vectorise."""
    ax = xa - xo
    ay = ya - yo
    bx = xb - xo
    by = yb - yo
    cx = ay * f - f * by
    cy = f * bx - ax * f
    cz = ax * by - ay * bx
    cross = np.sqrt(cx * cx + cy * cy + cz * cz)
    return zeta * cross / np.sqrt((ax * ax + ay * ay + f * f) * (bx * bx + by * by + f * f))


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
    lo = np.full(n, np.inf)
    hi = np.full(n, -np.inf)
    s = np.empty(8)
    # Corners outside, points inside: the loop over points vectorises; each point
    # still meets the corners in the same order, so the same bounds.
    for corner in range(256):
        for b in range(8):
            s[b] = 1.0 if (corner >> b) & 1 else -1.0
        pix = s[5] * err_pi
        piy = s[6] * err_pi
        shift_x = s[3] * err_a
        shift_y = s[4] * err_a
        xb_c = xb + pix
        yb_c = yb + piy
        xo_c = xo + s[1] * err_o
        yo_c = yo + s[2] * err_o
        f_c = f + s[0] * err_f
        zeta_c = zeta + s[7] * err_zeta
        for i in range(n):
            r = _limb_radius(xa[i] + shift_x + pix, ya[i] + shift_y + piy, xb_c, yb_c, xo_c,
                             yo_c, f_c, zeta_c)
            lo[i] = min(lo[i], r)
            hi[i] = max(hi[i], r)
    return lo, hi


@numba.njit(cache=True)
def _distance(u: float, v: float, xb: float, yb: float) -> float:
    """d of pixel (u, v): its distance to B = (xb, yb)."""
    dx = u - xb
    dy = v - yb
    return np.sqrt(dx * dx + dy * dy)


@numba.njit(cache=True)
def _tangent_above(cx: float, cy: float, w: np.ndarray, position: np.ndarray, qx: float,
                   qy: float, qz: float, ground_z: float) -> bool:
    """Whether the ray through camera coordinates (cx, cy, 1) (world rotation ``w``)
    passes closest to the blast centre (CQ = (qx, qy, qz)) above the ground."""
    rx = w[0, 0] * cx + w[0, 1] * cy + w[0, 2]
    ry = w[1, 0] * cx + w[1, 1] * cy + w[1, 2]
    rz = w[2, 0] * cx + w[2, 1] * cy + w[2, 2]
    norm2 = rx * rx + ry * ry + rz * rz
    # height of the tangent point: C_z + r_z (r . CQ) / |r|^2
    return position[2] + rz * (rx * qx + ry * qy + rz * qz) / norm2 > ground_z


@numba.njit(cache=True)
def _degrees(alpha: float) -> float:
    """atan2's radians as degrees in [0, 360)."""
    a = alpha * (180.0 / np.pi)
    return a + 360.0 if a < 0.0 else a


@numba.njit(cache=True)
def _sector_of(a: float, first_sector_deg: float, spacing: float, n_sectors: int,
               half_width: float) -> int:
    """The nearest sector centre to angle ``a`` (degrees) within ``half_width``, or -1."""
    rel = (a - first_sector_deg) / spacing
    k = np.floor(rel + 0.5)  # the nearest centre, in floats: no integer modulo
    off = abs(rel - k) * spacing
    k -= n_sectors * np.floor(k / n_sectors)
    return int(k) if off <= half_width else -1


@numba.njit(cache=True)
def polar_tables(alpha: np.ndarray, xb: float, yb: float, xo: float, yo: float,
                 focal: float, zeta: float, world_from_camera: np.ndarray, position: np.ndarray,
                 centre: np.ndarray, ground_z: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel tables of one camera: d, radius (Eq. 12-14), visible; and alpha.

    ``alpha`` (height, width) holds atan2(y - yb, x - xb) in radians on entry and in
    degrees [0, 360) on return (pixel axes, y down). A pixel is visible when its
    ray's closest point to the blast centre (the limb's tangent point) is above the
    ground. The chain itself needs only :func:`sector_table`; these are for the live
    path and the report.
    """
    height, width = alpha.shape
    distance = np.empty((height, width))
    radius = np.empty((height, width))
    visible = np.empty((height, width), np.bool_)
    qx = centre[0] - position[0]
    qy = centre[1] - position[1]
    qz = centre[2] - position[2]
    ray_x = np.empty(width)
    for u in range(width):
        ray_x[u] = (u - xo) / focal
    # One simple loop per table and row, so that each vectorises.
    for v in range(height):
        for u in range(width):
            distance[v, u] = _distance(u, v, xb, yb)
        for u in range(width):
            radius[v, u] = _limb_radius(u, v, xb, yb, xo, yo, focal, zeta)
        cy = (v - yo) / focal
        for u in range(width):
            visible[v, u] = _tangent_above(ray_x[u], cy, world_from_camera, position, qx, qy,
                                           qz, ground_z)
        for u in range(width):
            alpha[v, u] = _degrees(alpha[v, u])
    return distance, radius, visible


@numba.njit(cache=True)
def sector_table(alpha: np.ndarray, xb: float, yb: float, xo: float, yo: float, focal: float,
                 world_from_camera: np.ndarray, position: np.ndarray, centre: np.ndarray,
                 ground_z: float, first_sector_deg: float, n_sectors: int,
                 sector_width_deg: float) -> np.ndarray:
    """Each pixel's sector (int16): the nearest sector centre to its alpha within half
    a sector width, -1 if none or if the pixel is not visible (see :func:`polar_tables`,
    the same arithmetic) or within 1 px of B. ``alpha`` holds atan2(y - yb, x - xb)
    in radians (NumPy's arctan2 over the image is SIMD-vectorised, several times
    faster than a scalar atan2 per pixel here); it is not changed. Only in-sector
    pixels pay for the visibility test."""
    height, width = alpha.shape
    sector = np.empty((height, width), np.int16)
    spacing = 360.0 / n_sectors
    half_width = sector_width_deg / 2
    qx = centre[0] - position[0]
    qy = centre[1] - position[1]
    qz = centre[2] - position[2]
    nearest = np.empty(width, np.int64)
    for v in range(height):
        for u in range(width):  # branch-free: vectorises
            nearest[u] = _sector_of(_degrees(alpha[v, u]), first_sector_deg, spacing,
                                    n_sectors, half_width)
        cy = (v - yo) / focal
        for u in range(width):
            k = nearest[u]
            if k >= 0 and (_distance(u, v, xb, yb) < 1.0 or not _tangent_above(
                    (u - xo) / focal, cy, world_from_camera, position, qx, qy, qz, ground_z)):
                k = -1
            sector[v, u] = k
    return sector


@numba.njit(cache=True)
def _residuals(x: np.ndarray, y: np.ndarray, coefficients: np.ndarray, out: np.ndarray) -> None:
    # Horner's scheme one coefficient at a time over all points: the same operations
    # in the same order per point as a per-point loop, but the inner loop vectorises.
    # A cubic and a quintic (the defaults) in one pass, the same operations again.
    m = coefficients.size
    n = x.size
    if m == 4:
        c0, c1, c2, c3 = coefficients[0], coefficients[1], coefficients[2], coefficients[3]
        for i in range(n):
            xi = x[i]
            out[i] = y[i] - (((c3 * xi + c2) * xi + c1) * xi + c0)
        return
    if m == 6:
        c0, c1, c2 = coefficients[0], coefficients[1], coefficients[2]
        c3, c4, c5 = coefficients[3], coefficients[4], coefficients[5]
        for i in range(n):
            xi = x[i]
            out[i] = y[i] - (((((c5 * xi + c4) * xi + c3) * xi + c2) * xi + c1) * xi + c0)
        return
    c = coefficients[m - 1]
    for i in range(n):
        out[i] = c
    for k in range(m - 2, -1, -1):
        c = coefficients[k]
        for i in range(n):
            out[i] = out[i] * x[i] + c
    for i in range(n):
        out[i] = y[i] - out[i]


@numba.njit(cache=True)
def _select(values: np.ndarray, k: int) -> float:
    """Hoare's selection: reorders ``values`` so that values[:k] <= values[k] <=
    values[k + 1:], and returns values[k] (the k-th smallest)."""
    lo = 0
    hi = values.size - 1
    while hi > lo:
        pivot = values[(lo + hi) // 2]
        i = lo
        j = hi
        while i <= j:
            while values[i] < pivot:
                i += 1
            while values[j] > pivot:
                j -= 1
            if i <= j:
                values[i], values[j] = values[j], values[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return values[k]


@numba.njit(cache=True)
def _select_near(values: np.ndarray, k: int, guess: float) -> float:
    """:func:`_select` (the same k-th value, the same partition around it), first
    splitting ``values`` at ``guess``, a value expected near the answer: the selection
    then works on the small side that holds it."""
    i = 0
    j = values.size - 1
    while True:  # values < guess to the front (bounds checked: guess need not occur)
        while i <= j and values[i] < guess:
            i += 1
        while i <= j and not values[j] < guess:
            j -= 1
        if i >= j:
            break
        values[i], values[j] = values[j], values[i]
        i += 1
        j -= 1
    if k < i:
        return _select(values[:i], k)
    return _select(values[i:], k - i)


@numba.njit(cache=True)
def median_inplace(values: np.ndarray, guess: float = np.nan) -> float:
    """np.median of ``values`` (NaN if empty) by selection, no sort and no copy:
    ``values`` is reordered. A ``guess`` near the median (the last round's, say) only
    makes it faster."""
    n = values.size
    if n == 0:
        return np.nan
    k = n // 2
    upper = _select(values, k) if np.isnan(guess) else _select_near(values, k, guess)
    if n % 2:
        return upper
    lower = values[0]
    for j in range(1, k):
        lower = max(lower, values[j])
    return 0.5 * (lower + upper)


@numba.njit(cache=True)
def percentile_inplace(values: np.ndarray, q: float) -> float:
    """np.percentile(values, q) (its default 'linear' method, same rounding) of a
    non-empty ``values`` by selection: ``values`` is reordered."""
    n = values.size
    virtual = (n - 1) * (q / 100)
    below = np.floor(virtual)
    if virtual >= n - 1:
        return values.max()
    k = int(below)
    previous = _select(values, k)
    following = values[k + 1]
    for j in range(k + 2, n):
        following = min(following, values[j])
    gamma = virtual - below
    diff = following - previous
    if gamma >= 0.5:
        return following - diff * (1 - gamma)
    return previous + diff * gamma


@numba.njit(cache=True)
def percentile_of(values: np.ndarray, q: float, scratch: np.ndarray) -> float:
    """:func:`percentile_inplace` (np.percentile's default method) of a non-empty
    ``values`` by :func:`select_counting`, which gives the two order statistics it
    interpolates between: ``values`` is not changed, ``scratch`` is."""
    n = values.size
    virtual = (n - 1) * (q / 100)
    below = np.floor(virtual)
    if virtual >= n - 1:
        return values.max()
    k = int(below)
    following, previous = select_counting(values, k + 1, scratch)
    gamma = virtual - below
    diff = following - previous
    if gamma >= 0.5:
        return following - diff * (1 - gamma)
    return previous + diff * gamma


@numba.njit(cache=True)
def near_window(t: np.ndarray, r: np.ndarray, centre: float,
                half_width: float) -> tuple[np.ndarray, np.ndarray]:
    """t and r (float64, in order) of the points with |r - centre| <= half_width."""
    n = 0
    for i in range(r.size):  # branch-free: vectorises
        n += abs(r[i] - centre) <= half_width
    t_near = np.empty(n)
    r_near = np.empty(n)
    k = 0
    for i in range(r.size):
        if abs(r[i] - centre) <= half_width:
            t_near[k] = t[i]
            r_near[k] = r[i]
            k += 1
    return t_near, r_near


@numba.njit(cache=True)
def _narrow(values: np.ndarray, k: int, lo: float, hi: float, below: int, upto: int,
            scratch: np.ndarray) -> tuple[float, float]:
    """(k-th smallest, (k-1)-th smallest or -inf) of ``values`` given a bracket [lo, hi)
    that holds rank k: ``below`` values lie under lo, ``upto`` under hi (below <= k <
    upto). Each pass places two pivots where the values in the bracket, taken as
    evenly spread, would put ranks k -+ 24 and counts the values under each
    (branch-free: vectorises), keeping the part that holds rank k; once it holds few
    values (or after 24 passes) those are copied out and selected from. The branches
    a partition mispredicts on every other value are what this avoids."""
    n = values.size
    for _ in range(24):
        inside = upto - below
        if inside <= 64:
            break
        span = hi - lo
        p1 = lo + span * (max(k - below - 24, 0) / inside)
        p2 = lo + span * (min(k - below + 25, inside) / inside)
        if not (lo < p1 or p2 < hi) or not p1 <= p2:
            break
        c1 = 0
        c2 = 0
        for i in range(n):
            v = values[i]
            c1 += v < p1
            c2 += v < p2
        if k < c1:
            hi = p1
            upto = c1
        elif k < c2:
            lo = p1
            hi = p2
            below = c1
            upto = c2
        else:
            lo = p2
            below = c2
    lower = -np.inf
    j = 0
    for i in range(n):  # branch-free: half the values are below lo, at random
        v = values[i]
        scratch[j] = v
        j += (v >= lo) & (v < hi)
        lower = max(lower, v if v < lo else -np.inf)
    upper = _select(scratch[:j], k - below)
    for q in range(k - below):
        lower = max(lower, scratch[q])
    return upper, lower


@numba.njit(cache=True)
def select_counting(values: np.ndarray, k: int, scratch: np.ndarray) -> tuple[float, float]:
    """(k-th smallest, (k-1)-th smallest; -inf for k = 0) of ``values``, which are
    left as they are; ``scratch`` (at least values.size) is overwritten. The exact
    order statistics of a full selection, by counting passes (:func:`_narrow`) from
    the bracket [min, max]."""
    lo = values.min()
    hi = values.max()
    if not lo < hi:  # all equal (or NaN): a selection of everything
        scratch[:values.size] = values
        upper = _select(scratch[:values.size], k)
        lower = -np.inf
        for j in range(k):
            lower = max(lower, scratch[j])
        return upper, lower
    return _narrow(values, k, lo, np.nextafter(hi, np.inf), 0, values.size, scratch)


@numba.njit(cache=True)
def median_of(values: np.ndarray, scratch: np.ndarray, guess: float = np.nan,
              width: float = 0.0) -> float:
    """np.median of ``values`` (NaN if empty) by :func:`select_counting`: ``values``
    is not changed, ``scratch`` (at least as long) is. With a ``guess`` within
    ``width`` of the median (the last round's, say) the counting starts from the
    bracket guess +- width when it holds the median: the same answer, sooner."""
    n = values.size
    if n == 0:
        return np.nan
    k = n // 2
    if not np.isnan(guess) and width > 0:
        lo = guess - width
        hi = guess + width
        below = 0
        upto = 0
        for i in range(n):  # branch-free: vectorises
            v = values[i]
            below += v < lo
            upto += v < hi
        if below <= k < upto:
            upper, lower = _narrow(values, k, lo, hi, below, upto, scratch)
            return upper if n % 2 else 0.5 * (lower + upper)
    upper, lower = select_counting(values, k, scratch)
    return upper if n % 2 else 0.5 * (lower + upper)


@numba.njit(cache=True, fastmath={"reassoc", "contract"})
def _sums4(x: np.ndarray, y: np.ndarray, weight: np.ndarray, moments: np.ndarray,
           aty: np.ndarray) -> None:
    """:func:`_normal_fit`'s sums for m = 4 (a cubic) in one pass, each in a register."""
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = 0.0
    b0 = b1 = b2 = b3 = 0.0
    for i in range(x.size):
        xi = x[i]
        wi = weight[i]
        x2 = xi * xi
        x3 = x2 * xi
        a0 += wi
        a1 += wi * xi
        a2 += wi * x2
        a3 += wi * x3
        a4 += wi * (x2 * x2)
        a5 += wi * (x2 * x3)
        a6 += wi * (x3 * x3)
        wy = wi * y[i]
        b0 += wy
        b1 += wy * xi
        b2 += wy * x2
        b3 += wy * x3
    moments[0], moments[1], moments[2], moments[3] = a0, a1, a2, a3
    moments[4], moments[5], moments[6] = a4, a5, a6
    aty[0], aty[1], aty[2], aty[3] = b0, b1, b2, b3


@numba.njit(cache=True, fastmath={"reassoc", "contract"})
def _sums6(x: np.ndarray, y: np.ndarray, weight: np.ndarray, moments: np.ndarray,
           aty: np.ndarray) -> None:
    """:func:`_normal_fit`'s sums for m = 6 (a quintic) in one pass, each in a register."""
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = a8 = a9 = a10 = 0.0
    b0 = b1 = b2 = b3 = b4 = b5 = 0.0
    for i in range(x.size):
        xi = x[i]
        wi = weight[i]
        x2 = xi * xi
        x3 = x2 * xi
        x4 = x2 * x2
        x5 = x4 * xi
        a0 += wi
        a1 += wi * xi
        a2 += wi * x2
        a3 += wi * x3
        a4 += wi * x4
        a5 += wi * x5
        a6 += wi * (x3 * x3)
        a7 += wi * (x4 * x3)
        a8 += wi * (x4 * x4)
        a9 += wi * (x5 * x4)
        a10 += wi * (x5 * x5)
        wy = wi * y[i]
        b0 += wy
        b1 += wy * xi
        b2 += wy * x2
        b3 += wy * x3
        b4 += wy * x4
        b5 += wy * x5
    moments[0], moments[1], moments[2], moments[3], moments[4], moments[5] = a0, a1, a2, a3, a4, a5
    moments[6], moments[7], moments[8], moments[9], moments[10] = a6, a7, a8, a9, a10
    aty[0], aty[1], aty[2], aty[3], aty[4], aty[5] = b0, b1, b2, b3, b4, b5


@numba.njit(cache=True, fastmath={"reassoc"})
def _sums(x: np.ndarray, y: np.ndarray, weight: np.ndarray, m: int, scratch: np.ndarray,
          moments: np.ndarray, aty: np.ndarray) -> None:
    """The weighted moments sum w x^k (k < 2m - 1) and sums w y x^k (k < m) of the
    normal equations. For a cubic and a quintic (the defaults) one pass with every
    sum in a register (:func:`_sums4`, :func:`_sums6`); else one pass per sum, each
    summing ``scratch`` (w x^k or w y x^k, overwritten) and multiplying it by x for
    the next. Reassociation allowed here only, so that the sums vectorise."""
    if m == 4:
        _sums4(x, y, weight, moments, aty)
        return
    if m == 6:
        _sums6(x, y, weight, moments, aty)
        return
    n = x.size
    for i in range(n):
        scratch[i] = weight[i]
    for k in range(2 * m - 1):
        total = 0.0
        for i in range(n):
            s = scratch[i]
            total += s
            scratch[i] = s * x[i]
        moments[k] = total
    for i in range(n):
        scratch[i] = weight[i] * y[i]
    for a in range(m):
        total = 0.0
        for i in range(n):
            s = scratch[i]
            total += s
            scratch[i] = s * x[i]
        aty[a] = total


@numba.njit(cache=True)
def _normal_fit(x: np.ndarray, y: np.ndarray, weight: np.ndarray, m: int,
                scratch: np.ndarray, ata: np.ndarray, aty: np.ndarray) -> np.ndarray:
    """Weighted least squares of degree m - 1 through the normal equations.

    The normal matrix of a polynomial is Hankel, entry (a, b) the weighted moment
    of x^(a + b): 2m - 1 moments and m right-hand sides (:func:`_sums`; x scaled to
    about [-1, 1]; ``scratch`` as long as x, overwritten). Points of weight 0 take
    no part. Solved by Gaussian elimination with partial pivoting, as LAPACK's gesv.
    """
    moments = np.empty(2 * m - 1)
    _sums(x, y, weight, m, scratch, moments, aty)
    for a in range(m):
        for b in range(m):
            ata[a, b] = moments[a + b]
    return _solve(ata, aty)


@numba.njit(cache=True)
def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a^-1 b by Gaussian elimination with partial pivoting (``a`` and ``b`` are
    overwritten; a small dense system, no LAPACK call)."""
    m = b.size
    for col in range(m):
        pivot = col
        for row in range(col + 1, m):
            if abs(a[row, col]) > abs(a[pivot, col]):
                pivot = row
        if pivot != col:
            for j in range(m):
                a[col, j], a[pivot, j] = a[pivot, j], a[col, j]
            b[col], b[pivot] = b[pivot], b[col]
        inverse = 1.0 / a[col, col]
        for row in range(col + 1, m):
            factor = a[row, col] * inverse
            for j in range(col + 1, m):
                a[row, j] -= factor * a[col, j]
            b[row] -= factor * b[col]
    out = np.empty(m)
    for row in range(m - 1, -1, -1):
        total = b[row]
        for j in range(row + 1, m):
            total -= a[row, j] * out[j]
        out[row] = total / a[row, row]
    return out


@numba.njit(cache=True, error_model="numpy")
def _quantile_weights(residual: np.ndarray, inlier: np.ndarray, quantile: float,
                      floor: float, weight: np.ndarray) -> None:
    """IRLS weights of the ``quantile`` fit: (quantile or 1 - quantile, by the
    residual's sign) / max(|residual|, floor) on the inliers, 0 elsewhere; branch-free
    (numpy's error model: no zero-division check, which would keep the loop scalar;
    ``floor`` > 0)."""
    low = 1.0 - quantile
    for i in range(residual.size):
        r = residual[i]
        d = abs(r)
        w = (quantile if r >= 0 else low) / (d if d > floor else floor)
        weight[i] = w if inlier[i] else 0.0


@numba.njit(cache=True, fastmath={"reassoc", "contract"}, error_model="numpy")
def _quantile_sums4(x: np.ndarray, y: np.ndarray, c: np.ndarray, inlier: np.ndarray,
                    quantile: float, floor: float, moments: np.ndarray, aty: np.ndarray) -> None:
    """One quantile-reweighting step's sums for a cubic in one pass: each point's
    residual from ``c``, its :func:`_quantile_weights` weight and :func:`_sums4`'s sums
    (numpy's error model, so that the division vectorises)."""
    c0, c1, c2, c3 = c[0], c[1], c[2], c[3]
    low = 1.0 - quantile
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = 0.0
    b0 = b1 = b2 = b3 = 0.0
    for i in range(x.size):
        xi = x[i]
        yi = y[i]
        r = yi - (((c3 * xi + c2) * xi + c1) * xi + c0)
        d = abs(r)
        wi = (quantile if r >= 0 else low) / (d if d > floor else floor)
        wi = wi if inlier[i] else 0.0
        x2 = xi * xi
        x3 = x2 * xi
        a0 += wi
        a1 += wi * xi
        a2 += wi * x2
        a3 += wi * x3
        a4 += wi * (x2 * x2)
        a5 += wi * (x2 * x3)
        a6 += wi * (x3 * x3)
        wy = wi * yi
        b0 += wy
        b1 += wy * xi
        b2 += wy * x2
        b3 += wy * x3
    moments[0], moments[1], moments[2], moments[3] = a0, a1, a2, a3
    moments[4], moments[5], moments[6] = a4, a5, a6
    aty[0], aty[1], aty[2], aty[3] = b0, b1, b2, b3


@numba.njit(cache=True, fastmath={"reassoc", "contract"}, error_model="numpy")
def _quantile_sums6(x: np.ndarray, y: np.ndarray, c: np.ndarray, inlier: np.ndarray,
                    quantile: float, floor: float, moments: np.ndarray, aty: np.ndarray) -> None:
    """:func:`_quantile_sums4` for a quintic (:func:`_sums6`'s sums)."""
    c0, c1, c2, c3, c4, c5 = c[0], c[1], c[2], c[3], c[4], c[5]
    low = 1.0 - quantile
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = a8 = a9 = a10 = 0.0
    b0 = b1 = b2 = b3 = b4 = b5 = 0.0
    for i in range(x.size):
        xi = x[i]
        yi = y[i]
        r = yi - (((((c5 * xi + c4) * xi + c3) * xi + c2) * xi + c1) * xi + c0)
        d = abs(r)
        wi = (quantile if r >= 0 else low) / (d if d > floor else floor)
        wi = wi if inlier[i] else 0.0
        x2 = xi * xi
        x3 = x2 * xi
        x4 = x2 * x2
        x5 = x4 * xi
        a0 += wi
        a1 += wi * xi
        a2 += wi * x2
        a3 += wi * x3
        a4 += wi * x4
        a5 += wi * x5
        a6 += wi * (x3 * x3)
        a7 += wi * (x4 * x3)
        a8 += wi * (x4 * x4)
        a9 += wi * (x5 * x4)
        a10 += wi * (x5 * x5)
        wy = wi * yi
        b0 += wy
        b1 += wy * xi
        b2 += wy * x2
        b3 += wy * x3
        b4 += wy * x4
        b5 += wy * x5
    moments[0], moments[1], moments[2], moments[3], moments[4], moments[5] = a0, a1, a2, a3, a4, a5
    moments[6], moments[7], moments[8], moments[9], moments[10] = a6, a7, a8, a9, a10
    aty[0], aty[1], aty[2], aty[3], aty[4], aty[5] = b0, b1, b2, b3, b4, b5


@numba.njit(cache=True)
def _quantile_step(x: np.ndarray, y: np.ndarray, coefficients: np.ndarray,
                   residual: np.ndarray, inlier: np.ndarray, quantile: float, floor: float,
                   weight: np.ndarray, scratch: np.ndarray, ata: np.ndarray,
                   aty: np.ndarray) -> np.ndarray:
    """One quantile-reweighting step: the fit with :func:`_quantile_weights` from the
    residuals of ``coefficients``. For a cubic and a quintic residual, weight and
    sums in one pass (:func:`_quantile_sums4`, :func:`_quantile_sums6`; ``residual``
    is then not updated), else from ``residual`` (which must be those of
    ``coefficients``) through :func:`_normal_fit`."""
    m = coefficients.size
    if m == 4 or m == 6:
        moments = np.empty(2 * m - 1)
        if m == 4:
            _quantile_sums4(x, y, coefficients, inlier, quantile, floor, moments, aty)
        else:
            _quantile_sums6(x, y, coefficients, inlier, quantile, floor, moments, aty)
        for a in range(m):
            for b in range(m):
                ata[a, b] = moments[a + b]
        return _solve(ata, aty)
    _quantile_weights(residual, inlier, quantile, floor, weight)
    out = _normal_fit(x, y, weight, m, scratch, ata, aty)
    _residuals(x, y, out, residual)
    return out


@numba.njit(cache=True)
def robust_polyfit(x: np.ndarray, y: np.ndarray, mask: np.ndarray, degree: int,
                   outlier_sigma: float, iterations: int, quantile: float,
                   quantile_iterations: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Polynomial fit (coefficients low to high) with outlier rejection, then a quantile.

    Least squares from ``mask``; each round keeps the points of ``mask`` whose
    residual is within ``outlier_sigma`` x 1.4826 MAD of the inliers' median
    residual (at most ``iterations`` rounds). Then, on the inliers, iteratively
    reweighted least squares moves the curve to the ``quantile`` of the residuals
    (0.5: the median; higher: towards the upper envelope), ``quantile_iterations``
    steps (0: stay with least squares). ``x`` should be scaled to about [-1, 1].
    Returns the coefficients, the inliers and every point's residual y - fit (the
    same numbers as y - numpy.polynomial.polynomial.polyval(x, coefficients)).
    The rounds' fits are :func:`_normal_fit`, the reweighting steps :func:`_quantile_step`,
    the medians :func:`median_of`.
    """
    n = x.size
    m = degree + 1
    inlier = mask.copy()
    updated = np.empty(n, np.bool_)
    work = np.empty(n)
    scratch = np.empty(n)
    weight = np.empty(n)
    ata = np.empty((m, m))
    aty = np.empty(m)
    coefficients = np.zeros(m)
    residual = np.empty(n)
    spread = 1.0
    centre = np.nan
    mad = np.nan
    for _ in range(max(iterations, 1)):
        for i in range(n):
            weight[i] = 1.0 if inlier[i] else 0.0
        coefficients = _normal_fit(x, y, weight, m, scratch, ata, aty)
        _residuals(x, y, coefficients, residual)
        count = 0
        for i in range(n):  # branch-free gather of the inliers' residuals
            work[count] = residual[i]
            count += inlier[i]
        # the last round's median and MAD bracket this round's (width: a tenth of
        # the spread, some 10 % of the points); the answer is the same either way
        centre = median_of(work[:count], scratch, centre, 0.1 * spread)
        for j in range(count):
            work[j] = abs(work[j] - centre)
        mad = median_of(work[:count], scratch, mad, 0.1 * spread)
        spread = max(1.4826 * mad, 1e-9)
        limit = outlier_sigma * spread
        changed = 0
        kept = 0
        for i in range(n):  # branch-free: vectorises
            keep = mask[i] & (abs(residual[i] - centre) <= limit)
            updated[i] = keep
            changed += keep != inlier[i]
            kept += keep
        if changed == 0 or kept <= m:
            break
        inlier, updated = updated, inlier
    floor = 1e-3 * spread
    for _ in range(quantile_iterations):
        coefficients = _quantile_step(x, y, coefficients, residual, inlier, quantile, floor,
                                      weight, scratch, ata, aty)
    if quantile_iterations > 0:
        _residuals(x, y, coefficients, residual)
    return coefficients, inlier, residual


@numba.njit(cache=True)
def scaled_robust_polyfit(t: np.ndarray, r: np.ndarray, degree: int, outlier_sigma: float,
                          iterations: int, quantile: float, quantile_iterations: int
                          ) -> tuple[np.ndarray, np.ndarray, float, float, float, float, float, int]:
    """:func:`fieldrig.measure.fit.robust_polyfit`'s arithmetic on its chosen points:
    time scaled to x = (t - t_mid) / t_scale over [-1, 1] (t_scale at least 1 us),
    :func:`robust_polyfit` of r(x) on all points, and what Psi keeps of it:
    (coefficients, inliers, t_mid, t_scale, the inliers' first and last time, their
    residual rms, their count)."""
    n = t.size
    t_lo = t.min()
    t_hi = t.max()
    t_mid = 0.5 * (t_lo + t_hi)
    t_scale = max(0.5 * (t_hi - t_lo), 1.0)
    x = np.empty(n)
    for i in range(n):
        x[i] = (t[i] - t_mid) / t_scale
    coefficients, kept, residual = robust_polyfit(x, r, np.ones(n, np.bool_), degree,
                                                  outlier_sigma, iterations, quantile,
                                                  quantile_iterations)
    first = np.inf
    last = -np.inf
    squares = 0.0
    count = 0
    for i in range(n):
        if kept[i]:
            first = min(first, t[i])
            last = max(last, t[i])
            squares += residual[i] * residual[i]
            count += 1
    rms = np.sqrt(squares / count) if count else np.nan
    return coefficients, kept, t_mid, t_scale, first, last, rms, count


@numba.njit(cache=True)
def _polyval(coefficients: np.ndarray, x: float) -> float:
    """Horner's scheme in numpy.polynomial.polynomial.polyval's order (same rounding)."""
    m = coefficients.size
    value = coefficients[m - 1]
    for k in range(m - 2, -1, -1):
        value = coefficients[k] + value * x
    return value


@numba.njit(cache=True)
def _sign(value: float) -> float:
    return 1.0 if value > 0 else (-1.0 if value < 0 else value)


@numba.njit(cache=True)
def polynomial_time_at(coefficients: np.ndarray, derivative: np.ndarray, t_mid: float,
                       t_scale: float, t_lo: float, t_hi: float, radius: float) -> float:
    """:meth:`Psi.time_at`: the first time in [t_lo, t_hi] the polynomial reaches
    ``radius`` (NaN if it does not), from a 257-point grid, a linear interpolation
    and three Newton steps. ``derivative`` holds dPsi/dx's coefficients."""
    n_grid = 257
    grid = np.empty(n_grid)
    gap = np.empty(n_grid)
    span = t_hi - t_lo
    middle = 0.5 * (t_hi + t_lo)
    for k in range(n_grid):
        unit = -1.0 + k * (2.0 / (n_grid - 1)) if k < n_grid - 1 else 1.0
        grid[k] = unit * 0.5 * span + middle
        gap[k] = _polyval(coefficients, (grid[k] - t_mid) / t_scale) - radius
    for k in range(n_grid - 1):
        if _sign(gap[k]) != _sign(gap[k + 1]):
            break
    else:
        return grid[0] if gap[0] == 0 else np.nan
    t = grid[k] + (grid[k + 1] - grid[k]) * gap[k] / (gap[k] - gap[k + 1])
    for _ in range(3):  # Newton from the linear interpolation
        slope = _polyval(derivative, (t - t_mid) / t_scale) / t_scale * 1e6 * 1e-6
        if slope == 0:
            break
        step = t - (_polyval(coefficients, (t - t_mid) / t_scale) - radius) / slope
        t = min(max(step, grid[k]), grid[k + 1])
    return t


@numba.njit(cache=True)
def _derivative(coefficients: np.ndarray) -> np.ndarray:
    """Coefficients of d/dx of a polynomial (low to high; [0] for a constant)."""
    m = coefficients.size
    if m < 2:
        return np.zeros(1)
    out = np.empty(m - 1)
    for k in range(1, m):
        out[k - 1] = k * coefficients[k]
    return out


@numba.njit(cache=True)
def local_velocity(coefficients: np.ndarray, derivative: np.ndarray, t_mid: float,
                   t_scale: float, t_lo: float, t_hi: float, t: np.ndarray, r: np.ndarray,
                   radius: float, half_width: float, degree: int, outlier_sigma: float,
                   iterations: int, quantile: float, quantile_iterations: int,
                   check_coverage: bool) -> tuple[float, float]:
    """:func:`fieldrig.measure.fit.velocity_at` in one call: (velocity m/s, time us), NaN
    and NaN when there is none. The first six arguments are the sector's Psi (as in
    :func:`polynomial_time_at`); ``t`` and ``r`` (float64) its front events. The local
    fit is :func:`robust_polyfit` on the points of :func:`near_window`, time scaled
    as ``fit.robust_polyfit`` scales it; the same arithmetic in the same order."""
    if np.isnan(polynomial_time_at(coefficients, derivative, t_mid, t_scale, t_lo, t_hi,
                                   radius)):
        return np.nan, np.nan
    t_near, r_near = near_window(t, r, radius, half_width)
    n = r_near.size
    if n < 4 * (degree + 1):
        return np.nan, np.nan
    if check_coverage:
        work = np.empty(n)
        lo = percentile_of(r_near, 1.0, work)
        hi = percentile_of(r_near, 99.0, work)
        if lo > radius - 0.75 * half_width or hi < radius + 0.75 * half_width:
            return np.nan, np.nan
    first = t_near.min()
    last = t_near.max()
    mid = 0.5 * (first + last)
    scale = max(0.5 * (last - first), 1.0)
    x = np.empty(n)
    for i in range(n):
        x[i] = (t_near[i] - mid) / scale
    local, kept, _ = robust_polyfit(x, r_near, np.ones(n, np.bool_), degree, outlier_sigma,
                                    iterations, quantile, quantile_iterations)
    kept_lo = np.inf
    kept_hi = -np.inf
    for i in range(n):
        if kept[i]:
            kept_lo = min(kept_lo, t_near[i])
            kept_hi = max(kept_hi, t_near[i])
    slope = _derivative(local)
    t_at = polynomial_time_at(local, slope, mid, scale, kept_lo, kept_hi, radius)
    if np.isnan(t_at):
        return np.nan, np.nan
    return _polyval(slope, (t_at - mid) / scale) / scale * 1e6, t_at


@numba.njit(cache=True)
def first_at_or_after(t: np.ndarray, value: int) -> int:
    """np.searchsorted(t, value, "left") on a sorted, possibly strided, array (numpy
    copies a strided array first: a whole camera's times for one index)."""
    lo = 0
    hi = t.size
    while lo < hi:
        mid = (lo + hi) // 2
        if t[mid] < value:
            lo = mid + 1
        else:
            hi = mid
    return lo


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
            grouped_d[k] = _distance(p - v * width, v, xb, yb)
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
        r_out[k] = _limb_radius(u[k], v[k], xb, yb, xo, yo, focal, zeta)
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
        ds = d[offsets[s]:offsets[s + 1]]
        ts = t[offsets[s]:offsets[s + 1]]
        w = window_width
        t1, d1 = _window_point(ds, ts, d_start[s], d_start[s] + w, bin_us, window_us)
        t2, d2 = _window_point(ds, ts, d_end[s] - w, d_end[s], bin_us, window_us)
        mid = 0.5 * (d_start[s] + d_end[s])
        tm, dm = _window_point(ds, ts, mid - w / 2, mid + w / 2, bin_us, window_us)
        if np.isnan(t1) or np.isnan(t2) or np.isnan(tm) or not (t2 > tm > t1):
            status[s] = 1
            continue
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
            front[offsets[s]:offsets[s + 1]] = mine
    return status, rois, seeds, front


@numba.njit(cache=True)
def _interp(v: float, row: np.ndarray, fp: np.ndarray) -> float:
    """np.interp(v, row, fp) of one point (its edge and NaN rules, same rounding)."""
    n = fp.size
    if np.isnan(v):
        return v
    if v < row[0]:
        return fp[0]
    if v > row[n - 1]:
        return fp[n - 1]
    lo = 0
    hi = n
    while lo < hi:  # j = the last index with row[j] <= v
        mid = (lo + hi) // 2
        if v < row[mid]:
            hi = mid
        else:
            lo = mid + 1
    j = lo - 1
    if j == n - 1 or row[j] == v:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (row[j + 1] - row[j])
    value = slope * (v - row[j]) + fp[j]
    if np.isnan(value):
        value = slope * (v - row[j + 1]) + fp[j + 1]
        if np.isnan(value) and fp[j] == fp[j + 1]:
            value = fp[j]
    return value


@numba.njit(cache=True)
def interp_rows(x: np.ndarray, rows: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """np.interp(x[i], xp[rows[i]], fp) for every i (its edge and NaN rules too):
    one call for points on many profiles sharing ``fp``."""
    out = np.empty(x.size)
    for i in range(x.size):
        out[i] = _interp(x[i], xp[rows[i]], fp)
    return out


@numba.njit(cache=True)
def gradient(f: np.ndarray, x: np.ndarray) -> np.ndarray:
    """np.gradient(f, x) of a 1-D ``f`` (at least 2 points): second-order differences
    inside, first-order at the ends, with NumPy's formulas (its uniform-spacing one
    when every step of ``x`` is the same), so the same numbers."""
    n = f.size
    dx = np.empty(n - 1)
    for i in range(n - 1):
        dx[i] = x[i + 1] - x[i]
    uniform = True
    for i in range(1, n - 1):
        uniform &= dx[i] == dx[0]
    out = np.empty(n)
    if uniform:
        for i in range(1, n - 1):
            out[i] = (f[i + 1] - f[i - 1]) / (2.0 * dx[0])
    else:
        for i in range(1, n - 1):
            dx1 = dx[i - 1]
            dx2 = dx[i]
            a = -dx2 / (dx1 * (dx1 + dx2))
            b = (dx2 - dx1) / (dx1 * dx2)
            c = dx1 / (dx2 * (dx1 + dx2))
            out[i] = a * f[i - 1] + b * f[i] + c * f[i + 1]
    out[0] = (f[1] - f[0]) / dx[0]
    out[n - 1] = (f[n - 1] - f[n - 2]) / dx[n - 2]
    return out


@numba.njit(cache=True)
def bound_velocity(bound: np.ndarray, bound_slope: np.ndarray, table_r: np.ndarray,
                   distance: float, coefficients: np.ndarray, derivative: np.ndarray,
                   t_mid: float, t_scale: float, t_lo: float, t_hi: float, velocity: float,
                   t_us: float) -> float:
    """:func:`fieldrig.measure.uncertainty.velocity_bound` in one call: the first six
    arguments after ``distance`` are the sector's Psi (as in :func:`polynomial_time_at`)."""
    r_star = _interp(distance, bound, table_r)
    t_star = polynomial_time_at(coefficients, derivative, t_mid, t_scale, t_lo, t_hi, r_star)
    v_star = velocity
    if not np.isnan(t_star):
        at_star = _polyval(derivative, (t_star - t_mid) / t_scale) / t_scale * 1e6
        at_t = _polyval(derivative, (t_us - t_mid) / t_scale) / t_scale * 1e6
        v_star = velocity * (at_star / at_t)
    return _interp(r_star, table_r, bound_slope) * v_star
