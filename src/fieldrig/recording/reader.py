"""ShotReader: a shot file, whole or still being written, read through its time index."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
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

_CAMERA_DATASETS = ("events", "triggers", "index", "state")


class ShotReader:
    """Read a shot file. Opens SWMR-readable, so it works on a file being written
    (call :meth:`refresh` to see new data) and on one whose writer was killed."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file = self._open()
        try:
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
            # opened plainly fails fast on damaged metadata instead of retrying.
            return h5py.File(self.path, "r", swmr=superblock.open_for_write)
        except OSError as error:
            raise RecordingError(f"{self.path}: cannot open: {io_reason(error)}") from None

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
        return bool(self._file[STATE_DATASET][0]["complete"])

    @property
    def fire_time_us(self) -> int | None:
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
        return h5py.Dataset(h5py.h5d.open(self._group(camera).id, b"events", access))

    def clock(self, camera: str) -> ClockModel:
        """The camera's local -> master clock model as of the last flush."""
        return ClockModel.model_validate_json(self._group(camera)["state"][0]["clock"])

    def counters(self, camera: str) -> dict[str, int]:
        """Events received by the recorder, written to the file, dropped upstream."""
        state = self._group(camera)["state"][0]
        return {name: int(state[name]) for name in ("received", "written", "dropped")}

    # -- data ------------------------------------------------------------------------------
    def event_count(self, camera: str) -> int:
        return int(self._group(camera)["events"].shape[0])

    def triggers(self, camera: str) -> np.ndarray:
        return self._group(camera)["triggers"][()]

    def index(self, camera: str) -> np.ndarray:
        """The time index: rows of (bin start t in us, offset of first event at or after t)."""
        return self._group(camera)["index"][()]

    def window_offsets(self, camera: str, t0_us: int | None, t1_us: int | None
                       ) -> tuple[int, int]:
        """Offsets bracketing the events with ``t0_us <= t < t1_us``, from the index alone
        (at most one index step wider on each side, plus any part not yet indexed)."""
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
        chunks the time index points to."""
        start, stop = self.window_offsets(camera, t0_us, t1_us)
        block = self._events_dataset(camera)[start:stop]
        lo = 0 if t0_us is None else int(np.searchsorted(block["t"], t0_us, "left"))
        hi = len(block) if t1_us is None else int(np.searchsorted(block["t"], t1_us, "left"))
        return block[lo:max(lo, hi)]

    def iter_events(self, camera: str, chunk_events: int = 1 << 20) -> Iterator[np.ndarray]:
        """All events of ``camera`` in order, ``chunk_events`` at a time (for replay)."""
        if chunk_events <= 0:
            raise RecordingError(f"chunk_events must be positive, got {chunk_events}")
        dataset = self._events_dataset(camera)
        for start in range(0, dataset.shape[0], chunk_events):
            yield dataset[start:start + chunk_events]

    def info(self) -> dict[str, Any]:
        """A summary: shot, station, and per camera counts, span, rate, clock, counters."""
        cameras = {}
        for name in self.cameras:
            dataset = self._group(name)["events"]
            n = int(dataset.shape[0])
            first = int(dataset[0]["t"]) if n else None
            last = int(dataset[n - 1]["t"]) if n else None
            span = (last - first) if n else 0
            cameras[name] = {
                "events": n,
                "triggers": int(self._group(name)["triggers"].shape[0]),
                "t_first_us": first,
                "t_last_us": last,
                "span_us": span,
                "rate_mev_s": (n / span) if span > 0 else None,
                "clock": self.clock(name).model_dump(mode="json"),
                "counters": self.counters(name),
            }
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
            "cameras": cameras,
        }

