"""Bench section "analyze": `fieldrig analyze` of a three-camera shot, end to end and per stage.

The shot is simulated once (not timed): the default station, 30 ms, with the front
and the flash thinned so that it holds about 8 M events (the issue's size). Rates
are M events/s over all cameras' events; stages are wall seconds of one run.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from fieldrig.bench import BenchResult, best_of

NAME = "analyze"
TARGET_MEPS = 30.0


def _shot(directory: Path) -> Path:
    from fieldrig.sim import SimConfig, default_station_path, simulate_shot
    from fieldrig.sim.record import fit_shot_clocks, record_shot
    from fieldrig.station import load_station

    station = load_station(default_station_path())
    config = SimConfig(seed=1, front_events_per_pixel=3.0, flash_strength=0.5)
    shot = simulate_shot(station, config, duration_ms=30.0)
    clocks, _ = fit_shot_clocks(shot)
    return record_shot(shot, directory / "bench_shot.h5", clocks)


def run(quick: bool) -> list[BenchResult]:
    from fieldrig.commands.analyze import load_shot
    from fieldrig.measure import analyze
    from fieldrig.measure.polar import clear_polar_cache

    repeat = 1 if quick else 3
    with tempfile.TemporaryDirectory(prefix="fieldrig-bench-") as tmp:
        path = _shot(Path(tmp))
        station, events, fire = load_shot(str(path))
        n = sum(len(e) for e in events.values())

        def end_to_end() -> None:  # as a fresh `fieldrig analyze`: tables built again
            clear_polar_cache()
            st, ev, hint = load_shot(str(path))
            analyze(st, ev, detonation_hint_us=hint)

        load_s = best_of(lambda: load_shot(str(path)), repeat)
        chain_s = best_of(lambda: analyze(station, events, detonation_hint_us=fire), repeat)
        total_s = best_of(end_to_end, repeat)
        clear_polar_cache()
        start = time.perf_counter()
        timings = analyze(station, events, detonation_hint_us=fire).result.timings_s
        single_s = time.perf_counter() - start
    stages: dict[str, float] = {}
    for key, seconds in timings.items():
        stage = key.split("[")[0]
        stages[stage] = stages.get(stage, 0.0) + seconds
    note = f"{n / 1e6:.1f} M events, 3 cameras"
    results = [
        BenchResult(NAME, "analyze end to end (read shot + chain)", n / total_s / 1e6,
                    target=TARGET_MEPS, note=note),
        BenchResult(NAME, "measurement chain (events in memory, tables cached)",
                    n / chain_s / 1e6, note=note),
        BenchResult(NAME, "read shot file (ShotReader)", n / load_s / 1e6, note=note),
    ]
    for stage, seconds in stages.items():
        results.append(BenchResult(NAME, f"stage {stage}", 1000 * seconds, unit="ms",
                                   note=f"of {1000 * single_s:.0f} ms"))
    return results
