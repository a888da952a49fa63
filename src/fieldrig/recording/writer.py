"""ShotWriter: one SWMR HDF5 file per shot, written in whole chunks.

The file is in SWMR mode from the moment it exists, so a reader with plain h5py
(``swmr=True``) sees every flush and a killed writer leaves a file holding
everything flushed before the kill. An SWMR writer cannot create objects or add
attributes, so every group and dataset is made up front; values that change during
the shot (fire time, clock models, counters) live in small ``state`` datasets
rewritten on each flush, and are mirrored into attributes at close. Every chunk
carries a Fletcher32 checksum (docs/adr/0009), and while it writes the writer holds a
shared ``flock`` on the file, which tells ``recover`` to keep off.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import json
import logging
import threading
import time
from collections import deque
from concurrent.futures import Future, wait
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import h5py
import numpy as np

from fieldrig import __version__
from fieldrig.clock import ClockModel
from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE, as_events
from fieldrig.recording import _bshuf, _kernels
from fieldrig.recording.layout import (
    CAMERA_STATE_DTYPE,
    CAMERAS_GROUP,
    CHECKSUMS,
    CLOCK_JSON_BYTES,
    DEFAULT_CHUNK_EVENTS,
    DEFAULT_COMPRESSION,
    DEFAULT_INDEX_STEP_US,
    DIRECT_COMPRESSION,
    FORMAT_NAME,
    FORMAT_VERSION,
    INDEX_CHUNK,
    INDEX_DTYPE,
    MAX_CHUNKS_IN_FLIGHT,
    NO_FIRE_TIME,
    SHOT_STATE_DTYPE,
    STATE_DATASET,
    TRIGGER_CHUNK,
    TRUTH_GROUP,
    WRITE_BATCH_CHUNKS,
    RecordingError,
    filter_options,
    io_reason,
)
from fieldrig.recording.tree import write_tree
from fieldrig.recording.writeback import KEEP_CACHED_BYTES, WriteBehind
from fieldrig.station import Station

log = logging.getLogger(__name__)


def _clock_json(camera: str, clock: ClockModel) -> bytes:
    text = clock.model_dump_json().encode()
    if len(text) > CLOCK_JSON_BYTES:
        raise RecordingError(f"camera {camera!r}: clock model JSON is {len(text)} bytes, "
                             f"more than the {CLOCK_JSON_BYTES} the file reserves")
    return text


def _hold_shared_lock(path: Path) -> IO[bytes]:
    """A shared ``flock`` on the file for as long as it is written: HDF5 drops its own lock
    in SWMR mode, and this one tells ``recover`` (which asks for an exclusive lock) that
    the writer is alive; readers take shared locks too, so none is refused."""
    hold = path.open("rb")
    fcntl.flock(hold, fcntl.LOCK_SH | fcntl.LOCK_NB)
    return hold


def _write_rows(dataset: h5py.Dataset, block: np.ndarray, start: int) -> None:
    """Write ``block`` at row ``start``, growing the dataset; on failure shrink it back,
    so a failed write leaves no rows of fill values behind."""
    old = dataset.shape[0]
    end = start + len(block)
    if end > old:
        dataset.resize((end,))
    try:
        dataset.write_direct(block, dest_sel=np.s_[start:end])
    except BaseException:
        with contextlib.suppress(OSError, RuntimeError):  # the write's error is the one to report
            dataset.resize((old,))
        raise


def _write_chunk(dataset: h5py.Dataset, data: memoryview, start: int, end: int) -> None:
    """Store one compressed chunk at row ``start`` holding rows up to ``end``, growing the
    dataset; on failure shrink it back, as :func:`_write_rows` does."""
    old = dataset.shape[0]
    if end != old:
        dataset.resize((end,))
    try:
        dataset.id.write_direct_chunk((start,), data)
    except BaseException:
        with contextlib.suppress(OSError, RuntimeError):
            dataset.resize((old,))
        raise


def _raw(events: np.ndarray) -> np.ndarray:
    """The same memory as opaque records: numpy copies these 30x faster than structs."""
    return events.view(np.dtype((np.void, EVENT_DTYPE.itemsize)))


class _CameraStream:
    """One camera's datasets, order check, index and counters; subclasses store the events."""

    def __init__(self, group: h5py.Group, chunk_events: int, index_step_us: int,
                 filters: dict[str, Any]) -> None:
        self.name = group.name.rsplit("/", 1)[-1]
        self.events = group.create_dataset(
            "events", shape=(0,), maxshape=(None,), chunks=(chunk_events,), dtype=EVENT_DTYPE,
            **filters)
        self.triggers = group.create_dataset(
            "triggers", shape=(0,), maxshape=(None,), chunks=(TRIGGER_CHUNK,), dtype=TRIGGER_DTYPE,
            **CHECKSUMS)
        self.index = group.create_dataset(
            "index", shape=(0,), maxshape=(None,), chunks=(INDEX_CHUNK,), dtype=INDEX_DTYPE,
            **CHECKSUMS)
        self.index.attrs["step_us"] = index_step_us
        self.state = group.create_dataset("state", shape=(1,), dtype=CAMERA_STATE_DTYPE)
        self.chunk = chunk_events
        self.step = index_step_us
        self.appended = 0
        """Events accepted so far: the offset the next event will have."""
        self.last_t = np.iinfo(np.int64).min
        self.last_trigger_t = np.iinfo(np.int64).min
        self.next_bin: int | None = None
        """Start of the next index row to emit; None until the first event."""
        self.pending_index: list[np.ndarray] = []
        self.index_rows = 0
        self.pending_triggers: list[np.ndarray] = []
        self.trigger_rows = 0
        self.received = 0
        self.dropped = 0
        self.clock = ClockModel()

    # -- appends ---------------------------------------------------------------------
    def check_order(self, events: np.ndarray, triggers: np.ndarray | None) -> np.ndarray | None:
        """Raise unless the append continues in time order; the index rows it adds."""
        t = events["t"]
        block = None
        if len(t):
            # Rows for every bin start up to the newest time: no later event can precede
            # them, because appends are in time order.
            first_bin = int(t[0]) // self.step * self.step if self.next_bin is None else self.next_bin
            rows = max(0, (int(t[-1]) - first_bin) // self.step + 1)
            offsets = np.empty(rows, np.int64)
            bad = _kernels.check_and_index(t, self.last_t, self.appended, first_bin, self.step,
                                           offsets)
            if bad >= 0:
                before = int(t[bad - 1]) if bad else int(self.last_t)
                raise RecordingError(
                    f"camera {self.name!r}: events out of time order: event {bad} of this "
                    f"append has t={int(t[bad])} us after t={before} us")
            block = np.empty(rows, INDEX_DTYPE)
            block["t"] = first_bin + self.step * np.arange(rows, dtype=np.int64)
            block["offset"] = offsets
        if triggers is not None and len(triggers):
            bad = _kernels.first_out_of_order(triggers["t"], self.last_trigger_t)
            if bad >= 0:
                before = int(triggers["t"][bad - 1]) if bad else int(self.last_trigger_t)
                raise RecordingError(
                    f"camera {self.name!r}: trigger edges out of time order: edge {bad} has "
                    f"t={int(triggers['t'][bad])} us after t={before} us")
        return block

    def append(self, events: np.ndarray, triggers: np.ndarray | None,
               index: np.ndarray | None) -> None:
        """Take an append that :meth:`check_order` passed, with the index rows it gave."""
        self.received += len(events)
        if triggers is not None and len(triggers):
            self.pending_triggers.append(np.array(triggers, TRIGGER_DTYPE))
            self.last_trigger_t = int(triggers["t"][-1])
        if not len(events):
            return
        if index is not None and len(index):
            self.pending_index.append(index)
            self.next_bin = int(index["t"][-1]) + self.step
        self.last_t = int(events["t"][-1])
        self.appended += len(events)
        self.store(events)

    def store(self, events: np.ndarray) -> None:
        """Take the events (already ordered and indexed) towards the dataset."""
        raise NotImplementedError

    def flush_events(self) -> None:
        """Write every event taken so far, the partial last chunk included."""
        raise NotImplementedError

    # -- writes ----------------------------------------------------------------------
    def write_index(self) -> None:
        """The index rows taken since the last flush; only a flush calls this. A write of a
        few rows rewrites the index's last chunk (read, checksum, write: about 0.4 ms);
        after every chunk of events that would cost 3 ns per event when appends are small."""
        if not self.pending_index:
            return
        block = np.concatenate(self.pending_index)
        _write_rows(self.index, block, self.index_rows)
        self.index_rows += len(block)
        self.pending_index.clear()

    def flush(self) -> None:
        """The events, then pending index rows, trigger edges and the state."""
        self.flush_events()
        self.write_index()
        if self.pending_triggers:
            block = np.concatenate(self.pending_triggers)
            _write_rows(self.triggers, block, self.trigger_rows)
            self.trigger_rows += len(block)
            self.pending_triggers.clear()
        self.write_state()

    def write_state(self) -> None:
        state = np.zeros(1, CAMERA_STATE_DTYPE)
        state["received"] = self.received
        state["written"] = self.events.shape[0]
        state["dropped"] = self.dropped
        state["clock"] = _clock_json(self.name, self.clock)
        self.state.write_direct(state)


class _FilterStream(_CameraStream):
    """HDF5 runs the dataset's filter: appends are buffered into batches of whole chunks."""

    def __init__(self, group: h5py.Group, chunk_events: int, index_step_us: int,
                 filters: dict[str, Any]) -> None:
        super().__init__(group, chunk_events, index_step_us, filters)
        self.batch = chunk_events * WRITE_BATCH_CHUNKS
        self.buffer = np.empty(self.batch, EVENT_DTYPE)
        self.buffer_raw = _raw(self.buffer)
        self.buffered = 0
        self.stored = 0
        """Events in whole batches already in the dataset; the buffer continues from here."""

    def store(self, events: np.ndarray) -> None:
        taken = 0
        if self.buffered:
            taken = min(self.batch - self.buffered, len(events))
            self.buffer_raw[self.buffered:self.buffered + taken] = _raw(events[:taken])
            self.buffered += taken
            if self.buffered == self.batch:
                self.write_events(self.buffer)
                self.buffered = 0
        whole = (len(events) - taken) // self.batch * self.batch
        if whole:
            # Large appends go straight from the caller's array, whole batches at a time.
            self.write_events(np.ascontiguousarray(events[taken:taken + whole]))
            taken += whole
        rest = len(events) - taken
        if rest:
            self.buffer_raw[:rest] = _raw(events[taken:])
            self.buffered = rest

    def write_events(self, block: np.ndarray) -> None:
        """Whole batches after ``stored``."""
        _write_rows(self.events, block, self.stored)
        self.stored += len(block)

    def flush_events(self) -> None:
        """The buffer's whole chunks for good, its partial last chunk kept in the buffer
        and rewritten once it fills."""
        whole = self.buffered // self.chunk * self.chunk
        if whole:
            self.write_events(self.buffer[:whole])
            rest = self.buffered - whole
            self.buffer_raw[:rest] = self.buffer_raw[whole:self.buffered]
            self.buffered = rest
        if self.buffered:
            _write_rows(self.events, self.buffer[:self.buffered], self.stored)


class _Slot:
    """One chunk's events and room for it compressed."""

    def __init__(self, chunk_events: int) -> None:
        self.events = np.empty(chunk_events, EVENT_DTYPE)
        self.raw = _raw(self.events)
        self.out = _bshuf.out_buffer(chunk_events, EVENT_DTYPE.itemsize)


class _DirectStream(_CameraStream):
    """Bitshuffle + LZ4 done by the writer (docs/adr/0005): each chunk, once full, is
    compressed on the shared pool while appends go on, then stored in order with
    ``write_direct_chunk``; the file is the same as with :class:`_FilterStream`. Whole
    chunks of an append that start at a chunk boundary are compressed from the
    caller's memory, and the append waits for them: the caller has it back on return.

    A flush stores the partial last chunk through HDF5's filter, and that chunk is
    stored through it again once full: a failed write that rewrites a stored chunk
    in place must go through HDF5's own path, which shrinks back cleanly (a failed
    direct rewrite was seen to leave the grown extent on disk, over fill values).
    """

    def __init__(self, group: h5py.Group, chunk_events: int, index_step_us: int,
                 filters: dict[str, Any]) -> None:
        super().__init__(group, chunk_events, index_step_us, filters)
        self.checksum = bool(filters.get("fletcher32"))
        """Append the Fletcher32 checksum as the dataset's pipeline does after bitshuffle."""
        self.slot = _Slot(chunk_events)
        self.filled = 0
        self.partial_stored = False
        """The slot's first events are in the file already (written by a flush)."""
        self.free: list[_Slot] = []
        self.in_flight: deque[tuple[_Slot, Future[memoryview]]] = deque()
        self.stored = 0
        """Events in whole chunks already in the dataset; the slot continues from here."""

    def store(self, events: np.ndarray) -> None:
        raw, taken = _raw(events), 0
        borrowed = False  # a chunk in flight is compressed from ``events``: wait before returning
        contiguous = events.flags.c_contiguous
        try:
            while taken < len(raw):
                if self.filled == 0 and contiguous and len(raw) - taken >= self.chunk:
                    # A whole chunk of the caller's: compressed where it lies, not copied
                    # first (the copy was a tenth of the recorder's CPU when behind).
                    self._submit(self._next_slot(), events[taken:taken + self.chunk])
                    borrowed = True
                    taken += self.chunk
                else:
                    taken = self._copy_in(raw, taken)
                self.write_done(MAX_CHUNKS_IN_FLIGHT)
            if borrowed:
                self.write_done(0)
        except BaseException:
            if borrowed:  # no compression thread may read the caller's memory once it has it back
                wait([job for _, job in self.in_flight])
            raise

    def _copy_in(self, raw: np.ndarray, taken: int) -> int:
        """Copy events of ``raw`` from ``taken`` into the slot, up to its end; a full slot
        goes to be compressed. Returns how far ``raw`` is taken."""
        n = min(self.chunk - self.filled, len(raw) - taken)
        self.slot.raw[self.filled:self.filled + n] = raw[taken:taken + n]
        self.filled += n
        taken += n
        if self.filled < self.chunk:
            return taken
        if self.partial_stored:  # nothing is in flight: the flush wrote it all
            _write_rows(self.events, self.slot.events, self.stored)
            self.stored += self.chunk
            self.partial_stored = False
        else:
            self._submit(self.slot, self.slot.events)
            self.slot = self._next_slot()
        self.filled = 0
        return taken

    def _next_slot(self) -> _Slot:
        return self.free.pop() if self.free else _Slot(self.chunk)

    def _submit(self, slot: _Slot, chunk: np.ndarray) -> None:
        """Compress ``chunk`` (contiguous, whole) into ``slot``'s output on the pool."""
        job = _bshuf.pool().submit(_bshuf.compress_chunk, chunk, slot.out, self.checksum)
        self.in_flight.append((slot, job))

    def write_done(self, keep: int) -> None:
        """Store compressed chunks in order: every one done, and waiting for the oldest
        while more than ``keep`` are in flight (bounds memory when compression lags)."""
        while self.in_flight and (len(self.in_flight) > keep or self.in_flight[0][1].done()):
            slot, job = self.in_flight.popleft()
            _write_chunk(self.events, job.result(), self.stored, self.stored + self.chunk)
            self.stored += self.chunk
            self.free.append(slot)

    def flush_events(self) -> None:
        """Every chunk in flight, then the partial last chunk (see the class doc)."""
        self.write_done(0)
        if self.filled:
            _write_rows(self.events, self.slot.events[:self.filled], self.stored)
            self.partial_stored = True


class ShotWriter:
    """Writes one shot: every camera of ``station``, on the master timeline.

    Use as a context manager, or call :meth:`close`. Thread-safe: the daemon may call
    :meth:`flush` from a timer while another thread appends.

    ``compression`` is a name from :data:`fieldrig.recording.layout.COMPRESSIONS`;
    readers need ``import hdf5plugin`` for any filter but ``none`` and ``gzip-4``.
    Each :meth:`flush` leaves the newest ``keep_cached_bytes`` of the file in the page
    cache and lets go of the rest once it is on disk (:mod:`fieldrig.recording.writeback`).
    """

    def __init__(self, path: str | Path, station: Station, shot_id: str, label: str = "",
                 truth: dict[str, Any] | None = None, compression: str = DEFAULT_COMPRESSION,
                 chunk_events: int = DEFAULT_CHUNK_EVENTS,
                 index_step_us: int = DEFAULT_INDEX_STEP_US,
                 clocks: dict[str, ClockModel] | None = None,
                 keep_cached_bytes: int = KEEP_CACHED_BYTES) -> None:
        if chunk_events <= 0 or index_step_us <= 0:
            raise RecordingError(f"{path}: chunk_events and index_step_us must be positive")
        self.path = Path(path)
        self.station = station
        self._lock = threading.Lock()
        self._fire_time_us: int | None = None
        self._failed: str | None = None
        self._closed = False
        filters = filter_options(compression)
        try:
            # No chunk cache: whole chunks go straight to the filter (about 10 % faster).
            self._file = h5py.File(self.path, "w", libver="latest", rdcc_nbytes=0)
        except OSError as error:
            raise RecordingError(f"{self.path}: cannot create shot file: {io_reason(error)}") from None
        try:
            self._create_layout(shot_id, label, truth, compression, chunk_events, index_step_us,
                                filters)
            for name, clock in (clocks or {}).items():
                self._stream(name).clock = clock
            self._file.swmr_mode = True
            self._flush_locked()
            self._hold = _hold_shared_lock(self.path)
            self._write_behind = WriteBehind(self._file.id.get_vfd_handle(), keep_cached_bytes)
        except BaseException:
            self._file.close()
            raise

    def _create_layout(self, shot_id: str, label: str, truth: dict[str, Any] | None,
                       compression: str, chunk_events: int, index_step_us: int,
                       filters: dict[str, Any]) -> None:
        root = self._file
        root.attrs.update({
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "shot_id": shot_id,
            "label": label,
            "station": json.dumps(self.station.to_toml_dict()),
            "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "software": f"fieldrig {__version__}",
            "compression": compression,
            "complete": False,
        })
        self._state = root.create_dataset(STATE_DATASET, shape=(1,), dtype=SHOT_STATE_DTYPE)
        cameras = root.create_group(CAMERAS_GROUP)
        self._streams: dict[str, _CameraStream] = {}
        direct = compression == DIRECT_COMPRESSION and _bshuf.AVAILABLE
        stream_class = _DirectStream if direct else _FilterStream
        for camera in self.station.camera:
            group = cameras.create_group(camera.name)
            group.attrs["camera"] = json.dumps(camera.model_dump(mode="json", exclude_none=True))
            group.attrs["clock"] = ClockModel().model_dump_json()
            self._streams[camera.name] = stream_class(group, chunk_events, index_step_us, filters)
        if truth is not None:
            write_tree(root.create_group(TRUTH_GROUP), truth)

    # -- context manager -------------------------------------------------------------------
    def __enter__(self) -> ShotWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()

    # -- public API --------------------------------------------------------------------
    def _stream(self, camera: str) -> _CameraStream:
        try:
            return self._streams[camera]
        except KeyError:
            raise RecordingError(f"{self.path}: unknown camera {camera!r}; the station has "
                                 f"{', '.join(self._streams)}") from None

    def _usable(self) -> None:
        if self._closed:
            raise RecordingError(f"{self.path}: shot file is already closed")
        if self._failed:
            raise RecordingError(f"{self.path}: writer stopped after an earlier failure: "
                                 f"{self._failed}")

    def _fail(self, error: Exception, camera: str | None, doing: str) -> RecordingError:
        where = f"camera {camera!r}: " if camera else ""
        self._failed = f"{where}{doing} failed: {io_reason(error)}"
        log.error("%s: %s", self.path, self._failed)
        return RecordingError(f"{self.path}: {self._failed}; data flushed before this point "
                              f"stays readable")

    def append(self, camera: str, events: np.ndarray, triggers: np.ndarray | None = None) -> None:
        """Add events (sorted, master timeline) and trigger edges of one camera.

        Times must not go back within or across appends: a RecordingError names the
        camera and the two times, and nothing of that append is stored.
        """
        with self._lock:
            self._usable()
            stream = self._stream(camera)
            events = as_events(np.asarray(events))
            if triggers is not None and triggers.dtype != TRIGGER_DTYPE:
                raise RecordingError(f"camera {camera!r}: trigger edges have dtype "
                                     f"{triggers.dtype}, expected {TRIGGER_DTYPE}")
            index = stream.check_order(events, triggers)
            try:
                stream.append(events, triggers, index)
            except (OSError, RuntimeError) as error:
                raise self._fail(error, camera, "writing events") from error

    def set_clock(self, camera: str, clock: ClockModel) -> None:
        """The camera's local -> master clock model (stored on the next flush)."""
        with self._lock:
            self._usable()
            _clock_json(camera, clock)
            self._stream(camera).clock = clock

    def set_fire_time(self, t_us: int) -> None:
        """The fire pulse on the master timeline, in microseconds."""
        with self._lock:
            self._usable()
            self._fire_time_us = int(t_us)

    def count_dropped(self, camera: str, n: int) -> None:
        """Record ``n`` more events of ``camera`` lost before they reached the recorder."""
        with self._lock:
            self._usable()
            self._stream(camera).dropped += int(n)

    def flush(self) -> None:
        """Make everything appended so far durable and visible to SWMR readers; the
        write-behind thread then starts it to disk and lets go of the older part of the
        file from the page cache (:mod:`fieldrig.recording.writeback`)."""
        with self._lock:
            self._usable()
            self._flush_locked()
            try:
                self._write_behind.advance()
            except OSError as error:
                raise self._fail(error, None, "writing to disk") from error

    def _flush_locked(self, complete: bool = False) -> None:
        camera = None
        try:
            for stream in self._streams.values():
                camera = stream.name
                stream.flush()
            camera = None
            self._write_shot_state(complete)
        except (OSError, RuntimeError) as error:
            raise self._fail(error, camera, "flush") from error

    def _write_shot_state(self, complete: bool) -> None:
        state = np.zeros(1, SHOT_STATE_DTYPE)
        state["fire_time_us"] = NO_FIRE_TIME if self._fire_time_us is None else self._fire_time_us
        state["complete"] = complete
        state["flushed_unix"] = time.time()
        self._state.write_direct(state)
        self._file.flush()

    def close(self) -> None:
        """Flush, close, then mirror the final values into attributes (see module doc)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                if not self._failed:
                    self._flush_locked()  # everything; the state still says incomplete
                # Complete only once the write-behind thread has done what it was handed
                # without an error from the disk.
                behind = self._write_behind.close()
                if behind is not None and not self._failed:
                    raise self._fail(behind, None, "writing to disk")
                if not self._failed:
                    try:
                        self._write_shot_state(complete=True)
                    except (OSError, RuntimeError) as error:
                        raise self._fail(error, None, "flush") from error
            finally:
                self._write_behind.close()  # (again after a failed flush) it uses the descriptor
                try:
                    self._file.close()
                except (OSError, RuntimeError) as error:
                    raise RecordingError(f"{self.path}: closing the shot file failed: "
                                         f"{io_reason(error)}") from error
                finally:
                    self._hold.close()  # before the reopen below, which locks the file
            if not self._failed:
                self._write_final_attributes()

    def _write_final_attributes(self) -> None:
        try:
            with h5py.File(self.path, "r+") as f:
                if self._fire_time_us is not None:
                    f.attrs["fire_time_us"] = self._fire_time_us
                for name, stream in self._streams.items():
                    f[CAMERAS_GROUP][name].attrs["clock"] = stream.clock.model_dump_json()
                f.attrs["complete"] = True
        except OSError as error:
            # The state datasets already hold these values; readers use those.
            raise RecordingError(f"{self.path}: shot data is complete, but writing the final "
                                 f"attributes failed: {io_reason(error)}") from error
