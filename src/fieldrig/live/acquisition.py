"""One thread per camera: read the adapter, put its clock on the master timeline, publish.

The master camera and cable-synced cameras already share the master timebase;
pulse-synced cameras follow it through a clock tracker fed with their trigger
edges (fieldrig.sync). Event times are converted in place by a numba kernel that
releases the GIL, so several cameras convert in parallel.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from fieldrig.clock import ClockModel
from fieldrig.events import Packet
from fieldrig.live._kernels import local_to_master_inplace
from fieldrig.live.adapters import CameraAdapter, CameraError, CameraLost, settings_of, sync_mode_of
from fieldrig.live.bus import PacketBus
from fieldrig.station import Camera

log = logging.getLogger(__name__)

_READ_TIMEOUT_S = 0.1
_RATE_WINDOW_S = 1.0


class ClockFollower(Protocol):
    """Streaming local -> master clock estimate of one camera (fieldrig.sync's ClockTracker)."""

    def update(self, triggers: np.ndarray) -> None:
        """Feed trigger edges in the camera's local clock."""
        ...

    @property
    def model(self) -> ClockModel: ...

    @property
    def locked(self) -> bool:
        """True once the model is good enough to record with."""
        ...


class SharedTimebase:
    """Clock of a camera that already runs on the master timebase (the master, or a sync cable)."""

    def __init__(self, method: str = "identity") -> None:
        self._model = ClockModel(method="cable" if method == "cable" else "identity")

    def update(self, triggers: np.ndarray) -> None:
        pass

    @property
    def model(self) -> ClockModel:
        return self._model

    @property
    def locked(self) -> bool:
        return True


class TrackedClock:
    """One camera's view of the station's shared clock tracker (fieldrig.sync.ClockTracker).

    Every camera feeds its edges (the master's are needed to fit the slaves); the
    master and cable-synced cameras keep the shared timebase, pulse-synced ones use
    the tracker's latest fit, and are not ``locked`` until one exists.
    """

    def __init__(self, tracker: Any, camera: Camera) -> None:
        self.tracker = tracker
        self.camera = camera.name
        self._shared = SharedTimebase(camera.sync) if sync_mode_of(camera) != "pulse" else None
        self._model: ClockModel | None = None

    def update(self, triggers: np.ndarray) -> None:
        self.tracker.feed(self.camera, triggers)
        if self._shared is None:
            self._model = self.tracker.model(self.camera)

    @property
    def model(self) -> ClockModel:
        if self._shared is not None:
            return self._shared.model
        return self._model or ClockModel()

    @property
    def locked(self) -> bool:
        return self._shared is not None or self._model is not None


class CameraState(StrEnum):
    STARTING = "starting"
    STREAMING = "streaming"
    LOST = "lost"
    ENDED = "ended"
    STOPPED = "stopped"


@dataclass
class CameraStats:
    """What the monitor shows of one camera."""

    name: str
    state: CameraState = CameraState.STARTING
    error: str | None = None
    events: int = 0
    triggers: int = 0
    packets: int = 0
    reads: int = 0
    """Packets the adapter returned (synced or not): the stall detector's sign of life."""
    rate_ev_s: float = 0.0
    source_dropped: int = 0
    backlog: int = 0
    temperature_c: float | None = None
    unsynced_events: int = 0
    """Events dropped because the camera's clock was not yet fitted to the master."""
    last_t_master_us: int | None = None
    clock: ClockModel | None = None
    clock_locked: bool = False


class CameraWorker:
    """Drives one adapter in its own thread and publishes master-time packets."""

    def __init__(self, adapter: CameraAdapter, bus: PacketBus, clock: ClockFollower,
                 on_state: Callable[[str, CameraState, str | None], None] | None = None,
                 on_triggers: Callable[[np.ndarray], None] | None = None) -> None:
        self.adapter = adapter
        self.name = adapter.camera.name
        self.bus = bus
        self.clock = clock
        self.stats = CameraStats(self.name)
        self._on_state = on_state
        self._on_triggers = on_triggers
        """Gets the trigger edges on the master timeline (the master's: fire-time lookup)."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera-{self.name}", daemon=True)
        self._rate_events = 0
        self._rate_start = time.monotonic()

    def open(self) -> None:
        """Open, configure and start the device (raises CameraError naming the camera)."""
        acquire = self.adapter.acquire
        acquire.open()
        acquire.configure(settings_of(self.adapter.camera))
        acquire.start()

    def start(self) -> None:
        self._thread.start()

    def stop(self, join_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(join_s)
        try:
            self.adapter.acquire.stop()
            self.adapter.acquire.close()
        except CameraError as error:
            log.warning("%s", error)
        if self.stats.state in (CameraState.STARTING, CameraState.STREAMING):
            self._set_state(CameraState.STOPPED)

    def _set_state(self, state: CameraState, error: str | None = None) -> None:
        self.stats.state = state
        self.stats.error = error
        if self._on_state is not None:
            self._on_state(self.name, state, error)

    def _run(self) -> None:
        self._set_state(CameraState.STREAMING)
        while not self._stop.is_set():
            try:
                packet = self.adapter.data.read(_READ_TIMEOUT_S)
            except CameraLost as error:
                log.error("%s", error)
                self._set_state(CameraState.LOST, str(error))
                return
            except EOFError:
                log.info("camera %r: end of source", self.name)
                self._set_state(CameraState.ENDED)
                return
            except Exception as error:  # a driver bug must show as a lost camera, not a dead thread
                log.exception("camera %r: reading failed", self.name)
                self._set_state(CameraState.LOST, f"camera {self.name!r}: {type(error).__name__}: {error}")
                return
            if packet is not None:
                arrived_ns = time.monotonic_ns()
                self.stats.reads += 1
                converted = self.to_master(packet)
                if converted is not None:
                    self.bus.publish(converted, arrived_ns)

    def to_master(self, packet: Packet) -> Packet | None:
        """The packet on the master timeline (updates the clock from its trigger edges first).

        None (and counted) while the clock is not locked: such times are not master times.
        """
        if len(packet.triggers):
            self.clock.update(packet.triggers)
        self.stats.clock_locked = self.clock.locked
        if not self.stats.clock_locked:
            self.stats.unsynced_events += len(packet.events)
            return None
        model = self.clock.model
        events, triggers = packet.events, packet.triggers
        t_start, t_end = packet.t_start, packet.t_end
        if model.offset_us != 0.0 or model.drift_ppm != 0.0:
            drift = model.drift_ppm * 1e-6
            if not events.flags.writeable:
                events = events.copy()
            local_to_master_inplace(events["t"], model.offset_us, drift, model.reference_us)
            triggers = triggers.copy()
            local_to_master_inplace(triggers["t"], model.offset_us, drift, model.reference_us)
            t_start, t_end = (int(x) for x in model.to_master(np.array([t_start, t_end])))
        if self._on_triggers is not None and len(triggers):
            self._on_triggers(triggers)
        stats = self.stats
        stats.events += len(events)
        stats.triggers += len(triggers)
        stats.packets += 1
        stats.source_dropped = packet.status.dropped
        stats.backlog = packet.status.backlog
        stats.last_t_master_us = t_end
        stats.clock = model
        if packet.status.temperature_c is not None:
            stats.temperature_c = packet.status.temperature_c
        self._rate_events += len(events)
        now = time.monotonic()
        if now - self._rate_start >= _RATE_WINDOW_S:
            stats.rate_ev_s = self._rate_events / (now - self._rate_start)
            self._rate_events, self._rate_start = 0, now
        return Packet(self.name, events, triggers, t_start, t_end, packet.status)
