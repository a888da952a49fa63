"""The simulated scene against independent geometry: 3D tangency, arrival times, the ground."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from fieldrig import physics
from fieldrig.sim import SimConfig, SimRig

pytestmark = pytest.mark.filterwarnings("ignore:invalid value encountered in subtract")
"""np.gradient of the crossing-time map meets inf (never reached) pixels: NaN there."""

QUIET = dict(flash=False, cloud=False, background_hz=0.0, hot_pixels=0, led=False)


@pytest.fixture(scope="module")
def rig(station):
    return SimRig(station, SimConfig(detonation_time_us=1_000_000, **QUIET))


@pytest.fixture(scope="module")
def middle(rig):
    return rig.sensor("middle")


def tangent_circle(center, camera_pos, radius, n=720):
    """Points where rays from the camera touch the sphere, built from |P-Q| = R and
    (P - C).(P - Q) = 0: a circle about Q + R^2/d^2 (C - Q) of radius R sqrt(1 - R^2/d^2)."""
    axis = camera_pos - center
    d = np.linalg.norm(axis)
    axis /= d
    e1 = np.cross(axis, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)[:, None]
    rho = radius * np.sqrt(1 - radius**2 / d**2)
    points = center + radius**2 / d * axis + rho * (np.cos(phi) * e1 + np.sin(phi) * e2)
    assert np.allclose(np.einsum("ij,ij->i", points - camera_pos, points - center), 0, atol=1e-9)
    return points


@pytest.mark.parametrize("radius", [2.0, 4.0, 8.0])
def test_limb_is_where_3d_tangency_puts_it(station, middle, radius):
    """The crossing-time map reaches t(R) at the projected tangent circle, within 0.1 px."""
    cam = station.cameras["middle"]
    points = tangent_circle(station.blast.center, cam.position, radius)
    points = points[points[:, 2] > station.blast.ground_z_m + 0.05]
    u, v, _ = cam.project(points)
    inside = (u > 2) & (u < cam.width - 3) & (v > 2) & (v < cam.height - 3)
    u, v = u[inside], v[inside]
    assert len(u) > 200
    arrival = middle.front_arrival_us()
    t_map = ndimage.map_coordinates(arrival, [v, u], order=1)
    gy, gx = np.gradient(arrival)
    us_per_px = ndimage.map_coordinates(np.hypot(gx, gy), [v, u], order=1)
    expected = physics.arrival_time(radius, 0.6) * 1e6
    error_px = np.abs(t_map - expected) / us_per_px
    assert error_px.max() < 0.1


def test_pixel_crossing_time_is_physics_arrival_time(station, middle):
    """Brute force: the closest approach of the pixel's ray to the charge, sampled along it."""
    cam = station.cameras["middle"]
    arrival = middle.front_arrival_us()
    for x, y in [(640, 300), (400, 500), (900, 250), (632, 100)]:
        ray = cam.ray(np.array(x, float), np.array(y, float))
        s = np.linspace(0, 40, 400_001)
        distance = np.linalg.norm(cam.position + s[:, None] * ray - station.blast.center, axis=1)
        closest = distance.min()
        assert arrival[y, x] == pytest.approx(physics.arrival_time(closest, 0.6) * 1e6, abs=0.05)


def test_ground_cut(station, rig, middle):
    """No front at pixels whose tangent point is under the ground; all others fire."""
    cam = station.cameras["middle"]
    ys, xs = np.mgrid[0:cam.height, 0:cam.width]
    rays = cam.ray(xs.astype(float), ys.astype(float))
    along = (rays @ (station.blast.center - cam.position))[..., None]
    tangent_z = (cam.position + along * rays)[..., 2]
    arrival = middle.front_arrival_us()
    assert np.isinf(arrival[tangent_z < 0]).all()
    reached = tangent_z > 0
    assert np.isfinite(arrival[reached]).all()
    events, _ = rig.window("middle", 1_000_000, 1_040_000)
    assert (tangent_z[events["y"], events["x"]] > 0).all()
    # Each event comes after (or within the jitter of) its pixel's crossing, within the band
    lag = events["t"] - 1_000_000 - arrival[events["y"], events["x"]]
    assert lag.min() >= -4 * rig.config.latency_jitter_us - 1
    assert np.median(lag) < 300


def test_band_transit_matches_limb_image_speed(station, middle):
    """ON events span band_px over the limb's image speed: a 2 px band at R = 6 m."""
    arrival = middle.front_arrival_us()
    gy, gx = np.gradient(arrival)
    y, x = 200, 640  # above the charge, where the front is about 6 m up
    bursts = middle._front
    row = np.flatnonzero((bursts.x == x) & (bursts.y == y))[0]
    assert bursts.on_width[row] == pytest.approx(2.0 * np.hypot(gx[y, x], gy[y, x]), rel=0.02)


def test_symmetric_limb_radius_is_the_radius(rig):
    truth = rig.truth
    t = 1_000_000 + np.array([3000.0, 8000.0, 15000.0])
    alpha = np.array([200.0, 270.0, 330.0])  # y down: 270 is straight up in the image
    shown = truth.limb_radius("middle", alpha[:, None], t[None, :])
    assert np.allclose(shown, truth.radius(t)[None, :], rtol=1e-7)
    # Straight down from B the limb is below ground once R exceeds the charge height
    assert np.isnan(truth.limb_radius("middle", 90.0, 1_000_000 + 15000.0))


def test_asymmetric_front_and_its_limb(station):
    rig = SimRig(station, SimConfig(detonation_time_us=0, asymmetry=0.05, asymmetry_order=1,
                                    asymmetry_axis=[1, 0, 0], **QUIET))
    truth = rig.truth
    t = 12_000.0
    r = truth.radius(t)
    assert truth.radius_toward(np.array([1.0, 0, 0]), t) == pytest.approx(1.05 * r)
    assert truth.radius_toward(np.array([0, 0, 1.0]), t) == pytest.approx(r)
    # The limb seen at the image's +x side (world +x for the middle camera) is larger
    right, left = truth.limb_radius("middle", [0.0, 180.0], t)
    assert right == pytest.approx(1.05 * r, rel=0.003) and left == pytest.approx(0.95 * r, rel=0.003)
    # limb_radius agrees with the events' crossing-time map: scan along alpha for t
    cam = station.cameras["middle"]
    arrival = rig.sensor("middle").front_arrival_us()
    xb, yb = truth.blast_pixel("middle")
    for alpha in (0.0, 235.0, 300.0):
        rho = np.arange(0, 600, 0.01)
        u, v = xb + rho * np.cos(np.radians(alpha)), yb + rho * np.sin(np.radians(alpha))
        keep = cam.in_frame(u, v)
        times = ndimage.map_coordinates(arrival, [v[keep], u[keep]], order=1)
        k = np.flatnonzero(times >= t)[0]
        ray = cam.ray(u[keep][k], v[keep][k])
        shown = np.linalg.norm(np.cross(ray, station.blast.center - cam.position))
        assert truth.limb_radius("middle", alpha, t) == pytest.approx(shown, abs=0.003)
