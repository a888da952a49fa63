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


def limb_points(polar: PolarMap, sectors: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Tangent points N (k, 3) of the limb of radius ``radii[i]`` on the centre line
    of ``sectors[i]`` (Eq. 17: |N - C|^2 = zeta^2 - r^2, |N - Q| = r)."""
    d = polar.distances_at_radii(sectors, radii)
    angle = np.radians(np.asarray(polar.sector_centres_deg)[sectors])
    x = polar.centre_px[0] + d * np.cos(angle)
    y = polar.centre_px[1] + d * np.sin(angle)
    return tangent_points(polar.camera, np.asarray(polar.blast_centre_m), x, y)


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
            covering = [f for f in fits if f.psi.t_lo_us <= t <= f.psi.t_hi_us]
            if not covering:
                continue
            r = np.array([float(f.psi.radius(t)) for f in covering])
            sectors = np.array([f.front.sector for f in covering])
            offset = limb_points(measurement.fronts[name].polar, sectors, r) - q
            directions.append(offset / np.linalg.norm(offset, axis=1, keepdims=True))
            radii.append(r)
            names += [name] * len(covering)
        if len(names) < 3:
            continue
        dirs = np.concatenate(directions)
        r = np.concatenate(radii)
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
    to the radius the surface has in its direction, then project it (Eq. 18)."""
    q = np.asarray(polar.blast_centre_m)
    cam = polar.camera
    sectors = np.arange(len(polar.sector_centres_deg))
    r = np.full(sectors.size, radius_guess)
    for _ in range(3):
        offset = limb_points(polar, sectors, r) - q
        n = offset / np.linalg.norm(offset, axis=1, keepdims=True)
        r = surface_radius(coefficients, n)
    points = q + r[:, None] * n
    u, v, _ = cam.project(points)
    keep = (points[:, 2] > polar.ground_z_m) & cam.in_frame(u, v)
    return [(float(a), float(b)) for a, b in zip(u[keep], v[keep], strict=True)]
