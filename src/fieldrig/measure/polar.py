"""Polar encoding about the blast centre's image point B (Eq. 4) and the limb radius (Eq. 12-14).

Everything that depends only on a pixel is computed once per camera into lookup
tables: the distance d to B, the angle alpha, the sector, the radius r = zeta sin(theta)
the front has when its limb passes the pixel, and whether that limb point (the
tangent point N of the pixel's ray) lies above the ground. The chain reads only the
sector table (built with the map); the others are built on first use (the live path,
the report), and the chain computes d and r of the few events that need them with
the tables' own arithmetic.

Angle convention (the simulator's truth uses the same): alpha = atan2(y - yb, x - xb)
in pixel axes (y down), in [0, 360): 0 along image +x, 90 towards the bottom of the
image, 270 towards the top. Eq. 4's arccos cannot tell up from down (NOTES.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fieldrig.measure import _polar_kernels
from fieldrig.measure.config import MeasureConfig
from fieldrig.station import Camera, Station


def limb_radius(xa: np.ndarray, ya: np.ndarray, xb: float, yb: float, xo: float, yo: float,
                focal_px: float, zeta_m: float) -> np.ndarray:
    """Eq. 12-14: the front radius (m) whose limb images at pixel A, for blast image point B."""
    xa = np.asarray(xa, dtype=float)
    ya = np.asarray(ya, dtype=float)
    ca2 = (xo - xa) ** 2 + (yo - ya) ** 2 + focal_px**2
    cb2 = (xo - xb) ** 2 + (yo - yb) ** 2 + focal_px**2
    ab2 = (xa - xb) ** 2 + (ya - yb) ** 2
    cos_theta = np.clip((ca2 + cb2 - ab2) / (2.0 * np.sqrt(ca2 * cb2)), -1.0, 1.0)
    return zeta_m * np.sin(np.arccos(cos_theta))


def wrap_deg(angle: np.ndarray | float) -> np.ndarray:
    """Angle difference wrapped into [-180, 180)."""
    return (np.asarray(angle, dtype=float) + 180.0) % 360.0 - 180.0


@dataclass(frozen=True)
class PolarMap:
    """Per-pixel lookup tables of one camera for one blast centre and sector layout."""

    camera: Camera
    centre_px: tuple[float, float]
    """B: the blast centre projected through the camera model."""
    zeta_m: float
    """|QC|: blast centre to optical centre."""
    sector: np.ndarray
    """(height, width) int16: sector index, -1 for none (between sectors or not visible)."""
    sector_centres_deg: tuple[float, ...]
    ground_z_m: float
    blast_centre_m: tuple[float, float, float]
    _alpha_rad: np.ndarray = field(repr=False, compare=False)
    """atan2(y - yb, x - xb) per pixel, radians: what the sector table was built from."""
    _tables: dict = field(default_factory=dict, repr=False, compare=False)
    """Computed on first use (the chain needs only ``sector``): d, alpha, r, visible."""
    _profiles: dict = field(default_factory=dict, repr=False, compare=False)
    """Computed on first use: every sector's (d, r) along its centre line, visible extent."""

    @property
    def distance_px(self) -> np.ndarray:
        """d per pixel, (height, width) float64."""
        return self._pixel_tables()["distance"]

    @property
    def alpha_deg(self) -> np.ndarray:
        """alpha per pixel, (height, width) float64, in [0, 360)."""
        return self._pixel_tables()["alpha"]

    @property
    def radius_m(self) -> np.ndarray:
        """Eq. 12-14 per pixel, (height, width) float64."""
        return self._pixel_tables()["radius"]

    @property
    def visible(self) -> np.ndarray:
        """(height, width) bool: the pixel's tangent point lies above the ground."""
        return self._pixel_tables()["visible"]

    @property
    def limb_parameters(self) -> tuple[float, float, float, float, float, float]:
        """(xb, yb, xo, yo, focal px, zeta m): the arguments of Eq. 12-14 after pixel A."""
        xo, yo = self.camera.principal_px
        return (*self.centre_px, float(xo), float(yo), self.camera.focal_px, self.zeta_m)

    def _pixel_tables(self) -> dict:
        tables = self._tables
        if not tables:
            cam = self.camera
            alpha = self._alpha_rad.copy()
            xb, yb, xo, yo, focal, zeta = self.limb_parameters
            distance, radius, visible = _polar_kernels.polar_tables(
                alpha, xb, yb, xo, yo, focal, zeta, np.ascontiguousarray(cam.R.T),
                cam.position, np.asarray(self.blast_centre_m), self.ground_z_m)
            tables.update(distance=distance, alpha=alpha, radius=radius, visible=visible)
        return tables

    @classmethod
    def cached(cls, station: Station, camera: Camera, config: MeasureConfig) -> PolarMap:
        """:meth:`build`, reusing the tables of an earlier call with the same camera,
        blast and sector layout (the live path analyses many windows of one set-up)."""
        key = (camera.model_dump_json(), station.blast.model_dump_json(),
               config.sector_count, config.sector_width_deg, config.first_sector_deg)
        polar = _CACHE.get(key)
        if polar is None:
            if len(_CACHE) >= _CACHE_SIZE:
                _CACHE.pop(next(iter(_CACHE)))
            polar = _CACHE[key] = cls.build(station, camera, config)
        return polar

    @classmethod
    def build(cls, station: Station, camera: Camera, config: MeasureConfig) -> PolarMap:
        centre = station.blast.center
        ub, vb, _ = camera.project(centre)
        xb, yb = float(ub), float(vb)
        zeta = float(np.linalg.norm(centre - camera.position))
        xo, yo = camera.principal_px
        alpha = np.arctan2(np.arange(camera.height, dtype=float)[:, None] - yb,
                           np.arange(camera.width, dtype=float) - xb)
        sector = _polar_kernels.sector_table(
            alpha, xb, yb, float(xo), float(yo), camera.focal_px,
            np.ascontiguousarray(camera.R.T), camera.position, centre, station.blast.ground_z_m,
            config.first_sector_deg, config.sector_count, config.sector_width_deg)
        return cls(camera=camera, centre_px=(xb, yb), zeta_m=zeta, sector=sector,
                   sector_centres_deg=tuple(config.sector_centres_deg),
                   ground_z_m=station.blast.ground_z_m, blast_centre_m=tuple(centre.tolist()),
                   _alpha_rad=alpha)

    def along(self, sector: int, distance_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates of points at ``distance_px`` from B on a sector's centre line."""
        a = np.radians(self.sector_centres_deg[sector])
        d = np.asarray(distance_px, dtype=float)
        return self.centre_px[0] + d * np.cos(a), self.centre_px[1] + d * np.sin(a)

    def radius_along(self, sector: int, distance_px: np.ndarray) -> np.ndarray:
        """Eq. 12-14 at image distance ``distance_px`` on the sector's centre line."""
        x, y = self.along(sector, distance_px)
        xo, yo = self.camera.principal_px
        return limb_radius(x, y, *self.centre_px, xo, yo, self.camera.focal_px, self.zeta_m)

    def visible_extents_px(self) -> np.ndarray:
        """Per sector, how far from B (pixels) its centre line stays in frame and above ground."""
        return self._centre_lines()["extent"]

    def distance_at_radius(self, sector: int, radius_m: np.ndarray) -> np.ndarray:
        """Image distance (pixels) at which the sector's centre line reaches ``radius_m``."""
        d, r = self._profile(sector)
        return np.interp(radius_m, r, d)  # r grows monotonically with d away from B

    def distances_at_radii(self, sectors: np.ndarray, radii_m: np.ndarray) -> np.ndarray:
        """:meth:`distance_at_radius` of each (sector, radius) pair, in one call."""
        lines = self._centre_lines()
        return _polar_kernels.interp_rows(np.asarray(radii_m, float), np.asarray(sectors, np.int64),
                                    lines["r"], lines["d"])

    def _profile(self, sector: int) -> tuple[np.ndarray, np.ndarray]:
        """(d, r) along the sector's centre line, every half pixel."""
        lines = self._centre_lines()
        return lines["d"], lines["r"][sector]

    def _centre_lines(self) -> dict:
        """Every sector's centre line at once, on first use: ``d`` every half pixel and
        ``r`` (n_sectors, d.size) along it (Eq. 12-14); ``extent`` per sector, the
        first whole-pixel distance past which the line leaves the frame or its tangent
        point goes below ground. The same element-wise NumPy as :meth:`radius_along`
        per sector, so the same numbers."""
        lines = self._profiles.get("lines")
        if lines is not None:
            return lines
        cam = self.camera
        angles = [np.radians(c) for c in self.sector_centres_deg]
        cos_a = np.array([np.cos(a) for a in angles])[:, None]
        sin_a = np.array([np.sin(a) for a in angles])[:, None]
        xb, yb = self.centre_px
        xo, yo = cam.principal_px
        span = float(np.hypot(cam.width, cam.height))
        d = np.arange(0.0, span, 0.5)
        r = limb_radius(xb + d * cos_a, yb + d * sin_a, xb, yb, xo, yo, cam.focal_px, self.zeta_m)
        step = np.arange(0.0, span, 1.0)
        x, y = xb + step * cos_a, yb + step * sin_a
        ok = cam.in_frame(x, y)
        # Only the steps up to the last line's first exit from the frame decide an
        # extent: the tangent points (the costly part) are needed there alone.
        inside = ok[:, 1:]
        exits = np.where(inside.all(axis=1), inside.shape[1], np.argmin(inside, axis=1))
        k = int(exits.max()) + 2
        ok[:, :k] &= tangent_points(cam, np.asarray(self.blast_centre_m), x[:, :k],
                                    y[:, :k])[..., 2] > self.ground_z_m
        extent = []
        for row in ok:
            bad = np.flatnonzero(~row[1:])
            extent.append(float(step[bad[0]]) if bad.size else float(step[-1]))
        lines = self._profiles["lines"] = {"d": d, "r": r, "extent": np.array(extent)}
        return lines


_CACHE: dict[tuple, PolarMap] = {}
_CACHE_SIZE = 8
"""Tables of a few cameras (about 30 MB each for 1280 x 720)."""


def clear_polar_cache() -> None:
    """Forget the cached tables (so that the next analysis builds them again)."""
    _CACHE.clear()


def tangent_points(camera: Camera, centre_m: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Points N (..., 3) where each pixel's ray passes closest to the blast centre.

    For a spherical front whose limb images at the pixel, N is the tangent point,
    |N - Q| = r (Eq. 14, QN perpendicular to NC).
    """
    rays = camera.ray(u, v)
    along = (rays @ (np.asarray(centre_m, float) - camera.position))[..., None]
    return camera.position + rays * along
