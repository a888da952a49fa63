"""Simulated cameras: the simulated rig (fieldrig.sim) paced in real time or faster.

Station options (``[camera.options]``): ``speed`` (1 = real time; tests run faster)
and ``device.packet_us`` (master-time span of one packet, default 1000 us).
All sim cameras of a station share one :class:`SimSession`: one simulated rig and
one pace clock, so that they see the same master time and the same blast. The
simulated pulse box detonates the charge through :meth:`SimSession.detonate`.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from fieldrig.drivers._pacing import PaceClock
from fieldrig.events import Packet, PacketStatus
from fieldrig.live.adapters import (
    AdapterEnvironment,
    CameraAdapter,
    CameraError,
    CameraLost,
    CameraSettings,
    StaticSync,
    sync_mode_of,
)
from fieldrig.station import Camera, Station

DEFAULT_PACKET_US = 1000
DETONATION_LEAD_US = 3000
"""The detonator's delay after the fire pulse: longer than a packet, so no window is revised."""
_MAX_CATCH_UP_PACKETS = 4
"""After a stall the backlog comes in packets of at most 4 x packet_us: consumers work
packet by packet, and a 20 ms packet (as before) held the live estimate of its first
millisecond behind the whole packet (sim shot live latency p99 116-165 -> 48-88 ms)."""
_SESSION_KEY = "sim"
log = logging.getLogger(__name__)


class SimSession:
    """One simulated rig and its master clock, shared by the station's sim cameras."""

    def __init__(self, rig: Any, clock: PaceClock, cameras: list[str] | None = None) -> None:
        self.rig = rig
        self.clock = clock
        self.cameras = list(cameras or [])
        """The sim cameras, pre-rendered together when the first of them opens."""
        self._lock = threading.Lock()
        self.unplugged: set[str] = set()
        """Cameras made to fail (fault injection for drills and tests)."""
        self.last_detonation_us: int | None = None
        self._prepared: dict[str, Future[None]] = {}

    def prepare(self, camera: str) -> None:
        """Wait until the camera's blast is pre-rendered (rigs without ``prerender``: no-op).

        The first call starts every sim camera's rendering, in parallel (the kernels
        release the GIL), so that the cameras opened next wait less; a camera opens
        only when a shot's packets will be slices, never rendered in a packet's time.
        """
        prerender = getattr(self.rig, "prerender", None)
        if prerender is None:
            return
        with self._lock:
            if not self._prepared:
                self._start_prerender(prerender)
            future = self._prepared.get(camera)
            if future is None:  # not among the sim cameras named at creation
                future = self._prepared[camera] = _run_now(prerender, camera)
        try:
            future.result()
        except Exception as error:
            raise CameraError(f"camera {camera!r} (sim): pre-rendering the blast failed: "
                              f"{type(error).__name__}: {error}") from error

    def _start_prerender(self, prerender: Any) -> None:
        start = time.perf_counter()
        pool = ThreadPoolExecutor(max_workers=max(1, min(len(self.cameras), os.cpu_count() or 1)),
                                  thread_name_prefix="sim-prerender")
        self._prepared = {name: pool.submit(prerender, name) for name in self.cameras}
        pool.shutdown(wait=False)
        remaining = [len(self.cameras)]
        counting = threading.Lock()

        def report(_: Future[None]) -> None:
            with counting:
                remaining[0] -= 1
                if remaining[0] == 0:  # each camera's own line (events, MB) comes from the rig
                    log.info("sim: blast of camera(s) %s pre-rendered in %.1f s", self.cameras,
                             time.perf_counter() - start)

        for future in self._prepared.values():
            future.add_done_callback(report)

    def window(self, camera: str, t0_us: int, t1_us: int) -> tuple[Any, Any]:
        # Each camera's windows depend on the seed alone: cameras generate in parallel.
        return self.rig.window(camera, t0_us, t1_us)

    def local_span(self, camera: str, t0_us: int, t1_us: int) -> tuple[int, int]:
        """The master span ``[t0, t1)`` in the camera's local clock."""
        clock = getattr(self.rig, "clocks", {}).get(camera)
        if clock is None:
            return t0_us, t1_us
        local = np.rint(clock.to_local(np.array([t0_us, t1_us]))).astype(np.int64)
        return int(local[0]), int(local[1])

    def detonate(self, lead_us: int = DETONATION_LEAD_US) -> int:
        """Fire the charge ``lead_us`` from now (windows already produced are not revised)."""
        with self._lock:
            t = self.clock.now_us() + lead_us
            self.rig.detonate(t)
            self.last_detonation_us = t
        return t


def _run_now(function: Any, *args: Any) -> Future[None]:
    future: Future[None] = Future()
    try:
        future.set_result(function(*args))
    except Exception as error:
        future.set_exception(error)
    return future


def _default_rig(station: Station) -> Any:
    from fieldrig.sim import SimRig, resolve_config

    return SimRig(station, resolve_config(station.sim, source=f"station {station.name!r} [sim]"))


def sim_session(environment: AdapterEnvironment, rig: Any | None = None) -> SimSession:
    """The environment's shared session, created on first use (``rig`` overrides the simulator)."""
    session = environment.shared.get(_SESSION_KEY)
    if session is None:
        if rig is None:
            rig = _default_rig(environment.station)
        cameras = [cam.name for cam in environment.station.camera if cam.driver == "sim"]
        session = SimSession(rig, PaceClock(environment.speed), cameras)
        environment.shared[_SESSION_KEY] = session
    return session


class _SimAcquire:
    def __init__(self, camera: Camera, session: SimSession) -> None:
        self.camera = camera
        self.session = session
        self.packet_us = DEFAULT_PACKET_US
        self.running = False
        self.opened = False

    def open(self) -> None:
        if self.camera.name in self.session.unplugged:
            raise CameraError(f"camera {self.camera.name!r} (sim): not plugged in")
        self.session.prepare(self.camera.name)
        self.opened = True

    def configure(self, settings: CameraSettings) -> None:
        if settings.biases or settings.roi or settings.rate_limit_mev_s or settings.file:
            raise CameraError(f"camera {self.camera.name!r} (sim): biases, roi, rate_limit_mev_s and "
                              "file have no effect on the simulator; remove them from the station file")
        unknown = sorted(set(settings.device) - {"packet_us"})
        if unknown:
            raise CameraError(f"camera {self.camera.name!r} (sim): unknown device option(s) {unknown}")
        self.packet_us = int(settings.device.get("packet_us", DEFAULT_PACKET_US))
        if self.packet_us <= 0:
            raise CameraError(f"camera {self.camera.name!r} (sim): device.packet_us must be positive")

    def start(self) -> None:
        self.running = True

    def stop(self) -> None:
        self.running = False

    def close(self) -> None:
        self.running = False
        self.opened = False


class _SimData:
    def __init__(self, acquire: _SimAcquire) -> None:
        self.acquire = acquire
        self._t_us: int | None = None

    def read(self, timeout_s: float) -> Packet | None:
        acquire = self.acquire
        name = acquire.camera.name
        session = acquire.session
        if name in session.unplugged:
            raise CameraLost(f"camera {name!r} (sim): device unplugged")
        if not acquire.running:
            raise CameraError(f"camera {name!r} (sim): read before start")
        clock = session.clock
        if self._t_us is None:
            self._t_us = clock.now_us()
        t0 = self._t_us
        if not clock.wait_until(t0 + acquire.packet_us, timeout_s):
            return None
        # Behind the clock: produce the backlog in larger packets rather than falling further behind.
        t1 = min(clock.now_us(), t0 + acquire.packet_us * _MAX_CATCH_UP_PACKETS)
        t1 = t0 + (t1 - t0) // acquire.packet_us * acquire.packet_us
        events, triggers = session.window(name, t0, t1)
        self._t_us = t1
        backlog_us = max(0, clock.now_us() - t1)
        local_t0, local_t1 = session.local_span(name, t0, t1)
        return Packet(name, events, triggers, local_t0, local_t1,
                      PacketStatus(backlog=backlog_us * len(events) // max(1, t1 - t0)))


def sim_camera(camera: Camera, environment: AdapterEnvironment) -> CameraAdapter:
    """Factory of the ``sim`` driver (entry point ``fieldrig.cameras``)."""
    session = sim_session(environment)
    acquire = _SimAcquire(camera, session)
    return CameraAdapter(camera, acquire, StaticSync(sync_mode_of(camera)), _SimData(acquire))


def sim_controller(session: SimSession, station: Station) -> Any:
    """The simulated pulse box, served on loopback TCP and driven by the real driver.

    Returns a :class:`fieldrig.drivers.pulsebox_control.PulseBoxControl` whose fire
    input detonates the simulated charge; ``.sim_box`` is the simulated box (fault
    injection: ``drop_line()``, ``close()``, ``raise_fault()``).
    """
    from fieldrig.drivers.pulsebox import PulseBox
    from fieldrig.drivers.pulsebox_control import PulseBoxControl
    from fieldrig.sim.pulsebox import SimPulseBox

    sim_box = SimPulseBox(clock=lambda: session.clock.now_us() / 1e6)
    box = PulseBox(sim_box.serve_tcp()).open()
    box.configure(station.controller, station.led.flicker_hz if station.led else None)
    box.start()

    def fire_input() -> bool:
        # Detonate first, so the fire time is known when the box's !FIRE arrives.
        session.detonate()
        return sim_box.fire()

    def fire_time(_: object) -> int | None:
        # The simulated box counts pulses from its START, not from the rig's pulse 0:
        # the detonation it caused is the fire time.
        return session.last_detonation_us

    control = PulseBoxControl(box, station.controller.pulse_period_us,
                              fire_time=fire_time, fire_input=fire_input, on_close=sim_box.close)
    control.sim_box = sim_box
    return control
