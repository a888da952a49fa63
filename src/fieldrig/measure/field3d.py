"""3D motion field (Eq. 15-18): the front's radius by world direction over time.

At common times every view's sector fits Psi give a radius; the sector's limb
point N (where the viewing ray through the image point touches the front, Eq. 17:
|N - C|^2 = zeta^2 - r^2 and |N - Q| = r) gives its world direction from the
blast centre. The surface r(n) fitted to those points is a low-order real
spherical-harmonic expansion (degree 0: the mean radius, 1: a displaced centre,
2: an ellipsoidal stretch), with a small ridge on degrees >= 1 because the views
see a band of directions, not the whole sphere (docs/adr/0003). The surface is
then projected into each view (Eq. 18) through the limb of the fitted surface.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fieldrig.measure.polar import PolarMap, tangent_points
from fieldrig.measure.result import MotionField, MotionFieldTime

if TYPE_CHECKING:
    from fieldrig.measure.analysis import Measurement

SURFACE_DEGREE = 2
RIDGE = 1e-3
"""Tikhonov weight (relative to the mean radius) on the coefficients of degree >= 1."""
TIMES = 8


def basis(directions: np.ndarray, degree: int = SURFACE_DEGREE) -> np.ndarray:
    """Unnormalised real spherical harmonics at unit vectors (n, 3) -> (n, k)."""
    x, y, z = directions[:, 0], directions[:, 1], directions[:, 2]
    columns = [np.ones_like(x)]
    if degree >= 1:
        columns += [x, y, z]
    if degree >= 2:
        columns += [x * y, y * z, z * x, x * x - y * y, 3 * z * z - 1]
    return np.stack(columns, axis=1)


def surface_radius(coefficients: np.ndarray, directions: np.ndarray) -> np.ndarray:
    degree = 0 if len(coefficients) == 1 else (1 if len(coefficients) == 4 else 2)
    return basis(directions, degree) @ np.asarray(coefficients)


def _limb_point(polar: PolarMap, sector: int, radius_m: float) -> tuple[np.ndarray, tuple]:
    d = polar.distance_at_radius(sector, np.asarray([radius_m]))
    x, y = polar.along(sector, d)
    n = tangent_points(polar.camera, np.asarray(polar.blast_centre_m), x, y)[0]
    return n, (float(x[0]), float(y[0]))


def reconstruct(measurement: Measurement) -> MotionField | None:
    """Fit the surface at TIMES common times spanning the views' fitted ranges."""
    q = measurement.station.blast.center
    spans = [(f.psi.t_lo_us, f.psi.t_hi_us) for fits in measurement.fits.values() for f in fits]
    if len(spans) < 3:
        return None
    t_lo = float(np.median([s[0] for s in spans]))
    t_hi = float(np.median([s[1] for s in spans]))
    times = []
    for t in np.linspace(t_lo, t_hi, TIMES + 2)[1:-1]:
        directions, radii, names = [], [], []
        for name, fits in measurement.fits.items():
            polar = measurement.fronts[name].polar
            for fit in fits:
                if not fit.psi.t_lo_us <= t <= fit.psi.t_hi_us:
                    continue
                r = float(fit.psi.radius(t))
                n, _ = _limb_point(polar, fit.front.sector, r)
                offset = n - q
                directions.append(offset / np.linalg.norm(offset))
                radii.append(r)
                names.append(name)
        if len(radii) < 3:
            continue
        dirs = np.asarray(directions)
        r = np.asarray(radii)
        degree = SURFACE_DEGREE if len(r) >= 12 else (1 if len(r) >= 6 else 0)
        a = basis(dirs, degree)
        penalty = np.sqrt(RIDGE) * float(np.mean(r)) * np.eye(a.shape[1])[1:]
        lhs = np.vstack([a, penalty])
        rhs = np.concatenate([r, np.zeros(a.shape[1] - 1)])
        coefficients = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
        residual = r - a @ coefficients
        centre = tuple(float(c) for c in coefficients[1:4]) if degree >= 1 else (0.0, 0.0, 0.0)
        projections = {name: _project(measurement.fronts[name].polar, coefficients, r.mean())
                       for name in measurement.fronts}
        times.append(MotionFieldTime(
            t_us=float(t), mean_radius_m=float(np.mean(surface_radius(coefficients, dirs))),
            centre_offset_m=centre, coefficients=coefficients.tolist(),
            residual_rms_m=float(np.sqrt(np.mean(residual**2))), points=int(r.size),
            directions=[tuple(float(c) for c in d) for d in dirs], radii_m=r.tolist(),
            cameras=names, projections=projections))
    if not times:
        return None
    return MotionField(surface="real spherical harmonics, ridge-regularised least squares",
                       surface_degree=SURFACE_DEGREE, times=times)


def _project(polar: PolarMap, coefficients: np.ndarray, radius_guess: float) -> list[tuple]:
    """The fitted surface's limb in one view: per sector, iterate the limb point
    to the radius the surface has in its direction (Eq. 18 projects it)."""
    q = np.asarray(polar.blast_centre_m)
    cam = polar.camera
    points = []
    for sector in range(len(polar.sector_centres_deg)):
        r = radius_guess
        for _ in range(3):
            n, _ = _limb_point(polar, sector, r)
            offset = n - q
            r = float(surface_radius(coefficients, (offset / np.linalg.norm(offset))[None])[0])
        n, _ = _limb_point(polar, sector, r)
        point = q + r * (n - q) / np.linalg.norm(n - q)
        u, v, _ = cam.project(point)  # Eq. 18
        if point[2] > polar.ground_z_m and cam.in_frame(u, v):
            points.append((float(u), float(v)))
    return points
