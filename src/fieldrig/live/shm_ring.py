"""One camera's packets in shared memory: a single-producer, single-consumer ring.

The daemon's camera thread (the producer) copies each packet it publishes into its
camera's ring; the recorder process (the consumer) reads the packets in place,
writes them to the shot file and then releases them. Neither side locks: each
counter in the header is written by one side only, and a packet's data and
descriptor are written before the producer advances ``HEAD``, so the consumer
never sees a packet half written. (That relies on stores becoming visible in
program order, as on x86-64; an 8-byte aligned store is atomic there.)

Layout of the segment: a header of int64 counters, a table of packet descriptors,
an area of events (``EVENT_DTYPE``) and one of trigger edges. Positions only grow
(absolute, modulo the area's size); a packet never wraps: when it does not fit
before the end of its area, the producer skips to the start and the gap counts as
used until the consumer releases past it. A full ring refuses the packet: the
producer counts it as dropped (events and packets, in the header), never waits.
"""

from __future__ import annotations

import contextlib
import logging
import os
from dataclasses import dataclass
from multiprocessing import shared_memory
from pathlib import Path

import numpy as np

from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE, Packet
from fieldrig.live.process import fault_in

# Header slots (int64). Producer-written: HEAD, EV_HEAD, TR_HEAD, PUT_EVENTS, DROPPED_*,
# OFFERED_T_END, HIGH_WATER. Consumer-written: TAIL, EV_TAIL, TR_TAIL, TAKEN_EVENTS.
HEAD, TAIL, EV_HEAD, EV_TAIL, TR_HEAD, TR_TAIL = range(6)
PUT_EVENTS, TAKEN_EVENTS, DROPPED_EVENTS, DROPPED_PACKETS, OFFERED_T_END, HIGH_WATER = range(6, 12)
_HEADER_SLOTS = 16
# Descriptor columns.
_EV_POS, _EV_N, _TR_POS, _TR_N, _T_START, _T_END = range(6)
_DESCRIPTOR_COLUMNS = 6
NO_TIME = -(1 << 62)

log = logging.getLogger(__name__)

SEGMENT_PREFIX = "fieldrig-"
"""Segments are named ``fieldrig-<what>-<pid of the daemon>-<n>``: a daemon killed with its
children (its resource tracker too) leaves them in /dev/shm, and the next one removes
them (:func:`remove_stale_segments`); tmpfs pages are memory."""
_SHM_DIR = Path("/dev/shm")

_RAW_EVENT = np.dtype((np.void, EVENT_DTYPE.itemsize))
_RAW_TRIGGER = np.dtype((np.void, TRIGGER_DTYPE.itemsize))


@dataclass(frozen=True)
class RingSpec:
    """What the other process needs to attach to a ring (picklable)."""

    name: str
    camera: str
    capacity_events: int
    capacity_packets: int
    capacity_triggers: int

    @property
    def nbytes(self) -> int:
        return (8 * (_HEADER_SLOTS + _DESCRIPTOR_COLUMNS * self.capacity_packets)
                + EVENT_DTYPE.itemsize * self.capacity_events
                + TRIGGER_DTYPE.itemsize * self.capacity_triggers)


class PacketRing:
    """One camera's ring over one shared-memory segment (see the module doc).

    :meth:`create` makes the segment (the daemon, which also unlinks it), :meth:`attach`
    maps an existing one (the recorder process). :meth:`put` is the producer's,
    :meth:`take` and :meth:`release` the consumer's.
    """

    def __init__(self, spec: RingSpec, memory: shared_memory.SharedMemory, owner: bool) -> None:
        self.spec = spec
        self.camera = spec.camera
        self._memory = memory
        self._owner = owner
        buffer = memory.buf
        offset = 0

        def area(dtype: np.dtype, count: int) -> np.ndarray:
            nonlocal offset
            array = np.frombuffer(buffer, dtype, count, offset)
            offset += dtype.itemsize * count
            return array

        self.header = area(np.dtype(np.int64), _HEADER_SLOTS)
        self._descriptors = area(np.dtype(np.int64), _DESCRIPTOR_COLUMNS * spec.capacity_packets
                                 ).reshape(spec.capacity_packets, _DESCRIPTOR_COLUMNS)
        self._events_raw = area(_RAW_EVENT, spec.capacity_events)
        self._events = self._events_raw.view(EVENT_DTYPE)
        self._triggers_raw = area(_RAW_TRIGGER, spec.capacity_triggers)
        self._triggers = self._triggers_raw.view(TRIGGER_DTYPE)
        self._taken = 0
        """(Consumer) packets handed out by :meth:`take`, released or not."""

    @classmethod
    def create(cls, camera: str, capacity_events: int, capacity_packets: int = 1 << 16,
               capacity_triggers: int = 1 << 16) -> PacketRing:
        if capacity_events <= 0 or capacity_packets <= 0 or capacity_triggers <= 0:
            raise ValueError(f"ring of camera {camera!r}: capacities must be positive")
        probe = RingSpec("", camera, capacity_events, capacity_packets, capacity_triggers)
        memory = create_segment("ring", probe.nbytes)
        spec = RingSpec(memory.name, camera, capacity_events, capacity_packets, capacity_triggers)
        ring = cls(spec, memory, owner=True)
        ring._touch(write=True)
        ring.header[:] = 0
        ring.header[OFFERED_T_END] = NO_TIME
        return ring

    @classmethod
    def attach(cls, spec: RingSpec) -> PacketRing:
        ring = cls(spec, shared_memory.SharedMemory(name=spec.name), owner=False)
        ring._touch(write=False)
        return ring

    def _touch(self, write: bool) -> None:
        """Fault every page of the segment in now (the creator allocates them, each process
        maps them): else the first pass of a shot through an unused ring pays a page fault
        per 4 KiB in the camera threads and the recorder, at 3 x 20 M events/s 0.3-0.4 s
        of sources behind schedule in the shot's first seconds."""
        fault_in(np.frombuffer(self._memory.buf, np.uint8), write)

    # --- producer -----------------------------------------------------------------------
    def offer(self, t_end: int) -> None:
        """Note that the daemon has this camera's data up to ``t_end`` (kept or not)."""
        if t_end > self.header[OFFERED_T_END]:
            self.header[OFFERED_T_END] = t_end

    @staticmethod
    def _place(head: int, tail: int, n: int, capacity: int) -> int | None:
        """Absolute position for ``n`` records after ``head`` without wrapping, or None."""
        offset = head % capacity
        position = head if offset + n <= capacity else head + capacity - offset
        return position if position + n - tail <= capacity else None

    def put(self, packet: Packet) -> bool:
        """Copy ``packet`` in and :meth:`offer` its end; False (and counted as dropped, not
        offered) when there is no room."""
        header = self.header
        spec = self.spec
        events, triggers = packet.events, packet.triggers
        n, m = len(events), len(triggers)
        head = int(header[HEAD])
        ev_pos = tr_pos = None
        if head - int(header[TAIL]) < spec.capacity_packets:
            ev_pos = self._place(int(header[EV_HEAD]), int(header[EV_TAIL]), n, spec.capacity_events)
            tr_pos = self._place(int(header[TR_HEAD]), int(header[TR_TAIL]), m,
                                 spec.capacity_triggers)
        if ev_pos is None or tr_pos is None:
            header[DROPPED_EVENTS] += n
            header[DROPPED_PACKETS] += 1
            return False  # the caller counts it against the shot, then offers its time
        start = ev_pos % spec.capacity_events
        # Opaque records: numpy copies them as one block, without the GIL.
        self._events_raw[start:start + n] = events.view(_RAW_EVENT) if events.flags.c_contiguous \
            else np.ascontiguousarray(events).view(_RAW_EVENT)
        if m:
            start_tr = tr_pos % spec.capacity_triggers
            self._triggers[start_tr:start_tr + m] = triggers
        self._descriptors[head % spec.capacity_packets] = (ev_pos, n, tr_pos, m, packet.t_start,
                                                           packet.t_end)
        header[EV_HEAD] = ev_pos + n
        header[TR_HEAD] = tr_pos + m
        header[PUT_EVENTS] += n
        queued = int(header[PUT_EVENTS] - header[TAKEN_EVENTS])
        if queued > header[HIGH_WATER]:
            header[HIGH_WATER] = queued
        header[HEAD] = head + 1  # the packet is complete before the consumer can see it
        # After HEAD: whoever sees this time offered and the ring empty knows the process
        # has taken everything up to it.
        self.offer(packet.t_end)
        return True

    # --- consumer -----------------------------------------------------------------------
    def pending(self) -> int:
        """Packets put and not yet taken."""
        return int(self.header[HEAD]) - self._taken

    def take(self, max_events: int) -> list[Packet]:
        """The oldest packets not yet taken, up to ``max_events`` (at least one packet if
        any), as views into the ring: valid until :meth:`release`. Packets adjacent in the
        ring come back merged into one (one append for the writer instead of many)."""
        head = int(self.header[HEAD])
        out: list[Packet] = []
        taken_events = 0
        spec = self.spec
        run: list[int] | None = None  # ev_pos, n, t_start, t_end, first/last descriptor rows
        triggers: list[np.ndarray] = []
        while self._taken < head:
            row = self._descriptors[self._taken % spec.capacity_packets]
            ev_pos, n, tr_pos, m, t_start, t_end = (int(v) for v in row)
            if (out or run is not None) and taken_events + n > max_events:
                break  # (the first packet is always taken, however large)
            # A run is one slice of the area: it ends where the next packet is not right
            # behind it, or where the area ends (the next one starts over at offset 0).
            if run is not None and (ev_pos != run[0] + run[1] or ev_pos % spec.capacity_events == 0):
                out.append(self._packet(run, triggers))
                run, triggers = None, []
            if run is None:
                run = [ev_pos, 0, t_start, t_end]
            run[1] += n
            run[3] = t_end
            if m:
                start = tr_pos % spec.capacity_triggers
                triggers.append(self._triggers[start:start + m].copy())
            taken_events += n
            self._taken += 1
        if run is not None:
            out.append(self._packet(run, triggers))
        return out

    def _packet(self, run: list[int], triggers: list[np.ndarray]) -> Packet:
        ev_pos, n, t_start, t_end = run
        start = ev_pos % self.spec.capacity_events
        if not triggers:
            trig = np.zeros(0, TRIGGER_DTYPE)
        else:
            trig = triggers[0] if len(triggers) == 1 else np.concatenate(triggers)
        return Packet(self.camera, self._events[start:start + n], trig, t_start, t_end)

    def release(self) -> None:
        """Give back every packet taken so far (their views must no longer be used)."""
        taken = self._taken
        released = int(self.header[TAIL])
        if taken == released:
            return
        row = self._descriptors[(taken - 1) % self.spec.capacity_packets]
        events = 0
        for k in range(released, taken):
            events += int(self._descriptors[k % self.spec.capacity_packets, _EV_N])
        self.header[EV_TAIL] = int(row[_EV_POS] + row[_EV_N])
        self.header[TR_TAIL] = int(row[_TR_POS] + row[_TR_N])
        self.header[TAKEN_EVENTS] += events
        self.header[TAIL] = taken

    # --- either side ----------------------------------------------------------------------
    def queued_events(self) -> int:
        return int(self.header[PUT_EVENTS] - self.header[TAKEN_EVENTS])

    def empty(self) -> bool:
        """Everything put has been taken and released."""
        return int(self.header[HEAD]) == int(self.header[TAIL])

    def close(self) -> None:
        """Unmap (and, for the creating side, remove) the segment."""
        self.header = self._descriptors = None  # type: ignore[assignment]
        self._events_raw = self._events = self._triggers_raw = self._triggers = None  # type: ignore[assignment]
        close_segment(self._memory, self._owner)


def create_segment(what: str, nbytes: int) -> shared_memory.SharedMemory:
    """A new segment named after this process (see :data:`SEGMENT_PREFIX`)."""
    for n in range(1 << 16):
        name = f"{SEGMENT_PREFIX}{what}-{os.getpid()}-{n}"
        try:
            return shared_memory.SharedMemory(name=name, create=True, size=nbytes)
        except FileExistsError:
            continue
    raise FileExistsError(f"no free shared-memory name {SEGMENT_PREFIX}{what}-{os.getpid()}-*")


def shm_room_bytes() -> int | None:
    """Bytes free in /dev/shm (None where there is none to ask): segments are sparse, and
    a write past the room left there is a SIGBUS, not an error."""
    try:
        stats = os.statvfs(_SHM_DIR)
    except OSError:
        return None
    return stats.f_bavail * stats.f_frsize


def remove_stale_segments() -> list[str]:
    """Remove the segments of daemons no longer running; their names."""
    removed: list[str] = []
    if not _SHM_DIR.is_dir():
        return removed
    for path in _SHM_DIR.glob(f"{SEGMENT_PREFIX}*"):
        parts = path.name.split("-")
        if len(parts) != 4 or not parts[2].isdigit() or _alive(int(parts[2])):
            continue
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
            removed.append(path.name)
    if removed:
        log.warning("removed shared memory left by a daemon that died: %s", ", ".join(removed))
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def close_segment(memory: shared_memory.SharedMemory, owner: bool) -> None:
    """Unmap a segment whose arrays are dropped; the side that made it also removes it."""
    with contextlib.suppress(BufferError):  # a view still alive: the mapping goes with the process
        memory.close()
    if owner:
        with contextlib.suppress(FileNotFoundError):
            memory.unlink()
