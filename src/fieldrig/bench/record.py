"""Bench section ``record``: ShotWriter's sustained rate per filter, and read rates.

Every filter writes the same events through the real ShotWriter (buffering, order
check, time index, SWMR), in packets as the bus delivers them. Two kinds of data:
``front`` (an expanding ring of events, as a shock front gives) and ``random``
(uniform pixels, the worst case for compression). docs/adr/0002 records the choice;
the chosen filter is also written through HDF5's filter path, the way the writer
did before it compressed chunks itself (docs/adr/0005). Notes give the process's
CPU time per event (all threads), what the 2-core budget is spent in.
"""

from __future__ import annotations

import itertools
import os
import tempfile
import time
from pathlib import Path

import h5py
import hdf5plugin  # noqa: F401  (registers the filters for the plain h5py read)
import numpy as np

from fieldrig.bench import BenchResult, best_of
from fieldrig.events import EVENT_DTYPE
from fieldrig.recording import COMPRESSIONS, DEFAULT_COMPRESSION, ShotReader, ShotWriter, _bshuf
from fieldrig.recording.convert import minimal_station
from fieldrig.station import Station

NAME = "record"
PACKET_EVENTS = 10_000
"""Events per append, like a camera packet at a few M events/s."""
EVENTS_PER_US = 20
"""Event density of the synthetic data: 20 M events/s per camera, a busy front."""
TARGET_MEV_S = 50.0


def synthetic_events(n: int, kind: str, seed: int = 0, t_start: int = 0) -> np.ndarray:
    """``n`` time-sorted events: ``front`` (a ring growing from the image centre, pixels
    clustered along it) or ``random`` (uniform over a 1280x720 sensor)."""
    rng = np.random.default_rng(seed)
    events = np.empty(n, EVENT_DTYPE)
    t = np.sort(rng.integers(0, max(1, n // EVENTS_PER_US), n))
    if kind == "front":
        radius = 30.0 + t * (600.0 / max(1, t[-1])) + rng.normal(0.0, 2.0, n)
        angle = rng.uniform(0.0, 2 * np.pi, n)
        events["x"] = np.clip(640 + radius * np.cos(angle), 0, 1279)
        events["y"] = np.clip(360 + radius * np.sin(angle), 0, 719)
    elif kind == "random":
        events["x"] = rng.integers(0, 1280, n)
        events["y"] = rng.integers(0, 720, n)
    else:
        raise ValueError(f"unknown kind {kind!r}: front or random")
    events["p"] = rng.integers(0, 2, n)
    events["t"] = t + t_start
    return events


def _write(path: Path, station: Station, events: np.ndarray, compression: str) -> None:
    with ShotWriter(path, station, "bench", compression=compression) as writer:
        for start in range(0, len(events), PACKET_EVENTS):
            writer.append("cam", events[start:start + PACKET_EVENTS])


def _timed_write(path: Path, station: Station, events: np.ndarray, compression: str,
                 repeat: int, direct: bool = True) -> tuple[float, float]:
    """Median wall seconds of the write, and the process's median CPU ns per event."""
    available = _bshuf.AVAILABLE
    _bshuf.AVAILABLE = available and direct  # False: HDF5 runs the filter, as before ADR 0005
    cpu: list[float] = []

    def write() -> None:
        start = time.process_time()
        _write(path, station, events, compression)
        cpu.append(time.process_time() - start)

    try:
        seconds = best_of(write, repeat)
    finally:
        _bshuf.AVAILABLE = available
    timed = sorted(cpu[1:])  # best_of's warm-up call first
    return seconds, timed[len(timed) // 2] / len(events) * 1e9


def run(quick: bool) -> list[BenchResult]:
    n = 4_000_000 if quick else 10_000_000
    repeat = 1 if quick else 3
    station = minimal_station(1280, 720, "cam")
    results: list[BenchResult] = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "shot.h5"
        for kind in ("front", "random"):
            events = synthetic_events(n, kind)
            chosen = f"write {kind} {DEFAULT_COMPRESSION} (chosen)"
            runs = [(c, True) for c in COMPRESSIONS] + [(DEFAULT_COMPRESSION, False)]
            for compression, direct in runs:
                # gzip writes about 4 M events/s: a quarter of the events is enough there.
                events_used = events[: n // 4] if compression == "gzip-4" else events
                seconds, cpu_ns = _timed_write(path, station, events_used, compression, repeat,
                                               direct)
                size = os.path.getsize(path)
                is_chosen = compression == DEFAULT_COMPRESSION and direct
                name = f"write {kind} {compression}" + ("" if direct else " via HDF5's filter")
                results.append(BenchResult(
                    NAME, chosen if is_chosen else name,
                    len(events_used) / seconds / 1e6,
                    baseline=None if is_chosen else chosen,
                    target=TARGET_MEV_S if is_chosen else None,
                    note=f"{size / len(events_used):.2f} bytes/event, {cpu_ns:.1f} ns CPU/event"))
            results.append(_through_the_recorder(Path(tmp), station, events, kind, chosen))
            results.extend(_read_results(path, station, events, kind, repeat))
    return results


def _through_the_recorder(tmp: Path, station: Station, events: np.ndarray, kind: str,
                          chosen: str) -> BenchResult:
    """The same events through the daemon's path into the writer: 1 ms packets copied into
    a shared-memory ring, taken by the recorder process's loop (here in-process, one turn
    per 100 packets) and appended. Rate over the whole; CPU of the loop (all threads)."""
    from fieldrig.events import Packet, empty_triggers
    from fieldrig.live import recorder_host as host
    from fieldrig.live.shm_ring import PacketRing
    from fieldrig.live.shot import ShotWindow

    ring = PacketRing.create("cam", 4 * 100 * 1000 * EVENTS_PER_US)
    progress = host.RecorderProgress.create(["cam"])
    step_us = 1000
    t = events["t"]
    bounds = np.searchsorted(t, np.arange(int(t[0]), int(t[-1]) + step_us + 1, step_us))
    packets = [Packet("cam", events[a:b], empty_triggers(), int(t[0]) + k * step_us,
                      int(t[0]) + (k + 1) * step_us)
               for k, (a, b) in enumerate(itertools.pairwise(bounds))]
    try:
        recorder = host.RecorderHost({"cam": ring}, progress, station, lambda message: None,
                                     flush_interval_s=0.25, ring_margin_us=0)
        recorder.handle(host.Arm("bench", ShotWindow(pre_trigger_ms=0, post_trigger_ms=60_000)))
        recorder.handle(host.Fire("bench", tmp / "rings.h5", int(t[0]), {}, host.shot_writer))
        cpu = 0.0
        start = time.perf_counter()
        for k in range(0, len(packets), 100):
            for p in packets[k:k + 100]:
                ring.put(p)
            before = time.process_time()
            while recorder.step():
                pass
            cpu += time.process_time() - before
        before = time.process_time()
        recorder.handle(host.Close("bench", "done"))
        cpu += time.process_time() - before
        seconds = time.perf_counter() - start
    finally:
        ring.close()
        progress.close()
    return BenchResult(NAME, f"write {kind} through the recorder's ring and loop",
                       len(events) / seconds / 1e6, baseline=chosen,
                       note=f"{cpu / len(events) * 1e9:.1f} ns CPU/event in the loop (writer "
                            "included); the copy into the ring is the camera thread's")


def _read_results(path: Path, station: Station, events: np.ndarray, kind: str,
                  repeat: int) -> list[BenchResult]:
    _write(path, station, events, DEFAULT_COMPRESSION)
    n = len(events)

    def plain_read() -> None:
        with h5py.File(path, "r", swmr=True) as f:
            f["cameras/cam/events"][()]

    results = [BenchResult(NAME, f"read {kind} plain h5py, whole dataset",
                           n / best_of(plain_read, repeat) / 1e6)]
    span = int(events["t"][-1] - events["t"][0])
    rng = np.random.default_rng(1)
    starts = events["t"][0] + rng.integers(0, max(1, span - 2000), 200)
    with ShotReader(path) as reader:
        got = 0
        start_time = time.perf_counter()
        for t0 in starts:
            got += len(reader.events("cam", int(t0), int(t0) + 2000))
        elapsed = time.perf_counter() - start_time
    results.append(BenchResult(NAME, f"read {kind} 2 ms windows via index",
                               elapsed / len(starts) * 1e3, unit="ms/window",
                               lower_is_better=True,
                               note=f"{got / len(starts):.0f} events/window"))
    return results
