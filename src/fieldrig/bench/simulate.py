"""Bench section ``simulate``: the default shot of the simulated rig, in memory and to a file.

The issue's target: `fieldrig simulate` of the default three-camera 40 ms shot in
under 15 s on a 2-core machine, file included. No peer library simulates a blast,
so the numbers stand alone; the rate counts every event of all cameras.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from fieldrig.bench import BenchResult

NAME = "simulate"
TARGET_S = 15.0


def run(quick: bool) -> list[BenchResult]:
    # The command composes the simulator; so does this section (the core never does).
    from fieldrig.sim import SimConfig, default_station_path, simulate_shot
    from fieldrig.sim.record import fit_shot_clocks, record_shot
    from fieldrig.station import load_station

    station = load_station(default_station_path())
    duration_ms = 10.0 if quick else 40.0
    simulate_shot(station, SimConfig(), duration_ms=3.0)  # compile or load the kernels

    start = time.perf_counter()
    shot = simulate_shot(station, SimConfig(), duration_ms=duration_ms)
    simulated = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as tmp:
        clocks, _ = fit_shot_clocks(shot)
        record_shot(shot, Path(tmp) / "shot.h5", clocks)
    total = time.perf_counter() - start

    label = f"default shot, {len(station.camera)} cameras, {duration_ms:g} ms"
    note = "" if not quick else "quick: 10 ms, target is for 40 ms"
    return [
        BenchResult(NAME, f"simulate ({label})", simulated, unit="s", lower_is_better=True),
        BenchResult(NAME, "events generated", shot.event_count / simulated / 1e6,
                    note=f"{shot.event_count / 1e6:.1f} M events"),
        BenchResult(NAME, "simulate + clock fit + record", total, unit="s",
                    target=None if quick else TARGET_S, lower_is_better=True, note=note),
    ]
