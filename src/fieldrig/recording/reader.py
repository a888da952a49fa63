"""ShotReader: a shot file, whole or still being written, read through its time index."""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
import hdf5plugin  # noqa: F401  (registers the filters the events datasets use)
import numpy as np

from fieldrig.clock import ClockModel
from fieldrig.recording.layout import (
    CAMERAS_GROUP,
    FORMAT_NAME,
    FORMAT_VERSION,
    NO_FIRE_TIME,
    STATE_DATASET,
    TRUTH_GROUP,
    RecordingError,
    io_reason,
)
from fieldrig.recording.superblock import check_intact
from fieldrig.recording.tree import read_tree
from fieldrig.station import Station, StationError, parse_station

log = logging.getLogger(__name__)

_CAMERA_DATASETS = ("events", "triggers", "index", "state")
HDF5_ERRORS = (OSError, KeyError, RuntimeError, ValueError)
"""What h5py raises on damaged bytes: a chunk whose checksum or decompression fails
(OSError), an object header with a bad checksum (KeyError on opening it), ..."""
SWMR_READ_ATTEMPTS = 24
"""Reads of a metadata block an SWMR reader tries before it reports a bad checksum.
HDF5's default, 100, backs off exponentially between tries (from 1 ns, doubling): on a
damaged block a reader waited past 60 s. 24 tries end within 20 ms (measured), and
still wait out a block the writer is rewriting while it is read."""


def _hdf5_library() -> ctypes.CDLL | None:
    """The HDF5 library h5py loaded (found in this process's memory map, Linux)."""
    try:
        with open("/proc/self/maps") as maps:
            for line in maps:
                path = line.rsplit(" ", 1)[-1].strip()
                name = os.path.basename(path)
                if name.startswith("libhdf5") and "_hl" not in name and ".so" in name:
                    return ctypes.CDLL(path)
    except OSError:
        pass
    return None


def _swmr_access() -> h5py.h5p.PropFAID:
    """File access for an SWMR reader, with :data:`SWMR_READ_ATTEMPTS` (h5py does not
    expose ``H5Pset_metadata_read_attempts``; it is called in h5py's own library)."""
    access = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    access.set_file_locking(False, True)
    library = _hdf5_library()
    if library is None:
        log.warning("HDF5 library not found: SWMR reads of a damaged file may retry for minutes")
        return access
    set_attempts = library.H5Pset_metadata_read_attempts
    set_attempts.argtypes = [ctypes.c_int64, ctypes.c_uint]
    set_attempts.restype = ctypes.c_int
    if set_attempts(access.id, SWMR_READ_ATTEMPTS) < 0:
        log.warning("H5Pset_metadata_read_attempts failed: SWMR reads keep HDF5's default")
    return access


@dataclass
class ChunkCheck:
    """What :meth:`ShotReader.check_chunks` found."""

    damage: list[str]
    """Chunks that cannot be read (checksum, decompression), one line each."""
    disorder: list[str]
    """Times that go back, index rows that do not match the events."""
    first_t: int | None
    """The time of the camera's first event, if chunk 0 was read."""
    last_t: int | None
    """The time of the last event read."""


def _chunk_reason(error: Exception) -> str:
    text = io_reason(error)
    if "filter returned failure" in text:  # HDF5 does not say which filter
        return "its checksum or decompression failed"
    return text


class ShotReader:
    """Read a shot file: closed, being written (opened SWMR-readable; call :meth:`refresh`
    to see new data) or left by a writer that was killed. A truncated or damaged file
    is a RecordingError in one line naming the file, and the camera and master-time
    range for a damaged chunk; never a hang, never other data."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file = self._open()
        try:
            with self._damage_named("metadata"):
                self._check_layout()
                self._station = self._parse_station()
        except BaseException:
            self._file.close()
            raise
        self._truth: dict[str, Any] | None = None
        self._truth_read = False

    def _open(self) -> h5py.File:
        # Checked before HDF5 opens it: an SWMR reader of a truncated file retries its
        # metadata reads for minutes, a plain one fails at once.
        superblock = check_intact(self.path)
        try:
            # SWMR only where a writer has the file open (or was killed): a closed file
            # opened plainly fails at once on damaged metadata.
            # No file lock, as an SWMR reader takes none: the writer's own lock tells
            # recovery to keep off, and other readers of the file in this process (which
            # open it without a lock) must open it with the same locking, or HDF5 refuses.
            if not superblock.open_for_write:
                return h5py.File(self.path, "r", locking=False)
            flags = h5py.h5f.ACC_RDONLY | h5py.h5f.ACC_SWMR_READ
            return h5py.File(h5py.h5f.open(os.fsencode(self.path), flags, fapl=_swmr_access()))
        except (OSError, KeyError, RuntimeError) as error:
            raise RecordingError(f"{self.path}: cannot open: {io_reason(error)}") from None

    @contextlib.contextmanager
    def _damage_named(self, what: str) -> Iterator[None]:
        """HDF5's errors on damaged bytes as one line naming the file and ``what``."""
        try:
            yield
        except HDF5_ERRORS as error:
            raise RecordingError(f"{self.path}: {what} cannot be read (the file is damaged): "
                                 f"{io_reason(error)}") from None

    def _check_layout(self) -> None:
        attrs = self._file.attrs
        if attrs.get("format") != FORMAT_NAME:
            found = attrs.get("format")
            raise RecordingError(
                f"{self.path}: not a fieldrig shot: root attribute 'format' is "
                f"{'missing' if found is None else repr(found)}, expected {FORMAT_NAME!r}")
        version = int(attrs.get("format_version", 0))
        if version > FORMAT_VERSION:
            raise RecordingError(f"{self.path}: shot format version {version} is newer than "
                                 f"this fieldrig reads ({FORMAT_VERSION}); upgrade fieldrig")
        for name in ("shot_id", "station"):
            if name not in attrs:
                raise RecordingError(f"{self.path}: root attribute {name!r} is missing")
        for name in (STATE_DATASET, CAMERAS_GROUP):
            if name not in self._file:
                raise RecordingError(f"{self.path}: {name!r} is missing")
        for camera, group in self._file[CAMERAS_GROUP].items():
            for name in _CAMERA_DATASETS:
                if name not in group:
                    raise RecordingError(f"{self.path}: camera {camera!r}: dataset {name!r} "
                                         f"is missing")

    def _parse_station(self) -> Station:
        try:
            data = json.loads(self._file.attrs["station"])
        except json.JSONDecodeError as error:
            raise RecordingError(f"{self.path}: root attribute 'station' is not JSON: "
                                 f"{error}") from None
        try:
            return parse_station(data, f"{self.path}: attribute 'station'")
        except StationError as error:
            raise RecordingError(str(error)) from None

    # -- context manager -------------------------------------------------------------------
    def __enter__(self) -> ShotReader:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    def refresh(self) -> None:
        """See what an SWMR writer flushed since the file was opened or last refreshed."""
        if not self._file.swmr_mode:
            return
        with self._damage_named("metadata"):
            self._file[STATE_DATASET].refresh()
            for group in self._file[CAMERAS_GROUP].values():
                for name in _CAMERA_DATASETS:
                    group[name].refresh()

    # -- metadata --------------------------------------------------------------------------
    @property
    def station(self) -> Station:
        return self._station

    @property
    def shot_id(self) -> str:
        return str(self._file.attrs["shot_id"])

    @property
    def label(self) -> str:
        return str(self._file.attrs.get("label", ""))

    @property
    def cameras(self) -> list[str]:
        return list(self._file[CAMERAS_GROUP])

    @property
    def complete(self) -> bool:
        """True once the writer closed the file; False while writing or after a crash."""
        with self._damage_named("the shot's state"):
            return bool(self._file[STATE_DATASET][0]["complete"])

    def extra_group(self, name: str) -> h5py.Group | None:
        """A group beside the cameras that another module owns (the stored pre-shot
        sync check, ``fieldrig.sync.stored``), read through this reader's open file."""
        with self._damage_named(f"group {name!r}"):
            found = self._file.get(name)
        return found if isinstance(found, h5py.Group) else None

    @property
    def flushed_unix(self) -> float:
        """Wall time of the writer's last flush (s since 1970; 0 before any)."""
        return float(self._file[STATE_DATASET][0]["flushed_unix"])

    @property
    def checksums(self) -> bool:
        """Every chunk of events, trigger edges and index carries a Fletcher32 checksum
        (files written before checksums were added have none)."""
        return all(group[name].fletcher32 for group in self._file[CAMERAS_GROUP].values()
                   for name in ("events", "triggers", "index"))

    @property
    def fire_time_us(self) -> int | None:
        with self._damage_named("the shot's state"):
            t = int(self._file[STATE_DATASET][0]["fire_time_us"])
        return None if t == NO_FIRE_TIME else t

    @property
    def truth(self) -> dict[str, Any] | None:
        if not self._truth_read:
            group = self._file.get(TRUTH_GROUP)
            self._truth = None if group is None else read_tree(group)
            self._truth_read = True
        return self._truth

    def _group(self, camera: str) -> h5py.Group:
        group = self._file[CAMERAS_GROUP].get(camera)
        if group is None:
            raise RecordingError(f"{self.path}: no camera {camera!r} in this shot; it has "
                                 f"{', '.join(self.cameras)}")
        return group

    def _events_dataset(self, camera: str) -> h5py.Dataset:
        """The camera's events, opened without HDF5's chunk cache: reads here take whole
        chunks once each, and through the cache every chunk would be decompressed into
        it and copied out again (a quarter of a whole read's time)."""
        access = h5py.h5p.create(h5py.h5p.DATASET_ACCESS)
        access.set_chunk_cache(0, 0, 1.0)
        with self._damage_named(f"camera {camera!r}: events"):
            return h5py.Dataset(h5py.h5d.open(self._group(camera).id, b"events", access))

    def clock(self, camera: str) -> ClockModel:
        """The camera's local -> master clock model as of the last flush."""
        with self._damage_named(f"camera {camera!r}: state"):
            return ClockModel.model_validate_json(self._group(camera)["state"][0]["clock"])

    def counters(self, camera: str) -> dict[str, int]:
        """Events received by the recorder, written to the file, dropped upstream."""
        with self._damage_named(f"camera {camera!r}: state"):
            state = self._group(camera)["state"][0]
        return {name: int(state[name]) for name in ("received", "written", "dropped")}

    # -- data ------------------------------------------------------------------------------
    def event_count(self, camera: str) -> int:
        with self._damage_named(f"camera {camera!r}: events"):
            return int(self._group(camera)["events"].shape[0])

    def triggers(self, camera: str) -> np.ndarray:
        with self._damage_named(f"camera {camera!r}: trigger edges"):
            return self._group(camera)["triggers"][()]

    def index(self, camera: str) -> np.ndarray:
        """The time index: rows of (bin start t in us, offset of first event at or after t)."""
        with self._damage_named(f"camera {camera!r}: time index"):
            return self._group(camera)["index"][()]

    def window_offsets(self, camera: str, t0_us: int | None, t1_us: int | None
                       ) -> tuple[int, int]:
        """Offsets bracketing the events with ``t0_us <= t < t1_us``, from the index alone
        (at most one index step wider on each side, plus any part not yet indexed)."""
        with self._damage_named(f"camera {camera!r}: time index"):
            return self._window_offsets(camera, t0_us, t1_us)

    def _window_offsets(self, camera: str, t0_us: int | None, t1_us: int | None
                        ) -> tuple[int, int]:
        group = self._group(camera)
        n = int(group["events"].shape[0])
        index = group["index"]
        rows = int(index.shape[0])
        if rows == 0:
            return 0, n
        step = int(index.attrs["step_us"])
        origin = int(index[0]["t"])

        def offset_of_row(k: int) -> int:
            return min(int(index[k]["offset"]), n)

        start, stop = 0, n
        if t0_us is not None:
            k = (int(t0_us) - origin) // step
            if k >= rows:
                start = offset_of_row(rows - 1)
            elif k > 0:
                start = offset_of_row(k)
        if t1_us is not None:
            k = -((origin - int(t1_us)) // step)  # first bin starting at or after t1
            if k <= 0:
                stop = 0
            elif k < rows:
                stop = offset_of_row(k)
        return start, max(start, stop)

    def events(self, camera: str, t0_us: int | None = None, t1_us: int | None = None
               ) -> np.ndarray:
        """Events with ``t0_us <= t < t1_us`` (either bound optional), reading only the
        chunks the time index points to. A damaged chunk among them is a RecordingError
        naming the camera and the chunk's time range, never other data."""
        start, stop = self.window_offsets(camera, t0_us, t1_us)
        block = self._read_events(camera, self._events_dataset(camera), start, stop)
        lo = 0 if t0_us is None else int(np.searchsorted(block["t"], t0_us, "left"))
        hi = len(block) if t1_us is None else int(np.searchsorted(block["t"], t1_us, "left"))
        return block[lo:max(lo, hi)]

    def iter_events(self, camera: str, chunk_events: int = 1 << 20) -> Iterator[np.ndarray]:
        """All events of ``camera`` in order, ``chunk_events`` at a time (for replay)."""
        if chunk_events <= 0:
            raise RecordingError(f"chunk_events must be positive, got {chunk_events}")
        dataset = self._events_dataset(camera)
        for start in range(0, dataset.shape[0], chunk_events):
            yield self._read_events(camera, dataset, start, start + chunk_events)

    # -- damage ----------------------------------------------------------------------------
    def _read_events(self, camera: str, dataset: h5py.Dataset, start: int, stop: int
                     ) -> np.ndarray:
        try:
            return dataset[start:stop]
        except HDF5_ERRORS as error:
            raise RecordingError(self._first_damage(camera, dataset, start, stop, error)) from None

    def _first_damage(self, camera: str, dataset: h5py.Dataset, start: int, stop: int,
                      error: Exception) -> str:
        """The first chunk of ``[start, stop)`` that cannot be read, as one line."""
        chunk, n = dataset.chunks[0], dataset.shape[0]
        for first in range(start // chunk * chunk, min(stop, n), chunk):
            end = min(first + chunk, n)
            try:
                dataset[first:end]
            except HDF5_ERRORS as chunk_error:
                return self._chunk_damage(camera, dataset, first, end, chunk_error)
        return (f"{self.path}: camera {camera!r}: events {start:,}-{stop - 1:,} cannot be "
                f"read: {io_reason(error)}")

    def _chunk_damage(self, camera: str, dataset: h5py.Dataset, first: int, end: int,
                      error: Exception) -> str:
        return (f"{self.path}: camera {camera!r}: events {first:,}-{end - 1:,} are damaged "
                f"({_chunk_reason(error)}), {self._time_range(camera, dataset, first, end)}")

    def _time_range(self, camera: str, dataset: h5py.Dataset, first: int, end: int) -> str:
        """Master times the events ``[first, end)`` lie within: from the index, else from
        the events next to them."""
        lo = hi = None
        with contextlib.suppress(*HDF5_ERRORS):
            index = self._group(camera)["index"][()]
            # Events at or after a row's offset have t >= the row's t, those before it t <.
            k = int(np.searchsorted(index["offset"], first, "right")) - 1
            lo = int(index["t"][k]) if k >= 0 else None
            j = int(np.searchsorted(index["offset"], end, "left"))
            hi = int(index["t"][j]) if j < len(index) else None
        if lo is None and first > 0:
            with contextlib.suppress(*HDF5_ERRORS):
                lo = int(dataset[first - 1]["t"])
        if hi is None and end < dataset.shape[0]:
            with contextlib.suppress(*HDF5_ERRORS):
                hi = int(dataset[end]["t"]) + 1
        since = "the start" if lo is None else f"{lo:,}"
        until = "the end" if hi is None else f"{hi:,}"
        return f"master time {since} to {until} us"

    def verify(self, progress: Callable[[int], None] | None = None) -> list[str]:
        """Read every chunk of every camera, which checks its checksum and decompression,
        then the time order and the index against the data. One line per problem found
        (empty: the file is intact); ``progress`` gets the events read."""
        problems = []
        for camera in self.cameras:
            with self._damage_named(f"camera {camera!r}"):
                problems += self._verify_camera(camera, progress)
        return problems

    def _verify_camera(self, camera: str, progress: Callable[[int], None] | None) -> list[str]:
        where = f"{self.path}: camera {camera!r}"
        group = self._group(camera)
        problems = []
        index = None
        for name, what in (("triggers", "trigger edges"), ("index", "time index")):
            try:
                data = group[name][()]
            except HDF5_ERRORS as error:
                problems.append(f"{where}: {what} damaged ({_chunk_reason(error)})")
                continue
            if np.any(np.diff(data["t"]) < 0):
                problems.append(f"{where}: {what} goes back in time")
            elif name == "index":
                index = data
        n = self.event_count(camera)
        check = self.check_chunks(camera, range(self.chunk_count(camera)), index, progress)
        problems += check.damage + check.disorder
        if index is not None and len(index):
            past = int(np.count_nonzero(index["offset"] > n))
            if past and self.complete:
                problems.append(f"{where}: {past} index rows point past the {n:,} events")
            at_end = index["offset"] == n
            if check.last_t is not None and np.any(index["t"][at_end] <= check.last_t):
                problems.append(f"{where}: index rows at the end do not follow the last event")
        return problems

    def chunk_count(self, camera: str) -> int:
        dataset = self._events_dataset(camera)
        return -(-dataset.shape[0] // dataset.chunks[0])

    def check_chunks(self, camera: str, chunks: Iterable[int], index: np.ndarray | None,
                     progress: Callable[[int], None] | None = None) -> ChunkCheck:
        """Read the events chunks numbered ``chunks`` (ascending): which cannot be read,
        whether times go back, whether the ``index`` rows over them match their times."""
        where = f"{self.path}: camera {camera!r}"
        dataset = self._events_dataset(camera)
        n, size = dataset.shape[0], dataset.chunks[0]
        offsets = index["offset"] if index is not None else np.zeros(0, np.int64)
        check = ChunkCheck([], [], None, None)
        previous_end = None
        for k in chunks:
            first, end = k * size, min((k + 1) * size, n)
            follows = previous_end == first and check.last_t is not None
            try:
                t = dataset[first:end]["t"]
            except HDF5_ERRORS as error:
                check.damage.append(self._chunk_damage(camera, dataset, first, end, error))
                previous_end = None
                continue
            back = np.flatnonzero(np.diff(t) < 0)
            if back.size or (follows and t[0] < check.last_t):
                at = first + (int(back[0]) + 1 if back.size else 0)
                check.disorder.append(f"{where}: event {at:,} goes back in time")
            if index is not None:
                rows = slice(*np.searchsorted(offsets, [first, end]))
                local = offsets[rows] - first
                # Row k: the events from its offset on have t >= t_k, those before t < t_k.
                before = np.where(local > 0, t[np.maximum(local - 1, 0)],
                                  check.last_t if follows else np.iinfo(np.int64).min)
                bad = (t[local] < index["t"][rows]) | (before >= index["t"][rows])
                if bad.any():
                    row = rows.start + int(np.flatnonzero(bad)[0])
                    check.disorder.append(
                        f"{where}: index row {row} (t {int(index['t'][row]):,} us) does not "
                        f"match the events at offset {int(offsets[row]):,}")
            if k == 0:
                check.first_t = int(t[0])
            check.last_t, previous_end = int(t[-1]), end
            if progress is not None:
                progress(end - first)
        return check

    def _camera_info(self, name: str) -> dict[str, Any]:
        dataset = self._events_dataset(name)
        n = int(dataset.shape[0])
        first = int(self._read_events(name, dataset, 0, 1)["t"][0]) if n else None
        last = int(self._read_events(name, dataset, n - 1, n)["t"][0]) if n else None
        span = (last - first) if n else 0
        return {
            "events": n,
            "triggers": int(self._group(name)["triggers"].shape[0]),
            "t_first_us": first,
            "t_last_us": last,
            "span_us": span,
            "rate_mev_s": (n / span) if span > 0 else None,
            "clock": self.clock(name).model_dump(mode="json"),
            "counters": self.counters(name),
        }

    def info(self) -> dict[str, Any]:
        """A summary: shot, station, and per camera counts, span, rate, clock, counters."""
        cameras = {}
        for name in self.cameras:
            with self._damage_named(f"camera {name!r}"):
                cameras[name] = self._camera_info(name)
        attrs = self._file.attrs
        return {
            "path": str(self.path),
            "format": f"{FORMAT_NAME} {int(attrs['format_version'])}",
            "shot_id": self.shot_id,
            "label": self.label,
            "station": self.station.name,
            "created_utc": str(attrs.get("created_utc", "")),
            "software": str(attrs.get("software", "")),
            "compression": str(attrs.get("compression", "")),
            "complete": self.complete,
            "fire_time_us": self.fire_time_us,
            "truth": TRUTH_GROUP in self._file,
            "file_bytes": os.path.getsize(self.path),
            "checksums": self.checksums,
            "cameras": cameras,
        }

