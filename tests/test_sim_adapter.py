"""The sim adapter pre-renders every sim camera's blast before the first of them opens."""

from __future__ import annotations

import threading

import pytest

from fieldrig.drivers.sim import sim_camera, sim_session
from fieldrig.live.adapters import AdapterEnvironment, CameraError

from ._live_doubles import UniformRig


class PrerenderingRig(UniformRig):
    def __init__(self, station, fail: str | None = None) -> None:
        super().__init__(station)
        self.fail = fail
        self.rendered: list[str] = []
        self.lock = threading.Lock()

    def prerender(self, camera: str) -> None:
        if camera == self.fail:
            raise RuntimeError("no memory")
        with self.lock:
            self.rendered.append(camera)


def test_opening_one_camera_renders_all_and_waits_for_its_own(station):
    env = AdapterEnvironment(station, speed=10.0)
    rig = PrerenderingRig(station)
    sim_session(env, rig=rig)
    adapters = {cam.name: sim_camera(cam, env) for cam in station.camera}
    adapters["middle"].acquire.open()
    assert "middle" in rig.rendered
    for name in ("left", "right"):
        adapters[name].acquire.open()
    assert sorted(rig.rendered) == ["left", "middle", "right"]  # each once


def test_a_failed_rendering_fails_that_camera_only(station):
    env = AdapterEnvironment(station, speed=10.0)
    sim_session(env, rig=PrerenderingRig(station, fail="left"))
    adapters = {cam.name: sim_camera(cam, env) for cam in station.camera}
    with pytest.raises(CameraError, match=r"'left'.*pre-rendering the blast failed.*no memory"):
        adapters["left"].acquire.open()
    adapters["right"].acquire.open()


def test_a_rig_without_prerender_opens_as_before(station):
    env = AdapterEnvironment(station, speed=10.0)
    sim_session(env, rig=UniformRig(station))
    sim_camera(station.cameras["left"], env).acquire.open()
