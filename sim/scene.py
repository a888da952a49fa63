"""The blast scene: the front's shape in 3D and where each camera sees its limb.

The front is a sphere about the charge, radius ``f(n) * R(t)`` in direction ``n``,
with ``R(t) = physics.radius_at(t, W)`` (Eq. 19/20) and ``f`` a low-order spherical
harmonic speed factor. A camera sees the front's limb: the points where its
viewing rays are tangent to the sphere (paper Fig. 5). A ray at angle ``beta``
from the direction to the centre, at distance ``d``, is tangent to a sphere of
radius ``d sin(beta)``; the tangent point is ``C + d cos(beta) * ray``.

With asymmetry the limb is taken where ``f(n_t) R(t) = d sin(beta)``, ``n_t`` the
direction of the symmetric tangent point: exact for a sphere, and for a few percent
of asymmetry the true tangent point moves by a fraction of that amplitude, which
changes the shown radius only to second order.

Nothing here uses the paper's Eq. 12-14: the measurement does, and ground truth
must not come from the formula it checks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldrig import physics
from fieldrig.station import Camera

MAX_RADIUS_FRACTION = 0.95
"""Radii beyond this fraction of physics' tabulated range are never reached in a shot."""


@dataclass(frozen=True)
class Front:
    """The shock front: where the charge is, how big, and how it deviates from a sphere."""

    center: np.ndarray
    charge_kg: float
    ground_z_m: float
    asymmetry: float = 0.0
    asymmetry_order: int = 2
    asymmetry_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)

    def speed_factor(self, directions: np.ndarray) -> np.ndarray:
        """f(n) = 1 + a Y(n) for unit directions (..., 3) in the world frame."""
        n = np.asarray(directions, dtype=float)
        n = n / np.linalg.norm(n, axis=-1, keepdims=True)
        axis = np.asarray(self.asymmetry_axis, dtype=float)
        c = n @ (axis / np.linalg.norm(axis))
        harmonic = c if self.asymmetry_order == 1 else 0.5 * (3 * c**2 - 1)
        return 1.0 + self.asymmetry * harmonic

    def radius(self, t_after_us: np.ndarray | float) -> np.ndarray:
        """Symmetric radius R (m), ``t_after_us`` after detonation (0 before)."""
        t = np.maximum(np.asarray(t_after_us, dtype=float), 0.0) * 1e-6
        return physics.radius_at(t, self.charge_kg)

    def max_radius(self) -> float:
        """Largest radius physics tabulates for this charge, with a margin."""
        return MAX_RADIUS_FRACTION * physics.max_tabulated_radius(self.charge_kg)

    def arrival_us(self, radius_m: np.ndarray) -> np.ndarray:
        """Time after detonation (us) at which R reaches ``radius_m``; inf beyond range."""
        r = np.asarray(radius_m, dtype=float)
        reachable = r <= self.max_radius()
        t = np.full(r.shape, np.inf)
        t[reachable] = physics.arrival_time(r[reachable], self.charge_kg) * 1e6
        return t


@dataclass(frozen=True)
class Limb:
    """Per-pixel limb geometry of one camera: what radius a pixel's ray is tangent to."""

    tangent_radius: np.ndarray
    """d sin(beta) (m): the radius of the centred sphere this ray is tangent to."""
    tangent_point: np.ndarray
    """World point (..., 3) where it touches; NaN for rays pointing away (beta >= 90)."""
    factor: np.ndarray
    """f(n) at the tangent point's direction."""

    @property
    def symmetric_radius(self) -> np.ndarray:
        """R(t) at which the (asymmetric) limb crosses the ray: d sin(beta) / f(n)."""
        return self.tangent_radius / self.factor

    def visible(self, ground_z_m: float) -> np.ndarray:
        """Tangent point in front of the camera and above ground."""
        z = self.tangent_point[..., 2]
        return np.isfinite(z) & (z > ground_z_m)


def limb_geometry(camera: Camera, front: Front, u: np.ndarray, v: np.ndarray) -> Limb:
    """Limb geometry of the rays through pixel coordinates ``(u, v)``."""
    rays = camera.ray(u, v)
    to_center = front.center - camera.position
    d = float(np.linalg.norm(to_center))
    along = rays @ to_center  # d cos(beta)
    # d sin(beta); at d = 20 m the cancellation costs well under a micrometre near beta = 0
    tangent_radius = np.sqrt(np.maximum(d * d - along * along, 0.0))
    tangent_point = camera.position + rays * along[..., None]
    tangent_point[along <= 0] = np.nan
    if front.asymmetry == 0:
        factor = np.ones_like(tangent_radius)
    else:
        offset = tangent_point - front.center
        norm = np.linalg.norm(offset, axis=-1, keepdims=True)
        # On the centre's own ray the direction is undefined; any unit vector will do
        direction = np.where(norm > 1e-9 * d, offset / np.where(norm > 0, norm, 1.0),
                             np.asarray(front.asymmetry_axis, float))
        factor = front.speed_factor(np.nan_to_num(direction, nan=1.0))
    return Limb(tangent_radius=tangent_radius, tangent_point=tangent_point, factor=factor)


def center_pixel(camera: Camera, front: Front) -> tuple[float, float]:
    """Image point B of the blast centre."""
    u, v, _ = camera.project(front.center)
    return float(u), float(v)


def limb_radius(camera: Camera, front: Front, alpha_deg: np.ndarray, t_after_us: np.ndarray,
                max_distance_px: float = 4000.0) -> np.ndarray:
    """Radius (m) the camera's limb shows at image angle ``alpha_deg`` about B.

    Bisects the image distance from B along ``alpha`` for the pixel whose ray the
    limb crosses at ``t_after_us`` and returns that ray's d sin(beta), which is what a
    perfect extraction fed through Eq. 12-14 measures. NaN where the limb point is
    below ground, outside the frame, or not reached.
    """
    alpha, t = np.broadcast_arrays(np.radians(np.asarray(alpha_deg, float)),
                                   np.asarray(t_after_us, float))
    target = front.radius(t)
    xb, yb = center_pixel(camera, front)
    cos_a, sin_a = np.cos(alpha), np.sin(alpha)

    def symmetric_at(rho: np.ndarray) -> Limb:
        return limb_geometry(camera, front, xb + rho * cos_a, yb + rho * sin_a)

    lo = np.zeros(alpha.shape)
    hi = np.full(alpha.shape, max_distance_px)
    for _ in range(42):  # 4000 px / 2^42: far below a micro-pixel
        mid = 0.5 * (lo + hi)
        limb = symmetric_at(mid)
        inside = np.nan_to_num(limb.symmetric_radius, nan=np.inf) < target
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid)
    rho = 0.5 * (lo + hi)
    limb = symmetric_at(rho)
    shown = np.array(limb.tangent_radius, dtype=float)
    u, v = xb + rho * cos_a, yb + rho * sin_a
    ok = limb.visible(front.ground_z_m) & camera.in_frame(u, v) & (hi < max_distance_px) & (t > 0)
    shown[~ok] = np.nan
    return shown[()]
