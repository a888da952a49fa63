"""The recorder process: reads the cameras' shared-memory rings and writes the shot file.

The daemon (:mod:`fieldrig.live.recorder`) spawns :func:`host_main` and drives it with
control messages over a pipe (:class:`Arm`, :class:`Fire`, :class:`Close`, ...); the
packets come through one :class:`~fieldrig.live.shm_ring.PacketRing` per camera. h5py
and the writer live here only, so the daemon's camera threads, its live extractor and
the HTTP loop never wait on this process's GIL.

:class:`RecorderHost` is the loop's logic, a plain object a test can drive in-process
with its own clock. Each turn takes at most ``turn_events`` from every camera in turn
(one camera's backlog never delays another's data by more than a turn), writes what
falls in the shot window, and flushes once ``flush_interval_s`` has passed since the
last flush, whatever the sizes of the appends: with turns bounded, at most about a
flush interval plus a turn of received data is unflushed. Its progress (per camera:
events taken, written, flushed, the master time flushed through, the last flush) is
published in a small shared-memory table, :class:`RecorderProgress`, that the daemon
reads for status and the crash drill.
"""

from __future__ import annotations

import contextlib
import logging
import os
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from fieldrig.clock import ClockModel
from fieldrig.errors import FieldrigError
from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE, Packet
from fieldrig.live.process import keep_freed_memory
from fieldrig.live.ring import PreTriggerRing
from fieldrig.live.shm_ring import NO_TIME, PacketRing, RingSpec, close_segment, create_segment
from fieldrig.live.shot import ShotWindow
from fieldrig.station import Station

log = logging.getLogger(__name__)

TURN_EVENTS = 2_000_000
"""At most this many events (32 MB) of one camera per turn."""
_IDLE_WAIT_S = 0.002
"""With every ring empty, wait this long for a message before looking again."""
_EARLY_SPAN_US = 1_200_000
"""Kept of what comes before the Arm message (the longest pre-trigger window and margin):
the daemon puts packets in the rings only once a shot is armed."""


class ShotFileWriter(Protocol):
    """What the recorder needs of fieldrig.recording.ShotWriter."""

    def append(self, camera: str, events: np.ndarray, triggers: np.ndarray) -> None: ...
    def flush(self) -> None: ...
    def set_fire_time(self, t_us: int) -> None: ...
    def set_clock(self, camera: str, clock: ClockModel) -> None: ...
    def count_dropped(self, camera: str, n: int) -> None: ...
    def close(self) -> None: ...


WriterFactory = Callable[[Path, Station, str, ShotWindow], ShotFileWriter]
"""Makes a shot's writer, in the recorder process: a module-level name (it is pickled)."""


def shot_writer(path: Path, station: Station, shot_id: str, window: ShotWindow) -> ShotFileWriter:
    """The daemon's writer: fieldrig.recording's SWMR ShotWriter."""
    from fieldrig.recording import ShotWriter

    return ShotWriter(path, station, shot_id, label=window.label)


# --- messages: daemon -> recorder -------------------------------------------------------
@dataclass(frozen=True)
class Arm:
    """Keep the pre-trigger window (plus margin) of every camera from now on."""

    shot_id: str
    window: ShotWindow


@dataclass(frozen=True)
class Fire:
    """Open the shot file, write the ring's part of the window, then every packet in it."""

    shot_id: str
    path: Path
    fire_time_us: int
    clocks: dict[str, ClockModel]
    writer_factory: WriterFactory


@dataclass(frozen=True)
class Dropped:
    """Events of the shot window lost before the ring (counted in the file)."""

    camera: str
    events: int


@dataclass(frozen=True)
class Close:
    """Flush and close the shot (or drop the pre-trigger ring, if not fired)."""

    shot_id: str
    ended_by: str
    clocks: dict[str, ClockModel] = field(default_factory=dict)


@dataclass(frozen=True)
class Stop:
    """Close whatever is open and end the process."""


# --- messages: recorder -> daemon -------------------------------------------------------
@dataclass(frozen=True)
class Ready:
    pid: int
    warm_up: str | None
    """Why the warm-up was skipped, if it was."""


@dataclass(frozen=True)
class Opened:
    shot_id: str
    dropped: dict[str, int]
    """Events of the window the pre-trigger ring had let go (a fire known too late)."""


@dataclass(frozen=True)
class Failed:
    """Writing the shot failed (disk full, file gone): the file is closed with what it has."""

    shot_id: str
    reason: str


@dataclass(frozen=True)
class Closed:
    shot_id: str
    events: dict[str, int]
    triggers: dict[str, int]
    fault: str | None


# --- progress in shared memory ----------------------------------------------------------
RECEIVED, WRITTEN, FLUSHED, FLUSHED_THROUGH_US, TAKEN_THROUGH_US, LAST_FLUSH_S = range(6)
"""Columns of a camera's row (float64: counts below 2**53 are exact)."""
FLUSHES, HEARTBEAT_S, PID, RING_EVENTS, FIRE_TIME_US = range(5)
"""Columns of row 0, the process's own; except ``FIRE_TIME_US``, which the daemon writes
as the fire becomes known (NaN otherwise): the recorder stops letting its pre-trigger ring
forget at once, however late it reads the :class:`Fire` message."""
_PROGRESS_COLUMNS = 6


class RecorderProgress:
    """The recorder process's progress, one row per camera, written by the recorder (but
    for ``FIRE_TIME_US``, the daemon's).

    Times: ``*_S`` are ``time.monotonic()`` (one clock for every process of the machine);
    ``*_US`` master time, NaN until known. ``FLUSHED_THROUGH_US`` is the end of the last
    packet whose events a flush made durable (the shot's data at risk is what the daemon
    holds past it).
    """

    def __init__(self, cameras: list[str], memory: shared_memory.SharedMemory, owner: bool) -> None:
        self.cameras = cameras
        self._memory = memory
        self._owner = owner
        self.table = np.frombuffer(memory.buf, np.float64, (1 + len(cameras)) * _PROGRESS_COLUMNS
                                   ).reshape(1 + len(cameras), _PROGRESS_COLUMNS)
        self.rows = {camera: i + 1 for i, camera in enumerate(cameras)}

    @classmethod
    def create(cls, cameras: list[str]) -> RecorderProgress:
        memory = create_segment("progress", 8 * _PROGRESS_COLUMNS * (1 + len(cameras)))
        progress = cls(cameras, memory, owner=True)
        progress.table[:] = 0.0
        progress.table[1:, [FLUSHED_THROUGH_US, TAKEN_THROUGH_US]] = np.nan
        progress.table[0, FIRE_TIME_US] = np.nan
        return progress

    @classmethod
    def attach(cls, cameras: list[str], name: str) -> RecorderProgress:
        return cls(cameras, shared_memory.SharedMemory(name=name), owner=False)

    @property
    def name(self) -> str:
        return self._memory.name

    def camera(self, camera: str) -> dict[str, float | None]:
        row = self.table[self.rows[camera]]
        def time_or_none(value: float) -> float | None:
            return None if np.isnan(value) else float(value)
        return {"received_events": int(row[RECEIVED]), "written_events": int(row[WRITTEN]),
                "flushed_events": int(row[FLUSHED]),
                "flushed_through_us": time_or_none(row[FLUSHED_THROUGH_US]),
                "taken_through_us": time_or_none(row[TAKEN_THROUGH_US]),
                "last_flush_monotonic_s": float(row[LAST_FLUSH_S]) or None}

    def close(self) -> None:
        self.table = None  # type: ignore[assignment]
        close_segment(self._memory, self._owner)


# --- the loop ---------------------------------------------------------------------------
def _clip(packet: Packet, t0: int, t1: int) -> tuple[np.ndarray, np.ndarray]:
    t = packet.events["t"]
    events = packet.events
    if len(t) and (t[0] >= t1 or t[-1] < t0):
        events = events[:0]
    elif len(t) and (t[0] < t0 or t[-1] >= t1):
        # Only a packet across a window edge: searchsorted copies the strided times first.
        events = events[np.searchsorted(t, t0):np.searchsorted(t, t1)]
    tt = packet.triggers["t"]
    triggers = packet.triggers[(tt >= t0) & (tt < t1)] if len(tt) else packet.triggers
    return events, triggers


def _concatenate_events(parts: list[np.ndarray]) -> np.ndarray:
    """One array of the parts, copied as opaque records: numpy concatenates structured
    arrays field by field, 3x slower."""
    if len(parts) == 1:
        return parts[0]
    record = np.dtype((np.void, EVENT_DTYPE.itemsize))
    return np.concatenate([part.view(record) for part in parts]).view(EVENT_DTYPE)


def _own_copy(packet: Packet) -> Packet:
    """The packet out of the ring, for the pre-trigger ring to keep."""
    raw = np.dtype((np.void, EVENT_DTYPE.itemsize))
    return Packet(packet.camera, packet.events.view(raw).copy().view(EVENT_DTYPE),
                  packet.triggers.copy(), packet.t_start, packet.t_end)


@dataclass
class _Shot:
    shot_id: str
    window: ShotWindow
    fire_time_us: int | None = None
    writer: ShotFileWriter | None = None
    events: dict[str, int] = field(default_factory=dict)
    triggers: dict[str, int] = field(default_factory=dict)
    unflushed_through: dict[str, int] = field(default_factory=dict)
    forgotten: dict[str, int] = field(default_factory=dict)

    def bounds(self) -> tuple[int, int]:
        assert self.fire_time_us is not None
        return (self.fire_time_us - int(self.window.pre_trigger_ms * 1000),
                self.fire_time_us + int(self.window.post_trigger_ms * 1000))


class _Forgotten:
    """Spans of the packets the pre-trigger ring let go (the newest few seconds of them)."""

    _KEEP_US = 5_000_000

    def __init__(self) -> None:
        self.spans: dict[str, deque[tuple[int, int, int]]] = {}

    def add(self, packet: Packet) -> None:
        spans = self.spans.setdefault(packet.camera, deque())
        spans.append((packet.t_start, packet.t_end, len(packet.events)))
        while spans and spans[0][1] < packet.t_end - self._KEEP_US:
            spans.popleft()

    def counted(self, t0: int, t1: int) -> dict[str, int]:
        """Per camera, events of the packets let go that overlap ``[t0, t1)``."""
        out = {}
        for camera, spans in self.spans.items():
            n = sum(k for start, end, k in spans if end > t0 and start < t1)
            if n:
                out[camera] = n
        return out


class RecorderHost:
    """The recorder process's state and one turn of its loop (see the module doc)."""

    def __init__(self, rings: dict[str, PacketRing], progress: RecorderProgress, station: Station,
                 send: Callable[[Any], None], flush_interval_s: float, ring_margin_us: int,
                 clock: Callable[[], float] = time.monotonic,
                 turn_events: int = TURN_EVENTS) -> None:
        self.rings = rings
        self.progress = progress
        self.station = station
        self.send = send
        self.flush_interval_s = flush_interval_s
        self.ring_margin_us = ring_margin_us
        self.clock = clock
        self.turn_events = turn_events
        self.shot: _Shot | None = None
        self.ring: PreTriggerRing | None = None
        self._forgotten = _Forgotten()
        self.last_flush = clock()
        self.flushes = 0

    # -- control ---------------------------------------------------------------------
    def handle(self, message: Any) -> None:
        if isinstance(message, Arm):
            early = self.ring if self.shot is None else None  # put before this message came
            self._end_shot("re-armed")
            self.shot = _Shot(message.shot_id, message.window)
            self._forgotten = _Forgotten()
            span_us = int(message.window.pre_trigger_ms * 1000) + self.ring_margin_us
            self.ring = PreTriggerRing(span_us, on_discard=self._forgotten.add)
            for packets in (early.since(-(1 << 62)) if early is not None else {}).values():
                for packet in packets:
                    self.ring.push(packet)
        elif isinstance(message, Fire):
            self._open(message)
        elif isinstance(message, Dropped):
            if self.shot is not None and self.shot.writer is not None:
                self._guarded(lambda w: w.count_dropped(message.camera, message.events))
        elif isinstance(message, Close):
            if self.shot is not None and self.shot.shot_id == message.shot_id:
                for camera, clock in message.clocks.items():
                    self._guarded(lambda w, c=camera, k=clock: w.set_clock(c, k))
                self.close(message.ended_by)
        else:
            raise TypeError(f"recorder: unknown message {message!r}")

    def _open(self, message: Fire) -> None:
        shot = self.shot
        if shot is None or shot.shot_id != message.shot_id:
            shot = self.shot = _Shot(message.shot_id, ShotWindow())
        shot.fire_time_us = message.fire_time_us
        try:
            shot.writer = message.writer_factory(message.path, self.station, shot.shot_id, shot.window)
            shot.writer.set_fire_time(message.fire_time_us)
            for camera, clock in message.clocks.items():
                shot.writer.set_clock(camera, clock)
        except (OSError, FieldrigError) as error:
            self._failed(f"opening {message.path}: {error}")
            return
        ring, self.ring = self.ring, None
        t0, t1 = shot.bounds()
        if ring is not None:
            for camera, n in self._forgotten.counted(t0, t1).items():
                log.error("camera %r: %d events of the window were let go by the pre-trigger "
                          "ring before the fire was known (counted as dropped)", camera, n)
                shot.forgotten[camera] = n
                if not self._guarded(lambda w, c=camera, k=n: w.count_dropped(c, k)):
                    return
            for camera, packets in ring.since(t0).items():
                self._write(camera, packets)
                if shot.writer is None:  # the write failed: Failed and Closed are sent
                    return
        self.last_flush = -float("inf")  # the pre-trigger window is made durable at once
        self._maybe_flush()
        if shot.writer is None:
            return
        self.send(Opened(shot.shot_id, dict(shot.forgotten)))

    def _guarded(self, action: Callable[[ShotFileWriter], None]) -> bool:
        shot = self.shot
        if shot is None or shot.writer is None:
            return False
        try:
            action(shot.writer)
            return True
        except (OSError, FieldrigError) as error:  # disk full, file gone: end the shot visibly
            self._failed(f"writing {getattr(shot.writer, 'path', 'shot file')}: {error}")
            return False

    def _failed(self, reason: str) -> None:
        shot = self.shot
        assert shot is not None
        log.error("shot %s: %s", shot.shot_id, reason)
        self.send(Failed(shot.shot_id, reason))
        self._end_shot("fault", reason)

    def _end_shot(self, ended_by: str, fault: str | None = None) -> None:
        shot, self.shot, self.ring = self.shot, None, None
        if shot is None or shot.writer is None:
            return
        writer, shot.writer = shot.writer, None
        try:
            writer.close()
            self._mark_flushed(shot)
        except (OSError, FieldrigError) as error:
            fault = fault or f"closing {getattr(writer, 'path', 'shot file')}: {error}"
            log.error("shot %s: closing failed: %s (data up to the last flush is kept)",
                      shot.shot_id, error)
        log.info("shot %s closed (%s)", shot.shot_id, ended_by)
        self.send(Closed(shot.shot_id, dict(shot.events), dict(shot.triggers), fault))

    def close(self, ended_by: str) -> None:
        """End the open shot with what the rings hold: what the daemon received before the
        close is the shot's (a disarm keeps it), and it puts nothing more once it is over."""
        while self.shot is not None and self.shot.writer is not None and self.step():
            pass
        self._end_shot(ended_by)

    def write_what_is_left(self) -> None:
        """The daemon is gone: write what its rings still hold and flush, without closing."""
        log.error("recorder: the daemon is gone; writing what it left in the rings")
        while self.step():
            pass
        shot = self.shot
        if shot is not None and self._guarded(lambda w: w.flush()):
            self._mark_flushed(shot)

    # -- data ------------------------------------------------------------------------
    def step(self) -> int:
        """One turn: every camera's ring once, then a flush if due; events taken."""
        taken = 0
        for camera, ring in self.rings.items():
            packets = ring.take(self.turn_events)
            if not packets:
                continue
            n = sum(len(p.events) for p in packets)
            taken += n
            row = self.progress.table[self.progress.rows[camera]]
            row[RECEIVED] += n
            try:
                self._consume(camera, packets)
            finally:
                ring.release()
            row[TAKEN_THROUGH_US] = packets[-1].t_end
        self._maybe_flush()
        table = self.progress.table
        table[0, FLUSHES] = self.flushes
        table[0, HEARTBEAT_S] = self.clock()
        table[0, RING_EVENTS] = self.ring.events if self.ring is not None else 0
        return taken

    def _consume(self, camera: str, packets: list[Packet]) -> None:
        shot = self.shot
        if shot is not None and shot.writer is not None:
            self._write(camera, packets)
        else:  # armed: keep the newest span, out of the shared ring
            if self.ring is None:  # the Arm message is still on its way
                self.ring = PreTriggerRing(_EARLY_SPAN_US)
            if not np.isnan(self.progress.table[0, FIRE_TIME_US]):
                self.ring.span_us = 1 << 62  # fired: nothing may go before the file is open
            for packet in packets:
                self.ring.push(_own_copy(packet))

    def _write(self, camera: str, packets: list[Packet]) -> None:
        """Clip the camera's packets to the shot window and append them in one call."""
        shot = self.shot
        assert shot is not None and shot.writer is not None
        if not packets:
            return
        t0, t1 = shot.bounds()
        event_parts, trigger_parts = [], []
        for packet in packets:
            events, triggers = _clip(packet, t0, t1)
            event_parts.append(events)
            trigger_parts.append(triggers)
        events = _concatenate_events(event_parts)
        triggers = np.concatenate(trigger_parts) if len(trigger_parts) > 1 else trigger_parts[0]
        if (len(events) or len(triggers)) and \
                not self._guarded(lambda w: w.append(camera, events, triggers)):
            return
        shot.events[camera] = shot.events.get(camera, 0) + len(events)
        shot.triggers[camera] = shot.triggers.get(camera, 0) + len(triggers)
        shot.unflushed_through[camera] = max(packets[-1].t_end,
                                             shot.unflushed_through.get(camera, NO_TIME))
        self.progress.table[self.progress.rows[camera], WRITTEN] = shot.events[camera]

    def _maybe_flush(self) -> None:
        now = self.clock()
        shot = self.shot
        if shot is None or shot.writer is None or now - self.last_flush < self.flush_interval_s:
            return
        if self._guarded(lambda w: w.flush()):
            self.flushes += 1
            self.last_flush = now
            self._mark_flushed(shot)

    def _mark_flushed(self, shot: _Shot) -> None:
        now = self.clock()
        for camera, t in shot.unflushed_through.items():
            row = self.progress.table[self.progress.rows[camera]]
            row[FLUSHED] = shot.events.get(camera, 0)
            row[FLUSHED_THROUGH_US] = t
            row[LAST_FLUSH_S] = now

    def warm_up(self, writer_factory: WriterFactory) -> str | None:
        """Write a throwaway shot, once: the first append of a process took 200 ms more than
        the next (the writer's kernels loaded from cache, the compression threads started),
        and the first shot's first append comes at its fire, with the burst. None, or why
        it was skipped."""
        try:
            with tempfile.TemporaryDirectory(prefix="fieldrig-warm-up-") as folder:
                writer = writer_factory(Path(folder) / "warm-up.h5", self.station, "warm-up",
                                        ShotWindow(label="warm-up"))
                try:
                    # Two of each: a packet's fields are strided (one alone is contiguous).
                    events, triggers = np.zeros(2, EVENT_DTYPE), np.zeros(2, TRIGGER_DTYPE)
                    for camera in self.station.camera:
                        writer.append(camera.name, events, triggers)
                    writer.flush()
                finally:
                    writer.close()
        except (OSError, FieldrigError) as error:  # a full /tmp is no reason not to start
            log.warning("recorder warm-up skipped (the first shot pays for it): %s", error)
            return str(error)
        return None


def host_main(conn: Connection, specs: list[RingSpec], progress_name: str, station: Station,
              writer_factory: WriterFactory, flush_interval_s: float, ring_margin_us: int,
              log_level: int) -> None:
    """The recorder process's entry point (spawned by fieldrig.live.recorder.Recorder)."""
    logging.basicConfig(level=log_level, format="%(levelname)s recorder[%(process)d] %(name)s: %(message)s")
    keep_freed_memory()  # appends are allocated and freed by the thousand a second
    rings = {spec.camera: PacketRing.attach(spec) for spec in specs}
    progress = RecorderProgress.attach([spec.camera for spec in specs], progress_name)
    progress.table[0, PID] = os.getpid()

    def send(message: Any) -> None:
        with contextlib.suppress(OSError):  # the daemon is gone; what is written stays
            conn.send(message)

    host = RecorderHost(rings, progress, station, send, flush_interval_s, ring_margin_us)
    conn.send(Ready(os.getpid(), host.warm_up(writer_factory)))
    try:
        while True:
            while conn.poll(0):
                message = conn.recv()
                if isinstance(message, Stop):
                    return
                host.handle(message)
            if not host.step():
                conn.poll(_IDLE_WAIT_S)
    except (EOFError, OSError):
        host.write_what_is_left()
        # Not closed: the shot did not end, and the file says so (incomplete, as after a
        # crash) for the daemon's recovery when it starts again.
        os._exit(1)
    finally:
        host.close("recorder stopped")
        del host
        for ring in rings.values():
            ring.close()
        progress.close()
