"""Numba kernels of the radius fits (fit.py): robust and quantile polynomial fits of
r(t), the time a fit reaches a radius, the local fit's velocity there.

Each kernel has a plain NumPy reference in tests/naive.py that the tests check it against.
"""

from __future__ import annotations

import numba
import numpy as np

from fieldrig.measure._stats_kernels import median_of, percentile_of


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
def normal_matrix(x: np.ndarray, y: np.ndarray, weight: np.ndarray, m: int,
                  scratch: np.ndarray, ata: np.ndarray, aty: np.ndarray) -> None:
    """The normal equations of a weighted polynomial fit of degree m - 1 into ``ata`` and
    ``aty`` (:func:`_sums`, then :func:`_hankel`)."""
    moments = np.empty(2 * m - 1)
    _sums(x, y, weight, m, scratch, moments, aty)
    _hankel(moments, ata)


@numba.njit(cache=True)
def _hankel(moments: np.ndarray, ata: np.ndarray) -> None:
    """A polynomial fit's normal matrix from its moments: entry (a, b) is moment a + b."""
    m = ata.shape[0]
    for a in range(m):
        for b in range(m):
            ata[a, b] = moments[a + b]


@numba.njit(cache=True)
def _normal_fit(x: np.ndarray, y: np.ndarray, weight: np.ndarray, m: int,
                scratch: np.ndarray, ata: np.ndarray, aty: np.ndarray) -> np.ndarray:
    """Weighted least squares of degree m - 1 through the normal equations.

    The normal matrix of a polynomial is Hankel, entry (a, b) the weighted moment
    of x^(a + b): 2m - 1 moments and m right-hand sides (:func:`_sums`; x scaled to
    about [-1, 1]; ``scratch`` as long as x, overwritten). Points of weight 0 take
    no part. Solved by Gaussian elimination with partial pivoting, as LAPACK's gesv.
    """
    normal_matrix(x, y, weight, m, scratch, ata, aty)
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
        _hankel(moments, ata)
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
def polyval(coefficients: np.ndarray, x: float) -> float:
    """Horner's scheme in numpy.polynomial.polynomial.polyval's order (same rounding)."""
    m = coefficients.size
    value = coefficients[m - 1]
    for k in range(m - 2, -1, -1):
        value = coefficients[k] + value * x
    return value


@numba.njit(cache=True)
def scaled_polyval(coefficients: np.ndarray, t: np.ndarray, t_mid: float, t_scale: float,
                   divisor: float, factor: float) -> np.ndarray:
    """``polyval((t - t_mid) / t_scale, coefficients) / divisor * factor`` for each of ``t``
    (Psi and its derivative at many times: one call instead of numpy.polynomial's Python,
    with its rounding)."""
    out = np.empty(t.shape[0])
    for i in range(t.shape[0]):
        out[i] = polyval(coefficients, (t[i] - t_mid) / t_scale) / divisor * factor
    return out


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
        gap[k] = polyval(coefficients, (grid[k] - t_mid) / t_scale) - radius
    for k in range(n_grid - 1):
        if _sign(gap[k]) != _sign(gap[k + 1]):
            break
    else:
        return grid[0] if gap[0] == 0 else np.nan
    t = grid[k] + (grid[k + 1] - grid[k]) * gap[k] / (gap[k] - gap[k + 1])
    for _ in range(3):  # Newton from the linear interpolation
        slope = polyval(derivative, (t - t_mid) / t_scale) / t_scale * 1e6 * 1e-6
        if slope == 0:
            break
        step = t - (polyval(coefficients, (t - t_mid) / t_scale) - radius) / slope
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
    return polyval(slope, (t_at - mid) / scale) / scale * 1e6, t_at
