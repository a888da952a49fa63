"""Prophesee .raw files to shot files and back, chunk by chunk (never a whole file).

``raw_to_shot`` writes a one-camera shot from an EVT3/EVT2 recording; ``shot_to_raw``
writes one camera of a shot as EVT3 with times relative to an epoch that the header
keeps (``% fieldrig_epoch_us``), since an EVT3 clock cannot say how many 24-bit wraps
came before its first word (reference/PEERS.md).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fieldrig.events import TRIGGER_DTYPE, empty_events
from fieldrig.formats import Evt3Encoder, iter_raw, read_header
from fieldrig.recording import _kernels
from fieldrig.recording.layout import DEFAULT_COMPRESSION, RecordingError
from fieldrig.recording.reader import ShotReader
from fieldrig.recording.writer import ShotWriter
from fieldrig.station import Station, parse_station

EPOCH_KEY = "fieldrig_epoch_us"
"""Header key of an exported file: add it to every time to get the shot's master time."""
DEFAULT_REORDER_US = 100
"""Real sensors emit times that step back a little (11 us in the Gen4.1 sample): convert
sorts events within this window; a larger step back is an error."""

Progress = Callable[[int], None]
"""Called with the number of input bytes (convert) or events (export) just processed."""


def minimal_station(width: int, height: int, camera: str = "camera") -> Station:
    """A one-camera station for a recording without one: identity pose, focal length
    equal to the width, principal point at the centre, the charge 10 m straight ahead.
    Enough to hold the geometry; the calibration is a placeholder, not a measurement."""
    entry = {"name": camera, "role": "master", "driver": "replay", "width": width,
             "height": height, "focal_px": float(width), "principal_px": [width / 2, height / 2],
             "position_m": [0.0, 0.0, 0.0], "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}
    # Validated as a station file is, so a bad camera name is an error naming the key.
    return parse_station({"name": f"minimal-{camera}", "blast": {"center_m": [0.0, 0.0, 10.0]},
                          "camera": [entry]}, f"minimal station for camera {camera!r}")


def one_camera_station(station: Station, camera: str | None) -> Station:
    """``station`` cut down to ``camera`` (its only camera when None), made the master."""
    names = [c.name for c in station.camera]
    if camera is None:
        if len(names) != 1:
            raise RecordingError(f"station {station.name!r} has cameras {', '.join(names)}: "
                                 f"name the one this recording comes from with --camera")
        camera = names[0]
    if camera not in names:
        raise RecordingError(f"station {station.name!r} has no camera {camera!r}; it has "
                             f"{', '.join(names)}")
    entry = station.cameras[camera].model_copy(update={"role": "master"})
    return station.model_copy(update={"camera": [entry]})


@dataclass(frozen=True)
class ConvertResult:
    station: Station
    camera: str
    events: int
    triggers: int
    station_is_minimal: bool


def raw_to_shot(raw_path: str | Path, shot_path: str | Path, station: Station | None = None,
                camera: str | None = None, shot_id: str | None = None, label: str = "",
                compression: str = DEFAULT_COMPRESSION, chunk_bytes: int = 1 << 24,
                reorder_us: int = DEFAULT_REORDER_US,
                progress: Progress | None = None) -> ConvertResult:
    """Decode ``raw_path`` chunk by chunk into a one-camera shot at ``shot_path``.

    Without a station, :func:`minimal_station` is built from the header's geometry.
    The raw clock becomes the shot's master timeline (identity clock model).
    """
    raw_path = Path(raw_path)
    header = read_header(raw_path)
    minimal = station is None
    if station is None:
        if header.width is None or header.height is None:
            raise RecordingError(f"{raw_path}: the header gives no sensor geometry; pass a "
                                 f"station file with this camera")
        station = minimal_station(header.width, header.height, camera or "camera")
    else:
        station = one_camera_station(station, camera)
    entry = station.camera[0]
    if header.width is not None and (header.width, header.height) != (entry.width, entry.height):
        raise RecordingError(f"{raw_path}: the header says {header.width}x{header.height}, "
                             f"camera {entry.name!r} of the station is "
                             f"{entry.width}x{entry.height}")
    chunks = iter_raw(raw_path, chunk_bytes, geometry=(entry.width, entry.height))
    remaining = os.path.getsize(raw_path) - header.data_offset
    n_events = n_triggers = 0
    held = empty_events()
    with ShotWriter(shot_path, station, shot_id or raw_path.stem, label=label,
                    compression=compression) as writer:
        for events, triggers in chunks:
            block = np.concatenate([held, events]) if len(held) else events
            if len(block) and _kernels.first_out_of_order(block["t"], block["t"][0]) >= 0:
                block = block[np.argsort(block["t"], kind="stable")]
            # Hold back the newest events: a later chunk may still step back into them.
            cut = int(np.searchsorted(block["t"], block["t"][-1] - reorder_us)) if len(block) else 0
            triggers = np.sort(triggers, order="t", kind="stable")
            writer.append(entry.name, block[:cut], triggers)
            held = block[cut:]
            n_events += cut
            n_triggers += len(triggers)
            if progress:
                progress(min(chunk_bytes, remaining))
            remaining -= chunk_bytes
        writer.append(entry.name, held)
        n_events += len(held)
    return ConvertResult(station, entry.name, n_events, n_triggers, minimal)


def _epoch(reader: ShotReader, camera: str) -> int:
    """The first time of the camera (events or triggers), down to a whole millisecond."""
    firsts = []
    if reader.event_count(camera):
        firsts.append(int(next(reader.iter_events(camera, 1))["t"][0]))
    triggers = reader.triggers(camera)
    if len(triggers):
        firsts.append(int(triggers["t"].min()))
    return min(firsts) // 1000 * 1000 if firsts else 0


def shot_to_raw(shot_path: str | Path, camera: str, raw_path: str | Path,
                chunk_events: int = 1 << 20, progress: Progress | None = None) -> int:
    """Write ``camera`` of a shot as an EVT3 file; returns the epoch (us) kept in its header."""
    with ShotReader(shot_path) as reader:
        entry = reader.station.cameras.get(camera)
        if entry is None:
            raise RecordingError(f"{shot_path}: no camera {camera!r} in this shot; it has "
                                 f"{', '.join(reader.cameras)}")
        epoch = _epoch(reader, camera)
        triggers = reader.triggers(camera).copy()
        triggers["t"] -= epoch
        encoder = Evt3Encoder(entry.width, entry.height)
        header = encoder.header({EPOCH_KEY: str(epoch), "fieldrig_shot": reader.shot_id,
                                 "camera": camera})
        tmp = Path(f"{raw_path}.partial")
        try:
            with open(tmp, "wb") as out:
                out.write(header)
                events_done = 0
                for events in reader.iter_events(camera, chunk_events):
                    events["t"] -= epoch
                    events_done += len(events)
                    # Each trigger edge goes with the events chunk it falls before the end of.
                    take = (len(triggers) if events_done == reader.event_count(camera)
                            else int(np.searchsorted(triggers["t"], events["t"][-1], "right")))
                    out.write(encoder.encode(events, triggers[:take]))
                    triggers = triggers[take:]
                    if progress:
                        progress(len(events))
                if len(triggers):
                    out.write(encoder.encode(empty_events(), np.ascontiguousarray(triggers,
                                                                                 TRIGGER_DTYPE)))
        except BaseException:  # a damaged chunk: no half-written .raw left behind
            tmp.unlink(missing_ok=True)
            raise
        os.replace(tmp, raw_path)
    return epoch
