"""The pre-shot LED check kept in the shot file (docs/recording.md, group ``/sync_check``).

The LED check needs a long window (200 ms by default) that a shot's own pre-trigger
window rarely holds. So the check is run before the shot (while armed, or by the
simulator's dry run) and stored with the shot: the events it used near each
camera's LED (master timeline), the trigger edges of its window (stamped as the
shot's own edges are), its window and its report. ``fieldrig sync-check`` reruns the
check on those events, so the verdict can be reproduced from the file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE
from fieldrig.recording.reader import ShotReader
from fieldrig.station import Station
from fieldrig.sync.check import SEARCH_RADIUS_PX, SyncReport
from fieldrig.sync.led import DEFAULT_HALF_WINDOW

GROUP = "sync_check"
CROP_PX = SEARCH_RADIUS_PX + DEFAULT_HALF_WINDOW + 2
"""Events kept around where the LED projects: the marker search and its window."""


@dataclass(frozen=True)
class StoredCheck:
    """A pre-shot LED check read back from a shot file."""

    window_us: tuple[int, int]
    when: str
    """Who ran it and when ("armed", "simulated dry run", ...)."""
    report: dict
    """The report as it was at the time (SyncReport JSON)."""
    events: dict[str, np.ndarray]
    """Camera -> the events near its LED, master timeline."""
    triggers: dict[str, np.ndarray]
    """Camera -> its trigger edges over the window (empty when not kept)."""


def crop_to_led(station: Station, events: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Each camera's events within CROP_PX of where the LED projects (all if not in view)."""
    out = {}
    led = np.asarray(station.led.position_m) if station.led is not None else None
    for name, ev in events.items():
        cam = station.cameras[name]
        if led is None:
            out[name] = ev[:0]
            continue
        u, v, z = cam.project(led)
        if z <= 0:
            out[name] = ev[:0]
            continue
        near = (np.abs(ev["x"] - float(u)) <= CROP_PX) & (np.abs(ev["y"] - float(v)) <= CROP_PX)
        out[name] = ev[near]
    return out


def store_check(path: str | Path, station: Station, events: dict[str, np.ndarray],
                report: SyncReport, window_us: tuple[int, int], when: str,
                triggers: dict[str, np.ndarray] | None = None) -> None:
    """Add (or replace) the pre-shot check, run over ``window_us`` (master time), in a
    closed shot file."""
    cropped = crop_to_led(station, events)
    with h5py.File(path, "r+") as f:
        if GROUP in f:
            del f[GROUP]
        group = f.create_group(GROUP)
        group.attrs["window_us"] = np.asarray(window_us, np.int64)
        group.attrs["when"] = when
        group.attrs["report"] = json.dumps(report.to_json_dict())
        for name, ev in cropped.items():
            camera = group.create_group(name)
            edges = (triggers or {}).get(name, np.zeros(0, TRIGGER_DTYPE))
            for key, data, dtype in (("events", ev, EVENT_DTYPE), ("triggers", edges, TRIGGER_DTYPE)):
                camera.create_dataset(key, data=np.ascontiguousarray(data, dtype),
                                      compression="gzip" if len(data) else None)


def load_check(reader: ShotReader) -> StoredCheck | None:
    """The stored pre-shot check of an open shot file, or None when it has none."""
    group = reader.extra_group(GROUP)
    if group is None:
        return None
    events = {name: np.asarray(group[name]["events"][...], EVENT_DTYPE) for name in group}
    triggers = {name: np.asarray(group[name]["triggers"][...], TRIGGER_DTYPE) for name in group}
    window = tuple(int(t) for t in group.attrs["window_us"])
    return StoredCheck(window_us=window, when=str(group.attrs["when"]),
                       report=json.loads(group.attrs["report"]), events=events,
                       triggers=triggers)
