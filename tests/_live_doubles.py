"""Test doubles of the live path: a plausible simulated rig, a controller, a writer.

The rig double stands in for fieldrig.sim.SimRig behind the real sim adapter
(same window/detonate interface): background events at a fixed rate per camera
and a pulse train on trigger-in, deterministic from the window bounds.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from fieldrig.clock import ClockModel
from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE
from fieldrig.live.controller import ControllerError, ControllerStatus
from fieldrig.live.shot import ShotWindow
from fieldrig.recording import ShotWriter
from fieldrig.station import Station


class UniformRig:
    """``rate_per_us`` events per microsecond per camera, one rising edge per ms."""

    def __init__(self, station: Station, rate_per_us: float = 0.1) -> None:
        self.station = station
        self.rate_per_us = rate_per_us
        self.detonations: list[int] = []

    def window(self, camera: str, t0: int, t1: int) -> tuple[np.ndarray, np.ndarray]:
        step = 1.0 / self.rate_per_us
        first = int(np.ceil(t0 / step))
        last = int(np.ceil(t1 / step))
        events = np.zeros(max(0, last - first), EVENT_DTYPE)
        events["t"] = np.floor(np.arange(first, last) * step).astype(np.int64)
        events["x"] = events["t"] % 1280
        events["y"] = (events["t"] // 1280) % 720
        events["p"] = events["t"] % 2
        rises = np.arange(int(np.ceil(t0 / 1000)), int(np.ceil(t1 / 1000)), dtype=np.int64) * 1000
        triggers = np.zeros(len(rises), TRIGGER_DTYPE)
        triggers["t"], triggers["p"] = rises, 1
        return events, triggers

    def detonate(self, t_us: int) -> None:
        self.detonations.append(int(t_us))


class FakeController:
    """A controller whose fire pulse comes from :meth:`fire` at ``clock()`` master time."""

    def __init__(self, clock: Callable[[], int]) -> None:
        self.clock = clock
        self.connected = True
        self.armed = False
        self.calls: list[str] = []
        self._listener: Callable[[int], None] | None = None

    def arm(self) -> None:
        if not self.connected:
            raise ControllerError("fake controller: not connected")
        self.calls.append("arm")
        self.armed = True

    def disarm(self) -> None:
        self.calls.append("disarm")
        self.armed = False

    def fire(self) -> None:
        self.calls.append("fire")
        assert self._listener is not None
        threading.Thread(target=self._listener, args=(self.clock(),), daemon=True).start()

    def set_fire_listener(self, listener: Callable[[int], None]) -> None:
        self._listener = listener

    def status(self) -> ControllerStatus:
        return ControllerStatus(connected=self.connected, armed=self.armed, can_fire=True,
                                detail="fake://" if self.connected else "fake://: line gone")

    def recover(self) -> None:
        self.calls.append("recover")
        self.connected = True

    def close(self) -> None:
        self.calls.append("close")


class MemoryWriter:
    """Collects what the recorder writes (for tests of the recorder's logic in-process:
    in the rig, the writer lives in the recorder's own process)."""

    instances: ClassVar[list[MemoryWriter]] = []

    def __init__(self, path: Path, station: Station, shot_id: str, window: ShotWindow) -> None:
        self.path, self.shot_id, self.window = path, shot_id, window
        self.events: dict[str, list[np.ndarray]] = {}
        self.triggers: dict[str, list[np.ndarray]] = {}
        self.fire_time_us: int | None = None
        self.clocks: dict[str, ClockModel] = {}
        self.dropped: dict[str, int] = {}
        self.flushes = 0
        self.closed = False
        self.fail_after_events: int | None = None
        MemoryWriter.instances.append(self)
        path.write_bytes(b"")

    def append(self, camera: str, events: np.ndarray, triggers: np.ndarray) -> None:
        if self.fail_after_events is not None and self.total() >= self.fail_after_events:
            raise OSError(28, "No space left on device")
        self.events.setdefault(camera, []).append(events.copy())
        self.triggers.setdefault(camera, []).append(triggers.copy())

    def total(self) -> int:
        return sum(len(e) for chunks in self.events.values() for e in chunks)

    def camera_events(self, camera: str) -> np.ndarray:
        return np.concatenate(self.events.get(camera, [np.zeros(0, EVENT_DTYPE)]))

    def flush(self) -> None:
        self.flushes += 1

    def set_fire_time(self, t_us: int) -> None:
        self.fire_time_us = t_us

    def set_clock(self, camera: str, clock: ClockModel) -> None:
        self.clocks[camera] = clock

    def count_dropped(self, camera: str, n: int) -> None:
        self.dropped[camera] = self.dropped.get(camera, 0) + n

    def close(self) -> None:
        self.closed = True


def shot_writer_where_the_disk_fills(path: Path, station: Station, shot_id: str,
                                     window: ShotWindow) -> DiskFillsUp:
    return DiskFillsUp(path, station, shot_id, label=window.label)


class DiskFillsUp(ShotWriter):
    """The real writer, whose disk fills up while the file ``disk-full`` is beside the shot
    (the test makes it; the writer runs in the recorder's process): at the first flush
    after every camera has appended events, so each camera keeps data from before the
    fault whatever order its packets arrive in, every later append fails with ENOSPC."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.appended: set[str] = set()
        self.full = False

    def append(self, camera: str, events: np.ndarray, triggers: np.ndarray | None = None) -> None:
        if self.full:
            raise OSError(28, "No space left on device")
        super().append(camera, events, triggers)
        if len(events):
            self.appended.add(camera)

    def flush(self) -> None:
        super().flush()
        if (self.path.parent / "disk-full").exists() and self.appended >= set(self.station.cameras):
            self.full = True


class SlowDisk(ShotWriter):
    """The real writer, ``delay_s`` per append."""

    delay_s = 0.01

    def append(self, camera: str, events: np.ndarray, triggers: np.ndarray | None = None) -> None:
        time.sleep(self.delay_s)
        super().append(camera, events, triggers)


class VerySlowDisk(SlowDisk):
    delay_s = 0.3


def slow_disk(path: Path, station: Station, shot_id: str, window: ShotWindow) -> SlowDisk:
    return SlowDisk(path, station, shot_id, label=window.label)


def very_slow_disk(path: Path, station: Station, shot_id: str, window: ShotWindow) -> SlowDisk:
    return VerySlowDisk(path, station, shot_id, label=window.label)
