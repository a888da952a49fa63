"""The recorder: the bus consumer that turns a shot into a file.

It owns the pre-trigger ring and the shot writer. Armed, it fills the ring; when
the fire time is known it writes the ring's part from ``fire - pre_trigger`` and
then every packet up to ``fire + post_trigger``; it flushes on a timer so that at
most ``flush_interval_s`` of data is at risk (the file is SWMR: readable while
written and after a crash). It never drops silently: its queue is large, and
every event lost on it is logged, counted per camera in the file and in the
summary.
"""

from __future__ import annotations

import contextlib
import logging
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from fieldrig.clock import ClockModel
from fieldrig.errors import FieldrigError
from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE, Packet
from fieldrig.live.bus import BusClosed, Subscription
from fieldrig.live.ring import PreTriggerRing
from fieldrig.live.shot import ShotMachine, ShotState, ShotWindow, TransitionRefused
from fieldrig.station import Station

log = logging.getLogger(__name__)

_POLL_S = 0.05
_STALL_S = 5.0
"""Finish a shot whose cameras all stopped advancing for this long (wall time)."""
_BATCH_EVENTS = 8_000_000
"""At most this many events (128 MB) per batch written."""


class ShotFileWriter(Protocol):
    """What the recorder needs of fieldrig.recording.ShotWriter."""

    def append(self, camera: str, events: np.ndarray, triggers: np.ndarray) -> None: ...
    def flush(self) -> None: ...
    def set_fire_time(self, t_us: int) -> None: ...
    def set_clock(self, camera: str, clock: ClockModel) -> None: ...
    def count_dropped(self, camera: str, n: int) -> None: ...
    def close(self) -> None: ...


WriterFactory = Callable[[Path, Station, str, ShotWindow], ShotFileWriter]


def shot_writer(path: Path, station: Station, shot_id: str, window: ShotWindow) -> ShotFileWriter:
    """The daemon's writer: fieldrig.recording's SWMR ShotWriter."""
    from fieldrig.recording import ShotWriter

    return ShotWriter(path, station, shot_id, label=window.label)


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
    arrays field by field, 3x slower (10 vs 3 ns/event, the recorder's largest cost)."""
    if len(parts) == 1:
        return parts[0]
    dtype = parts[0].dtype
    record = np.dtype((np.void, dtype.itemsize))
    return np.concatenate([part.view(record) for part in parts]).view(dtype)


class Recorder:
    """Consumes the recorder subscription in its own thread."""

    def __init__(self, subscription: Subscription, machine: ShotMachine, station: Station,
                 shots_dir: Path, writer_factory: WriterFactory,
                 clocks: Callable[[], dict[str, ClockModel]],
                 live_cameras: Callable[[], set[str]],
                 on_closed: Callable[[ShotOutcome], None],
                 flush_interval_s: float = 1.0, ring_margin_ms: float = 200.0) -> None:
        self.subscription = subscription
        self.machine = machine
        self.station = station
        self.shots_dir = shots_dir
        self.writer_factory = writer_factory
        self.clocks = clocks
        self.live_cameras = live_cameras
        self.on_closed = on_closed
        self.flush_interval_s = flush_interval_s
        self.ring_margin_us = int(ring_margin_ms * 1000)
        self.ring: PreTriggerRing | None = None
        self._writer: ShotFileWriter | None = None
        self._outcome: ShotOutcome | None = None
        self._last_flush = 0.0
        self._last_progress = 0.0
        self._camera_t: dict[str, int] = {}
        self._dropped_spans: list[tuple[str, int, int, int]] = []
        self._drops_lock = threading.Lock()
        subscription.on_drop = self._on_drop
        self.flushes = 0
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._stop = threading.Event()
        self._warm_up()

    def start(self) -> None:
        self._thread.start()

    def faults(self) -> list[str]:
        """Why the recorder cannot record now (empty when it can): part of LiveRig.faults."""
        if self._thread.ident is not None and not self._thread.is_alive() \
                and not self._stop.is_set():
            return ["recorder stopped: its thread is not running"]
        return []

    def _warm_up(self) -> None:
        """Write a throwaway shot, once: the first append of a process took 200 ms more than
        the next (the writer's kernels loaded from cache, the compression threads started),
        and the first shot's first append comes at its fire, with the burst. Done before
        the cameras start: with them streaming, its GIL time would put them behind."""
        try:
            with tempfile.TemporaryDirectory(prefix="fieldrig-warm-up-") as folder:
                writer = self.writer_factory(Path(folder) / "warm-up.h5", self.station,
                                             "warm-up", ShotWindow(label="warm-up"))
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

    def _on_drop(self, packet: Packet) -> None:
        # Only drops while a shot is armed or recording can cost the file anything.
        if self.machine.state in (ShotState.ARMED, ShotState.TRIGGERED, ShotState.RECORDING):
            with self._drops_lock:
                self._dropped_spans.append((packet.camera, packet.t_start, packet.t_end,
                                            len(packet.events)))

    def _dropped_in_window(self, t0: int, t1: int) -> dict[str, int]:
        """Events lost on this queue from packets overlapping ``[t0, t1)``, per camera."""
        with self._drops_lock:
            spans, self._dropped_spans = self._dropped_spans, []
        out: dict[str, int] = {}
        for camera, start, end, n in spans:
            if end > t0 and start < t1:
                out[camera] = out.get(camera, 0) + n
        return out

    def stop(self) -> None:
        self._stop.set()
        self.subscription.close()
        self._thread.join(5.0)
        if self._writer is not None:
            self._close("daemon stopped")

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                first = self.subscription.get(_POLL_S)
            except BusClosed:
                return
            # What is queued goes in one batch (large appends write several times faster), up
            # to a bound: a full queue in one batch would double its memory.
            batch = ([first] if first else []) + self.subscription.drain(_BATCH_EVENTS)
            try:
                self._step([d.packet for d in batch])
            except (OSError, FieldrigError) as error:  # disk full, file gone: end the shot visibly
                self._fault(f"writing {self._outcome.path if self._outcome else 'shot file'}: {error}")
            except Exception as error:
                log.exception("recorder failed")
                self._fault(f"recorder: {type(error).__name__}: {error}")

    def _step(self, packets: list[Packet]) -> None:
        machine = self.machine
        with machine.lock:
            state, window, fire_us = machine.state, machine.window, machine.fire_time_us
        if state == ShotState.IDLE or state == ShotState.FINALIZING:
            if self._writer is not None:
                self._close("disarmed" if state == ShotState.IDLE else "finalizing")
            self.ring = None
            return
        assert window is not None
        if state == ShotState.ARMED:
            if self.ring is None:
                self.ring = PreTriggerRing(int(window.pre_trigger_ms * 1000) + self.ring_margin_us)
            for packet in packets:
                self.ring.push(packet)
            return
        assert fire_us is not None
        if state == ShotState.TRIGGERED:
            self._open(window, fire_us)
            try:
                machine.transition(ShotState.RECORDING, "recorder", "pre-trigger window written",
                                   expect={ShotState.TRIGGERED})
            except TransitionRefused:  # disarmed meanwhile; the next step closes the file
                return
        self._write(packets)
        self._maybe_flush()
        self._maybe_end(window, fire_us)

    def _open(self, window: ShotWindow, fire_us: int) -> None:
        shot_id = self.machine.shot_id
        assert shot_id is not None
        path = self.shots_dir / f"{shot_id}.h5"
        self._outcome = ShotOutcome(shot_id, path, window, fire_us)
        self._writer = self.writer_factory(path, self.station, shot_id, window)
        self._writer.set_fire_time(fire_us)
        for camera, clock in self.clocks().items():
            self._writer.set_clock(camera, clock)
        self._camera_t = {}
        self._last_progress = time.monotonic()
        self._last_flush = time.monotonic()
        t0 = fire_us - int(window.pre_trigger_ms * 1000)
        ring, self.ring = self.ring, None
        if ring is None:
            return
        oldest = ring.oldest_us()
        for camera, packets in ring.since(t0).items():
            if oldest.get(camera, t0) > t0:
                log.warning("camera %r: pre-trigger ring starts %d us after the window",
                            camera, oldest[camera] - t0)
            self._write(packets)

    def _write(self, packets: list[Packet]) -> None:
        """Clip the packets to the shot window and append them, one append per camera."""
        outcome, writer = self._outcome, self._writer
        assert outcome is not None and writer is not None
        window = outcome.window
        assert outcome.fire_time_us is not None
        t0 = outcome.fire_time_us - int(window.pre_trigger_ms * 1000)
        t1 = outcome.fire_time_us + int(window.post_trigger_ms * 1000)
        by_camera: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {}
        advanced = False
        for packet in packets:
            events, triggers = _clip(packet, t0, t1)
            parts = by_camera.setdefault(packet.camera, ([], []))
            parts[0].append(events)
            parts[1].append(triggers)
            if packet.t_end > self._camera_t.get(packet.camera, -(1 << 62)):
                self._camera_t[packet.camera] = packet.t_end
                advanced = True
        for camera, (event_parts, trigger_parts) in by_camera.items():
            events = _concatenate_events(event_parts)
            triggers = np.concatenate(trigger_parts) if len(trigger_parts) > 1 else trigger_parts[0]
            if len(events) or len(triggers):
                writer.append(camera, events, triggers)
            outcome.events[camera] = outcome.events.get(camera, 0) + len(events)
            outcome.triggers[camera] = outcome.triggers.get(camera, 0) + len(triggers)
        if advanced:  # after the write: a long write of a backlog is not a stalled camera
            self._last_progress = time.monotonic()

    def _maybe_flush(self) -> None:
        now = time.monotonic()
        if self._writer is not None and now - self._last_flush >= self.flush_interval_s:
            self._writer.flush()
            self.flushes += 1
            self._last_flush = now

    def _maybe_end(self, window: ShotWindow, fire_us: int) -> None:
        end_us = fire_us + int(window.post_trigger_ms * 1000)
        live = self.live_cameras()
        if live and all(self._camera_t.get(c, -(1 << 62)) >= end_us for c in live):
            self._finish("window complete")
        elif not live:
            self._finish("no camera left streaming")
        elif time.monotonic() - self._last_progress > _STALL_S:
            self._finish(f"no data for {_STALL_S:.0f} s from {sorted(live)}")

    def _finish(self, ended_by: str) -> None:
        with contextlib.suppress(TransitionRefused):
            self.machine.transition(ShotState.FINALIZING, "recorder", ended_by,
                                    expect={ShotState.RECORDING})
        self._close(ended_by)

    def _close(self, ended_by: str, fault: str | None = None) -> None:
        writer, outcome = self._writer, self._outcome
        self._writer, self._outcome = None, None
        if writer is None or outcome is None:
            return
        assert outcome.fire_time_us is not None
        outcome.dropped = self._dropped_in_window(
            outcome.fire_time_us - int(outcome.window.pre_trigger_ms * 1000),
            outcome.fire_time_us + int(outcome.window.post_trigger_ms * 1000))
        outcome.ended_by, outcome.fault = ended_by, fault
        try:
            for camera, n in outcome.dropped.items():
                writer.count_dropped(camera, n)
            writer.close()
        except (OSError, FieldrigError) as error:
            outcome.fault = outcome.fault or f"closing {outcome.path}: {error}"
            log.error("shot %s: closing %s failed: %s (data up to the last flush is kept)",
                      outcome.shot_id, outcome.path, error)
        self.on_closed(outcome)

    def _fault(self, reason: str) -> None:
        log.error("shot %s: %s", self.machine.shot_id, reason)
        self.machine.last_fault = reason
        # Idle first: the shot's summary (written once the file is closed) then shows the
        # state the rig is really in, and so does anyone who waits for that summary.
        with contextlib.suppress(TransitionRefused):
            self.machine.transition(ShotState.IDLE, "recorder", f"fault: {reason}")
        self._close("fault", reason)
