"""Radius bounds of Eq. 21 with the paper's error budget, and how they carry on.

Eq. 21 perturbs f, the principal point, the front's image point A (extraction
error) and both A and B together (reprojection error), and zeta; the radius
bounds are the least and greatest r over the corners of that box (the paper
argues r is monotonic in each variable over the range). Bounds depend only on
the pixel, so each sector gets a table of (r, r_low, r_high) along its centre
line and every event's bounds are interpolated from it.
"""

from __future__ import annotations

import numpy as np

from fieldrig.measure import _uncertainty_kernels
from fieldrig.measure.config import MeasureConfig
from fieldrig.measure.fit import Psi
from fieldrig.measure.polar import PolarMap


def sector_bounds_table(polar: PolarMap, sector: int, config: MeasureConfig,
                        max_distance_px: float, samples: int = 48) -> tuple[np.ndarray, ...]:
    """(r, r_low, r_high) at ``samples`` points of the sector's centre line."""
    d = np.linspace(1.0, max(max_distance_px, 2.0), samples)
    x, y = polar.along(sector, d)
    cam = polar.camera
    xo, yo = cam.principal_px
    r = polar.radius_along(sector, d)
    lo, hi = _uncertainty_kernels.radius_bounds(x, y, *polar.centre_px, xo, yo, cam.focal_px, polar.zeta_m,
                                    config.err_focal_px, config.err_principal_px,
                                    config.err_extraction_px, config.err_reprojection_px,
                                    config.err_zeta_m)
    return r, lo, hi


def bounds_of(radius_m: np.ndarray, table: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 21 bounds of each radius, interpolated from a sector's table."""
    r, lo, hi = table
    return np.interp(radius_m, r, lo), np.interp(radius_m, r, hi)


def velocity_bound(bound: np.ndarray, bound_slope: np.ndarray, table_r: np.ndarray,
                   distance_m: float, psi: Psi, velocity_mps: float, t_us: float) -> float:
    """The velocity at ``distance_m`` if every radius were its Eq. 21 bound.

    With the bound g(r) (one column of the table, ``bound_slope`` its g'(r) from
    :func:`bound_slope`), the bound front is at
    ``distance_m`` when the nominal front is at r* = g^-1(distance), and moves at
    g'(r*) v(r*). v(r*) is the measured ``velocity_mps`` (at ``t_us``) scaled by
    the sector's Psi from there to r* (the two radii are a few percent apart).
    """
    return float(_uncertainty_kernels.bound_velocity(
        np.asarray(bound, float), np.asarray(bound_slope, float), np.asarray(table_r, float),
        float(distance_m), psi.coefficient_array, psi.derivative_array, psi.t_mid_us,
        psi.t_scale_us,
        psi.t_lo_us, psi.t_hi_us, float(velocity_mps), float(t_us)))


def bound_slope(bound: np.ndarray, table_r: np.ndarray) -> np.ndarray:
    """g'(r) of one column of a sector's table (once per sector, not per distance)."""
    return _uncertainty_kernels.gradient(np.asarray(bound, float), np.asarray(table_r, float))
