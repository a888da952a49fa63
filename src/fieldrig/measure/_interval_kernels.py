"""Kernel of fieldrig.measure.interval: the local fit's velocity standard error.

Checked against the NumPy reference ``local_velocity_stderr`` in tests/naive.py.
"""

from __future__ import annotations

import numba
import numpy as np

from fieldrig.measure._kernels import median_inplace


@numba.njit(cache=True)
def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Gaussian elimination with partial pivoting of a small system (a, b copied)."""
    n = b.size
    m = a.copy()
    x = b.copy()
    for col in range(n):
        pivot = col
        for row in range(col + 1, n):
            if abs(m[row, col]) > abs(m[pivot, col]):
                pivot = row
        if pivot != col:
            for k in range(n):
                m[col, k], m[pivot, k] = m[pivot, k], m[col, k]
            x[col], x[pivot] = x[pivot], x[col]
        for row in range(col + 1, n):
            factor = m[row, col] / m[col, col]
            for k in range(col, n):
                m[row, k] -= factor * m[col, k]
            x[row] -= factor * x[col]
    for row in range(n - 1, -1, -1):
        acc = x[row]
        for k in range(row + 1, n):
            acc -= m[row, k] * x[k]
        x[row] = acc / m[row, row]
    return x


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
    for _ in range(rounds):
        normal[:, :] = 0.0
        rhs = np.zeros(k)
        for i in range(n):
            if kept[i]:
                p = 1.0
                for a in range(k):
                    powers[a] = p
                    p *= x[i]
                for a in range(k):
                    rhs[a] += powers[a] * y[i]
                    for b in range(k):
                        normal[a, b] += powers[a] * powers[b]
        c = _solve(normal, rhs)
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
    normal[:, :] = 0.0
    for i in range(n):
        if kept[i]:
            p = 1.0
            for a in range(k):
                powers[a] = p
                p *= x[i]
            for a in range(k):
                for b in range(k):
                    normal[a, b] += powers[a] * powers[b]
    x_at = (t_at - mid) / scale
    gradient = np.zeros(k)
    for a in range(1, k):
        gradient[a] = a * x_at ** (a - 1) / scale * 1e6
    solved = _solve(normal, gradient)
    variance = 0.0
    for a in range(k):
        variance += gradient[a] * solved[a]
    return np.sqrt(max(sigma * sigma * variance, 0.0))
