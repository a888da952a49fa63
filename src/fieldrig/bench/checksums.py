"""Bench section ``checksums``: what the Fletcher32 checksum of every chunk costs.

The same events written through the real ShotWriter (3 cameras, appends of 10,000)
with and without checksums, then read back through ShotReader; and the checksum of
stored chunks alone against ``zlib.crc32`` (the other option, a CRC kept in the
index: docs/adr/0009). Notes give the process's CPU time per event (all threads).
"""

from __future__ import annotations

import tempfile
import time
import zlib
from pathlib import Path

import h5py
import numpy as np

from fieldrig.bench import BenchResult, best_of
from fieldrig.bench.record import PACKET_EVENTS, synthetic_events
from fieldrig.recording import ShotReader, ShotWriter, _kernels, layout
from fieldrig.recording.convert import minimal_station
from fieldrig.station import Station

NAME = "checksums"
CAMERAS = ("left", "middle", "right")


def _station() -> Station:
    one = minimal_station(1280, 720, "left")
    cameras = [one.camera[0].model_copy(update={"name": name, "role": role})
               for name, role in zip(CAMERAS, ("master", "slave", "slave"), strict=True)]
    return one.model_copy(update={"camera": cameras})


def _write(path: Path, station: Station, events: dict[str, np.ndarray], checksums: bool
           ) -> tuple[float, float]:
    """Wall seconds and process CPU ns per event of one write."""
    saved = dict(layout.CHECKSUMS)
    if not checksums:
        layout.CHECKSUMS.clear()
    try:
        cpu, wall = time.process_time(), time.perf_counter()
        with ShotWriter(path, station, "bench") as writer:
            n = len(next(iter(events.values())))
            for start in range(0, n, PACKET_EVENTS):
                for camera, camera_events in events.items():
                    writer.append(camera, camera_events[start:start + PACKET_EVENTS])
        total = sum(len(e) for e in events.values())
        return time.perf_counter() - wall, (time.process_time() - cpu) / total * 1e9
    finally:
        layout.CHECKSUMS.clear()
        layout.CHECKSUMS.update(saved)


def _read(path: Path) -> float:
    """Process CPU ns per event of reading every camera back."""
    with ShotReader(path) as reader:
        total = sum(reader.event_count(c) for c in reader.cameras)
        cpu = time.process_time()
        for camera in reader.cameras:
            reader.events(camera)
        return (time.process_time() - cpu) / total * 1e9


def run(quick: bool) -> list[BenchResult]:
    n = 1_000_000 if quick else 3_000_000
    repeat = 1 if quick else 3
    station = _station()
    events = {camera: synthetic_events(n, kind, seed=seed)
              for camera, kind, seed in zip(CAMERAS, ("front", "random", "front"), (1, 2, 3),
                                            strict=True)}
    total = 3 * n
    results: list[BenchResult] = []
    with tempfile.TemporaryDirectory() as tmp:
        rows: dict[bool, list[tuple[float, float, float]]] = {False: [], True: []}
        _write(Path(tmp) / "warm-up.h5", station, events, True)
        for _ in range(repeat):  # alternated, so that the load of the machine hits both
            for checksums in (False, True):
                path = Path(tmp) / f"shot-{checksums}.h5"
                seconds, cpu_ns = _write(path, station, events, checksums)
                rows[checksums].append((seconds, cpu_ns, _read(path)))
        for checksums in (False, True):
            seconds, cpu_ns, read_ns = (float(np.median(column))
                                        for column in zip(*rows[checksums], strict=True))
            label = "with Fletcher32" if checksums else "without checksums"
            results.append(BenchResult(
                NAME, f"write 3 cameras {label}", total / seconds / 1e6,
                baseline="write 3 cameras without checksums" if checksums else None,
                note=f"{cpu_ns:.1f} ns CPU/event"))
            results.append(BenchResult(
                NAME, f"read back {label}", read_ns, unit="ns CPU/event", lower_is_better=True,
                baseline="read back without checksums" if checksums else None))
        with h5py.File(Path(tmp) / "shot-True.h5", "r") as f:
            dataset = f["cameras/middle/events"]
            chunks = [np.frombuffer(dataset.id.read_direct_chunk((k * dataset.chunks[0],))[1]
                                    [:-4], np.uint8).copy()
                      for k in range(min(16, dataset.id.get_num_chunks()))]
        events_in = len(chunks) * layout.DEFAULT_CHUNK_EVENTS
        size = sum(len(c) for c in chunks) / events_in
        for name, checksum in (("fletcher32 kernel", _kernels.fletcher32),
                               ("zlib.crc32", zlib.crc32)):
            seconds = best_of(lambda checksum=checksum: [checksum(c) for c in chunks], 5)
            results.append(BenchResult(
                NAME, f"checksum of stored chunks: {name}", seconds / events_in * 1e9,
                unit="ns/event", lower_is_better=True,
                baseline=None if name == "zlib.crc32" else "checksum of stored chunks: zlib.crc32",
                note=f"{size:.2f} compressed bytes/event"))
    return results
