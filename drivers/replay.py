"""Replay: EVT3/EVT2 ``.raw`` recordings and fieldrig shot files played at recorded pace.

Station options (``[camera.options]``): ``file`` (required), ``speed`` (1 = the
recorded pace; default: the daemon's ``--speed``), ``device.packet_us`` (span of one
packet, default 1000 us), ``device.camera`` (the camera's name inside a shot file;
default: this station entry's name).

A ``.raw`` file holds the camera's local clock and its trigger edges, so it is
synced like a live camera. A shot file is already on the master timeline: its
sync mode is ``master`` and its times pass through unchanged.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from fieldrig.drivers._pacing import PaceClock
from fieldrig.events import Packet, PacketStatus, empty_events, empty_triggers
from fieldrig.live.adapters import (
    AdapterEnvironment,
    CameraAdapter,
    CameraError,
    CameraSettings,
    StaticSync,
    sync_mode_of,
)
from fieldrig.station import Camera

DEFAULT_PACKET_US = 1000
_SHOT_READ_US = 50_000
_RAW_CHUNK_BYTES = 1 << 20
_MAX_CATCH_UP_PACKETS = 20


def _raw_chunks(path: Path) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    from fieldrig.formats import iter_raw

    yield from iter_raw(path, _RAW_CHUNK_BYTES)


def _shot_chunks(path: Path, camera: str) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    from fieldrig.recording import ShotReader

    with ShotReader(path) as shot:
        if camera not in shot.cameras:
            raise CameraError(f"replay {path}: no camera {camera!r} in the shot (has {shot.cameras})")
        triggers = shot.triggers(camera)
        if not shot.event_count(camera):
            yield empty_events(), triggers
            return
        t0 = int(shot.events(camera, None, None)[:1]["t"][0])
        last = int(shot.events(camera, None, None)[-1:]["t"][0])
        for start in range(t0, last + 1, _SHOT_READ_US):
            stop = start + _SHOT_READ_US
            mask = (triggers["t"] >= start) & (triggers["t"] < stop)
            yield shot.events(camera, start, stop), triggers[mask]


class _Buffer:
    """Time-ordered chunks, cut at arbitrary times."""

    def __init__(self, chunks: Iterator[tuple[np.ndarray, np.ndarray]]) -> None:
        self._chunks = chunks
        self.events = empty_events()
        self.triggers = empty_triggers()
        self.exhausted = False

    def _newest(self) -> int | None:
        times = [a["t"][-1] for a in (self.events, self.triggers) if len(a)]
        return int(max(times)) if times else None

    def first_time(self) -> int | None:
        while not self.exhausted and not len(self.events) and not len(self.triggers):
            self._pull()
        times = [a["t"][0] for a in (self.events, self.triggers) if len(a)]
        return int(min(times)) if times else None

    def _pull(self) -> None:
        try:
            events, triggers = next(self._chunks)
        except StopIteration:
            self.exhausted = True
            return
        self.events = np.concatenate([self.events, events]) if len(self.events) else events
        self.triggers = np.concatenate([self.triggers, triggers]) if len(self.triggers) else triggers

    def take_before(self, t_end: int) -> tuple[np.ndarray, np.ndarray]:
        while not self.exhausted and ((newest := self._newest()) is None or newest < t_end):
            self._pull()
        k = int(np.searchsorted(self.events["t"], t_end))
        j = int(np.searchsorted(self.triggers["t"], t_end))
        events, self.events = self.events[:k], self.events[k:]
        triggers, self.triggers = self.triggers[:j], self.triggers[j:]
        return events, triggers

    @property
    def empty(self) -> bool:
        return self.exhausted and not len(self.events) and not len(self.triggers)


class _ReplayAcquire:
    def __init__(self, camera: Camera, environment: AdapterEnvironment) -> None:
        self.camera = camera
        self.speed = environment.speed
        self.packet_us = DEFAULT_PACKET_US
        self.path: Path | None = None
        self.inner_name = camera.name
        self.running = False

    def open(self) -> None:
        pass

    def configure(self, settings: CameraSettings) -> None:
        name = self.camera.name
        if settings.file is None:
            raise CameraError(f"camera {name!r} (replay): options.file is required")
        if settings.biases or settings.roi or settings.rate_limit_mev_s:
            raise CameraError(f"camera {name!r} (replay): biases, roi and rate_limit_mev_s cannot "
                              "change a recording; remove them")
        unknown = sorted(set(settings.device) - {"packet_us", "camera"})
        if unknown:
            raise CameraError(f"camera {name!r} (replay): unknown device option(s) {unknown}")
        self.path = Path(settings.file)
        if not self.path.is_file():
            raise CameraError(f"camera {name!r} (replay): {self.path}: no such file")
        if self.path.suffix not in (".raw", ".h5", ".hdf5"):
            raise CameraError(f"camera {name!r} (replay): {self.path}: not a .raw or shot (.h5) file")
        self.speed = settings.speed or self.speed
        self.packet_us = int(settings.device.get("packet_us", DEFAULT_PACKET_US))
        self.inner_name = str(settings.device.get("camera", name))

    @property
    def is_shot_file(self) -> bool:
        return self.path is not None and self.path.suffix in (".h5", ".hdf5")

    def start(self) -> None:
        self.running = True

    def stop(self) -> None:
        self.running = False

    def close(self) -> None:
        self.running = False


class _ReplayData:
    def __init__(self, acquire: _ReplayAcquire) -> None:
        self.acquire = acquire
        self._buffer: _Buffer | None = None
        self._clock: PaceClock | None = None
        self._t_us = 0

    def _begin(self) -> bool:
        acquire = self.acquire
        assert acquire.path is not None
        chunks = (_shot_chunks(acquire.path, acquire.inner_name) if acquire.is_shot_file
                  else _raw_chunks(acquire.path))
        self._buffer = _Buffer(chunks)
        first = self._buffer.first_time()
        if first is None:
            return False
        self._t_us = first
        self._clock = PaceClock(acquire.speed, origin_us=first)
        return True

    def read(self, timeout_s: float) -> Packet | None:
        acquire = self.acquire
        if not acquire.running:
            raise CameraError(f"camera {acquire.camera.name!r} (replay): read before start")
        if self._buffer is None and not self._begin():
            raise EOFError(str(acquire.path))
        assert self._buffer is not None and self._clock is not None
        if self._buffer.empty:
            raise EOFError(str(acquire.path))
        t0 = self._t_us
        if not self._clock.wait_until(t0 + acquire.packet_us, timeout_s):
            return None
        t1 = min(self._clock.now_us(), t0 + acquire.packet_us * _MAX_CATCH_UP_PACKETS)
        t1 = t0 + max(1, (t1 - t0) // acquire.packet_us) * acquire.packet_us
        events, triggers = self._buffer.take_before(t1)
        self._t_us = t1
        return Packet(acquire.camera.name, events, triggers, t0, t1,
                      PacketStatus(backlog=len(self._buffer.events)))


def replay_camera(camera: Camera, environment: AdapterEnvironment) -> CameraAdapter:
    """Factory of the ``replay`` driver (entry point ``fieldrig.cameras``)."""
    acquire = _ReplayAcquire(camera, environment)
    sync = StaticSync(sync_mode_of(camera))
    file = str(camera.options.get("file", ""))
    if file.endswith((".h5", ".hdf5")):
        sync.set_mode("master")  # a shot file is already on the master timeline
    return CameraAdapter(camera, acquire, sync, _ReplayData(acquire))
