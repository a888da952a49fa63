"""Kernels of fieldrig.measure.interval: the local fit's velocity standard error and
the bootstrap's medians.

Checked against the NumPy reference ``local_velocity_stderr`` in tests/naive.py and
against ``numpy.nanmedian``.
"""

from __future__ import annotations

import numba
import numpy as np

from fieldrig.measure._fit_kernels import (
    _normal_fit,
    _residuals,
    _solve,
    near_window,
    normal_matrix,
)
from fieldrig.measure._stats_kernels import median_inplace, median_of


@numba.njit(cache=True)
def local_velocity_stderr(t: np.ndarray, r: np.ndarray, radius: float, half_width: float,
                          degree: int, t_at: float, outlier_sigma: float, rounds: int) -> float:
    """Standard error (m/s) of dr/dt at ``t_at`` of a least-squares polynomial of
    ``degree`` on the points within ``half_width`` of ``radius``, ``rounds`` of
    rejection beyond ``outlier_sigma`` MAD sigmas; NaN with too few points.

    Built from the local fit's own parts (:mod:`fieldrig.measure._fit_kernels`): the
    kept points are those of weight 1, each round's medians start from the last
    round's (the same answer, sooner)."""
    t_near, y = near_window(t, r, radius, half_width)
    n = y.size
    k = degree + 1
    if n < 4 * k:
        return np.nan
    lo = t_near.min()
    hi = t_near.max()
    mid = 0.5 * (lo + hi)
    scale = max(0.5 * (hi - lo), 1.0)
    x = np.empty(n)
    weight = np.ones(n)
    for i in range(n):
        x[i] = (t_near[i] - mid) / scale
    residual = np.empty(n)
    work = np.empty(n)
    scratch = np.empty(n)
    ata = np.empty((k, k))
    aty = np.empty(k)
    sigma = 0.0
    centre = np.nan
    mad = np.nan
    for _ in range(rounds):
        coefficients = _normal_fit(x, y, weight, k, scratch, ata, aty)
        _residuals(x, y, coefficients, residual)
        count = 0
        for i in range(n):  # branch-free gather of the kept points' residuals
            work[count] = residual[i]
            count += weight[i] > 0
        width = 0.1 * sigma
        centre = median_of(work[:count], scratch, centre, width)
        for j in range(count):
            work[j] = abs(work[j] - centre)
        mad = median_of(work[:count], scratch, mad, width)
        sigma = 1.4826 * mad
        if sigma <= 0:
            return 0.0
        limit = outlier_sigma * sigma
        count = 0
        for i in range(n):  # branch-free: vectorises
            keep = abs(residual[i]) <= limit
            weight[i] = 1.0 if keep else 0.0
            count += keep
        if count < 2 * k:
            return np.nan
    normal_matrix(x, y, weight, k, scratch, ata, aty)  # of the points kept at the end
    x_at = (t_at - mid) / scale
    gradient = np.zeros(k)
    for a in range(1, k):
        gradient[a] = a * x_at ** (a - 1) / scale * 1e6
    solved = _solve(ata, gradient.copy())
    variance = 0.0
    for a in range(k):
        variance += gradient[a] * solved[a]
    return np.sqrt(max(sigma * sigma * variance, 0.0))


@numba.njit(cache=True)
def median_over_sectors(values: np.ndarray) -> np.ndarray:
    """(replicates, sectors, distances) -> (replicates, distances): the median of each
    replicate's finite values at each distance (NaN where there are none), as
    numpy.nanmedian over the sectors' axis; by selection, a few hundred ns each."""
    replicates, sectors, distances = values.shape
    out = np.empty((replicates, distances))
    finite = np.empty(sectors)
    for i in range(replicates):
        for k in range(distances):
            n = 0
            for j in range(sectors):
                v = values[i, j, k]
                if np.isfinite(v):
                    finite[n] = v
                    n += 1
            out[i, k] = median_inplace(finite[:n])
    return out
