"""The harder scenes' effects (SimConfig.effects) change the sensor as they say."""

from __future__ import annotations

import numpy as np
import pytest

from fieldrig.sim import SimConfig, SimRig


def _sensor(station, **effects):
    rig = SimRig(station, SimConfig(seed=5, effects=effects))
    return rig.sensor("middle")


@pytest.fixture(scope="module")
def plain(station):
    return _sensor(station)


def _by_pixel(bursts, width):
    return {int(y) * width + int(x): (s, w, n) for x, y, s, w, n in
            zip(bursts.x, bursts.y, bursts.on_start, bursts.on_width, bursts.n_on, strict=True)}


def test_default_effects_leave_the_scene_alone(station, plain):
    again = _sensor(station, wind_mps=[0.0, 0.0, 0.0])
    np.testing.assert_array_equal(again._front.on_start, plain._front.on_start)
    np.testing.assert_array_equal(again._front.n_on, plain._front.n_on)


def test_refraction_shift_and_thickness_move_and_widen_the_front(station, plain):
    shifted = _sensor(station, refraction_shift_px=2.0, front_thickness_px=3.0)
    width = station.cameras["middle"].width
    a, b = _by_pixel(plain._front, width), _by_pixel(shifted._front, width)
    common = list(set(a) & set(b))[:5000]
    lead = np.array([a[p][0] - b[p][0] for p in common])
    transit = np.array([a[p][1] for p in common])
    # band_px = 2: the transit is 2 px of the limb's passage, so 2 px ahead = one transit
    np.testing.assert_allclose(lead, transit, rtol=1e-9)
    np.testing.assert_allclose([b[p][1] for p in common], 2.5 * transit, rtol=1e-9)


def test_latency_delays_and_refractory_caps(station, plain):
    slow = _sensor(station, pixel_latency_us=30.0, refractory_us=20.0)
    delay = slow._front.on_start.mean() - plain._front.on_start.mean()
    assert 25.0 < delay < 45.0  # mean 30 us, longer where the texture is dim (1 / gain)
    cap = np.floor(slow._front.on_width / 20.0) + 1
    assert np.all(slow._front.n_on <= cap)
    assert slow._front.n_on.sum() < plain._front.n_on.sum()


def test_threshold_mismatch_spreads_the_counts(station, plain):
    mixed = _sensor(station, threshold_mismatch=0.3)
    assert mixed._front.on_start.mean() > plain._front.on_start.mean()
    ratio = (mixed._front.n_on + 1) / (plain._front.n_on.mean() + 1)
    assert ratio.std() > ((plain._front.n_on + 1) / (plain._front.n_on.mean() + 1)).std()


def test_ground_reflection_comes_after_the_direct_front(station, plain):
    reflected = _sensor(station, ground_reflection=1.0)
    width = station.cameras["middle"].width
    direct = _by_pixel(plain._front, width)
    echo = _by_pixel(reflected._reflection, width)
    common = list(set(direct) & set(echo))
    assert len(common) > 10_000
    assert all(echo[p][0] >= direct[p][0] for p in common)


def test_wind_carries_the_cloud(station, plain):
    windy = _sensor(station, wind_mps=[30.0, 0.0, 0.0])
    # the middle camera looks along +y: wind along +x moves the cloud right in its image
    assert windy._cloud.x.astype(float).mean() > plain._cloud.x.astype(float).mean() + 5


def test_occlusion_hides_the_blast(station):
    hidden = _sensor(station, occlusion={"middle": [600, 100, 700, 400]})
    for bursts in (hidden._front, hidden._flash):
        inside = (bursts.x >= 600) & (bursts.x <= 700) & (bursts.y >= 100) & (bursts.y <= 400)
        assert not inside.any()
