"""The recorder, daemon side: a process of its own, fed through shared memory.

The shot file is written by a spawned child process (:mod:`fieldrig.live.recorder_host`),
so that its HDF5 appends, compression and flushes never hold the daemon's GIL: the
camera threads, the live extractor and the HTTP loop run beside it on their own.
This module is what the daemon holds of it:

- :class:`RingSink`, the recorder's consumer on the bus: every packet published while a
  shot is armed or recording is copied, in its camera's thread, into that camera's
  :class:`~fieldrig.live.shm_ring.PacketRing`. A full ring drops the packet and counts
  it per camera (bus stats, status, ``/metrics``, a WARNING, and the file when the
  packet overlaps the shot window): nothing is lost silently, and no producer waits.
- :class:`Recorder`, which follows the shot machine and tells the process what to do
  (:class:`~fieldrig.live.recorder_host.Arm`, ``Fire``, ``Close``... over a pipe),
  decides when the window is complete, and hands the closed shot to the rig.

Health (read by the rig's status and the health checks): :attr:`Recorder.fault` is None
while the process runs, else one line saying what happened to it ("recorder process
died (exit code -9)"). A dead recorder is not restarted: the open shot ends in a fault
(the file keeps what was flushed) and arming is refused until the daemon restarts.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel

from fieldrig.clock import ClockModel
from fieldrig.events import EVENT_DTYPE, Packet
from fieldrig.live import recorder_host as host
from fieldrig.live.bus import PacketBus, SubscriptionStats
from fieldrig.live.recorder_host import WriterFactory, shot_writer
from fieldrig.live.shm_ring import (
    DROPPED_EVENTS,
    DROPPED_PACKETS,
    HIGH_WATER,
    NO_TIME,
    OFFERED_T_END,
    TAKEN_EVENTS,
    PacketRing,
    remove_stale_segments,
    shm_room_bytes,
)
from fieldrig.live.shot import ShotMachine, ShotState, ShotWindow, Transition, TransitionRefused
from fieldrig.station import Station

__all__ = ["Recorder", "RecorderStatus", "RingSink", "ShotOutcome", "WriterFactory", "shot_writer"]

log = logging.getLogger(__name__)

_POLL_S = 0.005
"""The supervising thread looks at the process, the window and the drops this often."""
_STALL_S = 5.0
"""Finish a shot whose cameras all stopped advancing for this long (wall time)."""
_START_TIMEOUT_S = 120.0
"""The process must have started and warmed up within this (imports, a first write)."""
_DROP_LOG_INTERVAL_S = 1.0
_DROP_SEND_S = 0.25
_RECORDING = (ShotState.ARMED, ShotState.TRIGGERED, ShotState.RECORDING)


@dataclass
class ShotOutcome:
    """What the recorder hands over when a shot's file is closed."""

    shot_id: str
    path: Path
    window: ShotWindow
    fire_time_us: int | None
    events: dict[str, int] = field(default_factory=dict)
    triggers: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    ended_by: str = "window complete"
    fault: str | None = None


class RecorderCamera(BaseModel):
    """One camera as the recorder process has it (status)."""

    queued_events: int
    """In its shared-memory ring, not yet taken by the process."""
    dropped_events: int
    """Refused by a full ring since the daemon started."""
    received_events: int
    """Taken from the ring by the process since it started."""
    written_events: int
    """Appended to the open (or last) shot's file."""
    flushed_events: int
    flushed_through_us: float | None
    """Master time up to which the shot's file holds this camera's data for good."""
    received_through_us: int | None
    """Master time up to which the daemon has this camera's data."""
    at_risk_ms: float | None
    """While a shot is written: received minus flushed, in ms of master time."""
    last_flush_age_s: float | None


class RecorderStatus(BaseModel):
    alive: bool
    pid: int | None
    fault: str | None
    flushes: int
    flush_interval_s: float
    ring_events: int
    """Events the process holds in its pre-trigger ring (while armed)."""
    cameras: dict[str, RecorderCamera]


class RingSink:
    """The recorder's consumer on the bus: one shared-memory ring per camera (module doc)."""

    name = "recorder"
    lossless = True

    def __init__(self, cameras: list[str], queue_events: int, wanted: Callable[[], bool],
                 on_drop: Callable[[Packet], None]) -> None:
        per_camera = max(1, queue_events // max(1, len(cameras)))
        room = shm_room_bytes()
        need = len(cameras) * per_camera * EVENT_DTYPE.itemsize
        if room is not None and need > room * 0.8:
            # A write past the room of /dev/shm would kill the daemon (SIGBUS), not fail.
            fitted = max(1, int(room * 0.8) // (len(cameras) * EVENT_DTYPE.itemsize))
            log.warning("/dev/shm has %d MB free; the recorder's rings get %d MB instead of %d MB",
                        room >> 20, (fitted * len(cameras) * EVENT_DTYPE.itemsize) >> 20, need >> 20)
            per_camera = fitted
        self.rings = {camera: PacketRing.create(camera, per_camera) for camera in cameras}
        self.wanted = wanted
        self.on_drop = on_drop
        self._closed = False
        self._last_drop_log = 0.0

    def put(self, packet: Packet, arrived_ns: int | None = None) -> bool:
        """Copy the packet into its camera's ring while a shot wants it (producer thread)."""
        ring = self.rings.get(packet.camera)
        if ring is None or self._closed:
            return False
        if not self.wanted():
            ring.offer(packet.t_end)
            return True
        if ring.put(packet):
            return True
        self.on_drop(packet)
        ring.offer(packet.t_end)  # after the drop is noted: the window's end waits for it
        now = time.monotonic()
        if now - self._last_drop_log >= _DROP_LOG_INTERVAL_S:
            self._last_drop_log = now
            log.warning("recorder ring of camera %r is full: %d events dropped so far (by "
                        "camera: %s)", packet.camera, int(ring.header[DROPPED_EVENTS]),
                        self.dropped_by_camera())
        return False

    def fill(self) -> float:
        """The fullest camera ring's share of its capacity (events) now."""
        return max((r.queued_events() / r.spec.capacity_events for r in self.rings.values()),
                   default=0.0)

    def dropped_by_camera(self) -> dict[str, int]:
        return {c: int(r.header[DROPPED_EVENTS]) for c, r in self.rings.items()
                if r.header[DROPPED_EVENTS]}

    def stats(self) -> SubscriptionStats:
        rings = self.rings.values()
        return SubscriptionStats(
            self.name, sum(int(r.header[TAKEN_EVENTS]) for r in rings),
            sum(int(r.header[DROPPED_EVENTS]) for r in rings),
            sum(int(r.header[DROPPED_PACKETS]) for r in rings),
            sum(r.queued_events() for r in rings),
            sum(r.spec.capacity_events for r in rings),
            sum(int(r.header[HIGH_WATER]) for r in rings), self.dropped_by_camera())

    def close(self) -> None:
        self._closed = True

    def release(self) -> None:
        """Remove the segments (after the process is gone)."""
        for ring in self.rings.values():
            ring.close()


class Recorder:
    """The recorder process and its supervision (module doc)."""

    def __init__(self, bus: PacketBus, machine: ShotMachine, station: Station, shots_dir: Path,
                 writer_factory: WriterFactory, clocks: Callable[[], dict[str, ClockModel]],
                 live_cameras: Callable[[], set[str]],
                 on_closed: Callable[[ShotOutcome], None],
                 flush_interval_s: float = 0.25, ring_margin_ms: float = 200.0,
                 queue_events: int = (1 << 30) // EVENT_DTYPE.itemsize) -> None:
        self.machine = machine
        self.station = station
        self.shots_dir = shots_dir
        self.writer_factory = writer_factory
        """Sent with each shot's Fire: a module-level name (the process unpickles it)."""
        self.clocks = clocks
        self.live_cameras = live_cameras
        self.on_closed = on_closed
        self.flush_interval_s = flush_interval_s
        self.fault: str | None = None
        """None while the recorder process runs; else what happened to it (module doc)."""
        cameras = [c.name for c in station.camera]
        remove_stale_segments()
        self.sink = RingSink(cameras, queue_events,
                             wanted=lambda: machine.state in _RECORDING, on_drop=self._on_drop)
        self.progress = host.RecorderProgress.create(cameras)
        context = multiprocessing.get_context("spawn")
        self._conn, child_conn = context.Pipe()
        self.process = context.Process(
            target=host.host_main, name="fieldrig-recorder", daemon=True,
            args=(child_conn, [r.spec for r in self.sink.rings.values()], self.progress.name,
                  station, writer_factory, flush_interval_s, int(ring_margin_ms * 1000),
                  logging.getLogger("fieldrig").getEffectiveLevel()))
        self._child_conn = child_conn
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._supervise, name="recorder", daemon=True)
        self._shot: ShotOutcome | None = None
        """The shot the process has open (after Fire, until Closed)."""
        self._dropped_spans: list[tuple[str, int, int, int]] = []
        self._drops_lock = threading.Lock()
        self._drops_unsent: dict[str, int] = {}
        self._drops_sent_at = 0.0
        self._last_progress = 0.0
        self._progress_mark: tuple[int, ...] = ()
        bus.attach(self.sink)
        machine.listen(self._on_transition)

    # --- life cycle ---------------------------------------------------------------------
    def start(self) -> None:
        """Spawn the process and wait until it is ready (before the cameras stream: its
        start-up and warm-up would otherwise take their CPU)."""
        self.process.start()
        self._child_conn.close()
        try:
            if not self._conn.poll(_START_TIMEOUT_S):
                raise EOFError(f"no answer within {_START_TIMEOUT_S:g} s")
            ready = self._conn.recv()
            log.info("recorder process %d ready", ready.pid)
        except (EOFError, OSError) as error:
            self.fault = f"recorder process did not start: {error}"
            log.error("%s", self.fault)
        self._thread.start()

    def discard(self) -> None:
        """Remove the rings and the progress table of a recorder never started (the rig
        that made it failed to build): tmpfs pages stay until removed."""
        self.sink.close()
        self.sink.release()
        self.progress.close()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.sink.close()
        if self._shot is not None:
            self._shot.ended_by = "daemon stopped"
        if self.process.is_alive():
            self._send(host.Stop())
            self.process.join(30.0)
            if self.process.is_alive():
                log.error("recorder process %d did not stop; killing it", self.process.pid)
                self.process.kill()
                self.process.join(5.0)
        self._receive_all()  # the Closed of a shot the stop ended
        self._conn.close()
        self.sink.release()
        self.progress.close()

    def _send(self, message: Any) -> None:
        with self._send_lock:
            try:
                self._conn.send(message)
            except OSError as error:
                log.error("recorder process unreachable: %s", error)

    # --- the shot machine ----------------------------------------------------------------
    def _on_transition(self, record: Transition) -> None:
        """Tell the process at once (this runs in the thread that moved the state)."""
        machine = self.machine
        if record.to_state == ShotState.ARMED:
            self.progress.table[0, host.FIRE_TIME_US] = np.nan
            with self._drops_lock:
                self._dropped_spans.clear()
                self._drops_unsent = {}
            assert machine.window is not None and record.shot_id is not None
            self._send(host.Arm(record.shot_id, machine.window))
        elif record.to_state == ShotState.TRIGGERED:
            with machine.lock:
                shot_id, window, fire_us = machine.shot_id, machine.window, machine.fire_time_us
            assert shot_id is not None and window is not None and fire_us is not None
            self.progress.table[0, host.FIRE_TIME_US] = fire_us  # before the message: see there
            self._shot = ShotOutcome(shot_id, self.shots_dir / f"{shot_id}.h5", window, fire_us)
            self._last_progress = time.monotonic()
            self._send(host.Fire(shot_id, self._shot.path, fire_us, self.clocks(),
                                 self.writer_factory))
        elif record.to_state == ShotState.IDLE and record.shot_id is not None:
            shot = self._shot
            if shot is not None and shot.shot_id == record.shot_id:
                self._count_drops(shot, final=True)
            self._send(host.Close(record.shot_id, record.reason, self.clocks()))

    def _on_drop(self, packet: Packet) -> None:
        with self._drops_lock:
            self._dropped_spans.append((packet.camera, packet.t_start, packet.t_end,
                                        len(packet.events)))

    # --- supervision ------------------------------------------------------------------------
    def _supervise(self) -> None:
        while not self._stop.is_set():
            if self.fault is None and not self.process.is_alive():
                self._died()
            try:
                if self._conn.poll(_POLL_S):
                    self._receive(self._conn.recv())
            except (EOFError, OSError):
                if self.fault is None:
                    self.process.join(1.0)
                    self._died()
                return  # nothing left to supervise
            shot = self._shot
            if shot is not None:
                self._count_drops(shot)
                if self.machine.state == ShotState.RECORDING:
                    self._maybe_end(shot)

    def _receive_all(self) -> None:
        with contextlib.suppress(EOFError, OSError):
            while self._conn.poll(0):
                self._receive(self._conn.recv())

    def _receive(self, message: Any) -> None:
        if isinstance(message, host.Opened):
            shot = self._shot
            if shot is not None and shot.shot_id == message.shot_id:
                for camera, n in message.dropped.items():  # already in the file
                    shot.dropped[camera] = shot.dropped.get(camera, 0) + n
            with contextlib.suppress(TransitionRefused):  # disarmed meanwhile: Close is sent
                self.machine.transition(ShotState.RECORDING, "recorder", "pre-trigger window written",
                                        expect={ShotState.TRIGGERED})
        elif isinstance(message, host.Failed):
            self._fault(message.reason)
        elif isinstance(message, host.Closed):
            shot = self._shot
            if shot is None or shot.shot_id != message.shot_id:
                return
            self._count_drops(shot)  # into the summary: the file is closed
            self._shot = None
            shot.events, shot.triggers = message.events, message.triggers
            shot.fault = shot.fault or message.fault
            if shot.fault is None and shot.ended_by != "daemon stopped":
                with self.machine.lock:  # the close follows the state the shot left in
                    if self.machine.state == ShotState.IDLE:
                        shot.ended_by = "disarmed"
            self.on_closed(shot)

    def _count_drops(self, shot: ShotOutcome, final: bool = False) -> None:
        """Events of the shot window lost on a full ring: into the summary at once, into
        the file every ``_DROP_SEND_S`` (few messages, so a busy process's pipe never fills)
        and before the close."""
        assert shot.fire_time_us is not None
        t0 = shot.fire_time_us - int(shot.window.pre_trigger_ms * 1000)
        t1 = shot.fire_time_us + int(shot.window.post_trigger_ms * 1000)
        with self._drops_lock:  # (the supervising thread, and a disarm's)
            spans, self._dropped_spans = self._dropped_spans, []
            for camera, start, end, n in spans:
                if end > t0 and start < t1:
                    shot.dropped[camera] = shot.dropped.get(camera, 0) + n
                    self._drops_unsent[camera] = self._drops_unsent.get(camera, 0) + n
            now = time.monotonic()
            if self._drops_unsent and (final or now - self._drops_sent_at >= _DROP_SEND_S):
                for camera, n in self._drops_unsent.items():
                    self._send(host.Dropped(camera, n))
                self._drops_unsent, self._drops_sent_at = {}, now

    def _maybe_end(self, shot: ShotOutcome) -> None:
        assert shot.fire_time_us is not None
        end_us = shot.fire_time_us + int(shot.window.post_trigger_ms * 1000)
        live = self.live_cameras()
        rings = self.sink.rings
        mark = tuple(int(rings[c].header[OFFERED_T_END]) for c in sorted(live)) + \
            tuple(int(r.header[TAKEN_EVENTS]) for r in rings.values())
        now = time.monotonic()
        if mark != self._progress_mark:  # data came, or the process took some: not stalled
            self._progress_mark, self._last_progress = mark, now
        # Done once every live camera has passed the window and the process took it all.
        if live and all(rings[c].empty() and rings[c].header[OFFERED_T_END] >= end_us
                        for c in live):
            self._finish(shot, "window complete")
        elif not live:
            self._finish(shot, "no camera left streaming")
        elif now - self._last_progress > _STALL_S:
            self._finish(shot, f"no data for {_STALL_S:.0f} s from {sorted(live)}")

    def _finish(self, shot: ShotOutcome, ended_by: str) -> None:
        shot.ended_by = ended_by
        with contextlib.suppress(TransitionRefused):
            self.machine.transition(ShotState.FINALIZING, "recorder", ended_by,
                                    expect={ShotState.RECORDING})
        self._count_drops(shot, final=True)
        self._send(host.Close(shot.shot_id, ended_by, self.clocks()))

    def _fault(self, reason: str) -> None:
        log.error("shot %s: %s", self.machine.shot_id, reason)
        self.machine.last_fault = reason
        if self._shot is not None:
            self._shot.ended_by, self._shot.fault = "fault", reason
        # Idle first: the shot's summary (written once the file is closed) then shows the
        # state the rig is really in, and so does anyone who waits for that summary.
        with contextlib.suppress(TransitionRefused):
            self.machine.transition(ShotState.IDLE, "recorder", f"fault: {reason}")

    def _died(self) -> None:
        self.fault = f"recorder process died (exit code {self.process.exitcode})"
        shot, self._shot = self._shot, None
        self._fault(self.fault)  # an armed or recording shot ends: nothing can write it
        if shot is not None:  # its file holds what was flushed before the death
            shot.ended_by, shot.fault = "fault", self.fault
            self.on_closed(shot)

    # --- monitor ----------------------------------------------------------------------------
    @property
    def flushes(self) -> int:
        return int(self.progress.table[0, host.FLUSHES])

    def status(self) -> RecorderStatus:
        now = time.monotonic()
        cameras = {}
        for camera, ring in self.sink.rings.items():
            row = self.progress.camera(camera)
            offered = int(ring.header[OFFERED_T_END])
            received = offered if offered != NO_TIME else None
            flushed = row["flushed_through_us"]
            at_risk = None
            shot = self._shot
            if shot is not None and received is not None:
                assert shot.fire_time_us is not None
                start = shot.fire_time_us - int(shot.window.pre_trigger_ms * 1000)
                end = shot.fire_time_us + int(shot.window.post_trigger_ms * 1000)
                # Of the window only; a flush of an earlier shot counts as none.
                at_risk = max(0.0, (min(received, end) - max(flushed or start, start)) / 1000)
            last_flush = row["last_flush_monotonic_s"]
            cameras[camera] = RecorderCamera(
                queued_events=ring.queued_events(), dropped_events=int(ring.header[DROPPED_EVENTS]),
                received_events=int(row["received_events"] or 0),
                written_events=int(row["written_events"] or 0),
                flushed_events=int(row["flushed_events"] or 0), flushed_through_us=flushed,
                received_through_us=received, at_risk_ms=at_risk,
                last_flush_age_s=None if last_flush is None else now - last_flush)
        pid = int(self.progress.table[0, host.PID]) or None
        return RecorderStatus(alive=self.process.is_alive(), pid=pid, fault=self.fault,
                              flushes=self.flushes, flush_interval_s=self.flush_interval_s,
                              ring_events=int(self.progress.table[0, host.RING_EVENTS]),
                              cameras=cameras)
