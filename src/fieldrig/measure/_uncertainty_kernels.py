"""Numba kernels of the Eq. 21 error budget (uncertainty.py): radius bounds along a
sector and the bounds carried to velocity.

Each kernel has a plain NumPy reference in tests/naive.py that the tests check it against.
"""

from __future__ import annotations

import numba
import numpy as np

from fieldrig.measure._fit_kernels import polynomial_time_at, polyval
from fieldrig.measure._polar_kernels import interp_row, limb_radius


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
            r = limb_radius(xa[i] + shift_x + pix, ya[i] + shift_y + piy, xb_c, yb_c, xo_c,
                             yo_c, f_c, zeta_c)
            lo[i] = min(lo[i], r)
            hi[i] = max(hi[i], r)
    return lo, hi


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
    r_star = interp_row(distance, bound, table_r)
    t_star = polynomial_time_at(coefficients, derivative, t_mid, t_scale, t_lo, t_hi, r_star)
    v_star = velocity
    if not np.isnan(t_star):
        at_star = polyval(derivative, (t_star - t_mid) / t_scale) / t_scale * 1e6
        at_t = polyval(derivative, (t_us - t_mid) / t_scale) / t_scale * 1e6
        v_star = velocity * (at_star / at_t)
    return interp_row(r_star, table_r, bound_slope) * v_star
