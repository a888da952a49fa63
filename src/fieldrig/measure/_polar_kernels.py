"""Numba kernels of the polar encoding (polar.py): the Eq. 12-14 radius of a pixel,
the distance and sector tables, interpolation along a sector.

Each kernel has a plain NumPy reference in tests/naive.py that the tests check it against.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, error_model="numpy")
def limb_radius(xa: float, ya: float, xb: float, yb: float, xo: float, yo: float,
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
def pixel_distance(u: float, v: float, xb: float, yb: float) -> float:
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
            distance[v, u] = pixel_distance(u, v, xb, yb)
        for u in range(width):
            radius[v, u] = limb_radius(u, v, xb, yb, xo, yo, focal, zeta)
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
            if k >= 0 and (pixel_distance(u, v, xb, yb) < 1.0 or not _tangent_above(
                    (u - xo) / focal, cy, world_from_camera, position, qx, qy, qz, ground_z)):
                k = -1
            sector[v, u] = k
    return sector


@numba.njit(cache=True)
def interp_row(v: float, row: np.ndarray, fp: np.ndarray) -> float:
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
        out[i] = interp_row(x[i], xp[rows[i]], fp)
    return out
