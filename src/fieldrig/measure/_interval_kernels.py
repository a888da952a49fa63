"""Kernel of fieldrig.measure.interval: the local fit's velocity standard error.

Checked against the NumPy reference ``local_velocity_stderr`` in tests/naive.py.
"""

from __future__ import annotations

import numba
import numpy as np

from fieldrig.measure._kernels import _solve, median_inplace


@numba.njit(cache=True)
def _normal_equations(x: np.ndarray, y: np.ndarray, kept: np.ndarray, normal: np.ndarray,
                      rhs: np.ndarray, powers: np.ndarray) -> None:
    """X^T X and X^T y of the kept points, X the powers 0..k-1 of x (k = rhs.size)."""
    k = rhs.size
    normal[:, :] = 0.0
    rhs[:] = 0.0
    for i in range(x.size):
        if kept[i]:
            p = 1.0
            for a in range(k):
                powers[a] = p
                p *= x[i]
            for a in range(k):
                rhs[a] += powers[a] * y[i]
                for b in range(k):
                    normal[a, b] += powers[a] * powers[b]


@numba.njit(cache=True)
def local_velocity_stderr(t: np.ndarray, r: np.ndarray, radius: float, half_width: float,
                          degree: int, t_at: float, outlier_sigma: float, rounds: int) -> float:
    """Standard error (m/s) of dr/dt at ``t_at`` of a least-squares polynomial of
    ``degree`` on the points within ``half_width`` of ``radius``, ``rounds`` of
    rejection beyond ``outlier_sigma`` MAD sigmas; NaN with too few points."""
    n = 0
    lo = np.inf
    hi = -np.inf
    for i in range(r.size):
        if abs(r[i] - radius) <= half_width:
            n += 1
            lo = min(lo, t[i])
            hi = max(hi, t[i])
    if n < 4 * (degree + 1):
        return np.nan
    k = degree + 1
    x = np.empty(n)
    y = np.empty(n)
    j = 0
    mid = 0.5 * (lo + hi)
    scale = max(0.5 * (hi - lo), 1.0)
    for i in range(r.size):
        if abs(r[i] - radius) <= half_width:
            x[j] = (t[i] - mid) / scale
            y[j] = r[i]
            j += 1
    kept = np.ones(n, np.bool_)
    residual = np.empty(n)
    normal = np.zeros((k, k))
    powers = np.empty(k)
    sigma = 0.0
    rhs = np.zeros(k)
    for _ in range(rounds):
        _normal_equations(x, y, kept, normal, rhs, powers)
        c = _solve(normal.copy(), rhs.copy())
        count = 0
        for i in range(n):
            value = 0.0
            for a in range(k - 1, -1, -1):
                value = value * x[i] + c[a]
            residual[i] = y[i] - value
            count += kept[i]
        inner = np.empty(count)
        j = 0
        for i in range(n):
            if kept[i]:
                inner[j] = residual[i]
                j += 1
        centre = median_inplace(inner)
        for i in range(count):
            inner[i] = abs(inner[i] - centre)
        sigma = 1.4826 * median_inplace(inner)
        if sigma <= 0:
            return 0.0
        count = 0
        for i in range(n):
            kept[i] = abs(residual[i]) <= outlier_sigma * sigma
            count += kept[i]
        if count < 2 * k:
            return np.nan
    _normal_equations(x, y, kept, normal, rhs, powers)
    x_at = (t_at - mid) / scale
    gradient = np.zeros(k)
    for a in range(1, k):
        gradient[a] = a * x_at ** (a - 1) / scale * 1e6
    solved = _solve(normal.copy(), gradient.copy())
    variance = 0.0
    for a in range(k):
        variance += gradient[a] * solved[a]
    return np.sqrt(max(sigma * sigma * variance, 0.0))
