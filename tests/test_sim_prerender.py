"""The pre-rendered blast gives exactly the events of direct generation, window by window."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fieldrig.sim import SimConfig, SimRig
from fieldrig.station import Station

from .test_sim_rig import small_station

FIRE = 1_000_000
HORIZON_MS = 12.0
"""Short, so that windows straddling and past the horizon stay cheap."""


@pytest.fixture(scope="module")
def small(station) -> Station:
    return small_station(station)


def rigs(small: Station, **config) -> tuple[SimRig, SimRig]:
    """(direct, pre-rendered): the same seed and scene, the second pre-rendered."""
    cfg = SimConfig(seed=3, detonation_time_us=FIRE, **config)
    direct, fast = SimRig(small, cfg), SimRig(small, cfg)
    for camera in small.cameras:
        fast.prerender(camera)
    return direct, fast


def spy_direct(rig: SimRig, camera: str, monkeypatch: pytest.MonkeyPatch) -> list[tuple[int, int]]:
    """Record the windows (relative to detonation) the camera's blast is generated for."""
    sensor = rig.sensor(camera)
    calls: list[tuple[int, int]] = []
    generate = sensor._blast_direct

    def spy(rel0: int, rel1: int):
        calls.append((rel0, rel1))
        return generate(rel0, rel1)

    monkeypatch.setattr(sensor, "_blast_direct", spy)
    return calls


def cuts(start: int, stop: int, step: int) -> list[int]:
    return [*range(start, stop, step), stop]


@pytest.mark.parametrize("windows", [
    cuts(FIRE - 3000, FIRE + 14_000, 1000),                       # live packets, aligned
    cuts(FIRE - 2345, FIRE + 13_000, 137),                        # odd size, straddling both
    [FIRE - 1, FIRE, FIRE + 1, FIRE + 2, FIRE + 50, FIRE + 51],   # microsecond windows
    [FIRE - 500, FIRE + 500, FIRE + 11_700, FIRE + 12_000, FIRE + 12_300, FIRE + 15_000],
    [FIRE - 5000, FIRE + 12_000, FIRE + 20_000],                  # the whole horizon at once
])
def test_windows_equal_direct_generation(small, windows, monkeypatch):
    direct, fast = rigs(small, prerender_ms=HORIZON_MS)
    horizon = fast.sensor("left").blast_horizon_us()
    assert horizon == HORIZON_MS * 1000
    for camera in small.cameras:
        generated = spy_direct(fast, camera, monkeypatch)
        for t0, t1 in itertools.pairwise(windows):
            want, got = direct.window(camera, t0, t1), fast.window(camera, t0, t1)
            assert np.array_equal(got[0], want[0]), (camera, t0, t1)
            assert np.array_equal(got[1], want[1]), (camera, t0, t1)
        # Inside the horizon the blast was sliced, past it generated
        beyond = [(a - FIRE, b - FIRE) for a, b in itertools.pairwise(windows)
                  if b > FIRE + horizon]
        assert generated == beyond


def test_a_long_sparse_window_equals_direct_generation(small):
    """Seconds before detonation and a little after: sorted without the histogram."""
    direct, fast = rigs(small, prerender_ms=HORIZON_MS, hot_pixels=0, led=False,
                        background_hz=0.1)
    t0, t1 = FIRE - 2_500_000, FIRE + 3000
    want, got = direct.window("right", t0, t1)[0], fast.window("right", t0, t1)[0]
    assert np.array_equal(got, want) and len(got) > 10_000
    assert t1 - t0 > 8 * len(got) + (1 << 20)  # sensor._sorted_events' sparse case


def test_dense_windows_have_ties_in_the_direct_order(small):
    """The test above compares windows whose events share microseconds (order matters)."""
    direct, _ = rigs(small, prerender_ms=HORIZON_MS)
    events = direct.window("middle", FIRE, FIRE + 1000)[0]
    assert len(events) - len(np.unique(events["t"])) > 10_000


def test_a_new_detonation_reuses_the_rendering(small):
    direct, fast = rigs(small, prerender_ms=HORIZON_MS)
    for rig in (direct, fast):
        rig.detonate(3 * FIRE + 17)
    for camera in small.cameras:
        want, got = direct.window(camera, 3 * FIRE, 3 * FIRE + 4000), \
            fast.window(camera, 3 * FIRE, 3 * FIRE + 4000)
        assert np.array_equal(got[0], want[0]) and len(got[0]) > 10_000


def test_default_horizon_covers_the_whole_blast(small):
    """Past the default horizon the blast emits nothing: the cloud ends too."""
    quiet = dict(background_hz=0.0, hot_pixels=0, led=False, cloud_duration_ms=50.0)
    direct, fast = rigs(small, **quiet)
    for camera in small.cameras:
        horizon = fast.sensor(camera).blast_horizon_us()
        assert horizon >= 50_000
        before = direct.window(camera, FIRE + 40_000, FIRE + 50_000)[0]
        assert len(before) > 0  # the cloud, up to its end
        assert len(direct.window(camera, FIRE + 50_000, FIRE + horizon + 10_000)[0]) == 0
        front = fast.sensor(camera).front_arrival_us()
        assert horizon > np.max(front[np.isfinite(front)])
        assert fast.sensor(camera).prerendered_bytes > 0


def test_the_cloud_s_end_changes_no_event_before_it(small):
    camera = small.camera[0].name
    ends_early = SimRig(small, SimConfig(seed=3, detonation_time_us=FIRE, cloud_duration_ms=20.0))
    ends_late = SimRig(small, SimConfig(seed=3, detonation_time_us=FIRE, cloud_duration_ms=500.0))
    early, _ = ends_early.window(camera, FIRE, FIRE + 20_000)
    late, _ = ends_late.window(camera, FIRE, FIRE + 20_000)
    np.testing.assert_array_equal(early, late)
    after_early, _ = ends_early.window(camera, FIRE + 20_000, FIRE + 25_000)
    after_late, _ = ends_late.window(camera, FIRE + 20_000, FIRE + 25_000)
    assert len(after_late) > len(after_early)  # the late cloud still emits there
