"""Bench section "first_analyze": the first `fieldrig analyze` after an install, with an empty
numba cache and with the cache `fieldrig precompile` filled.

The shot is the demo's (the default station and scene, seed 1, 30 ms, about 15 M events),
simulated once in this process. Each `fieldrig` run is a fresh process with its own
``NUMBA_CACHE_DIR``, as on a field PC after ``fieldrig install``; times are wall seconds.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fieldrig.bench import BenchResult

NAME = "first_analyze"
TARGET_S = 10.0


def _demo_shot(directory: Path) -> Path:
    from fieldrig.sim import SimConfig, default_station_path, simulate_shot
    from fieldrig.sim.record import fit_shot_clocks, record_shot
    from fieldrig.station import load_station

    shot = simulate_shot(load_station(default_station_path()), SimConfig(seed=1), duration_ms=30.0)
    clocks, _ = fit_shot_clocks(shot)
    return record_shot(shot, directory / "shot_seed1.h5", clocks)


def _timed(args: list[str], cache: Path) -> tuple[float, str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "fieldrig", *args], env=env, check=True,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return time.perf_counter() - start, done.stderr


def _compiled(stderr: str) -> int:
    return sum(line.startswith("fieldrig: compiling kernel ") for line in stderr.splitlines())


def run(quick: bool) -> list[BenchResult]:
    with tempfile.TemporaryDirectory(prefix="fieldrig-bench-") as tmp:
        folder = Path(tmp)
        shot = _demo_shot(folder)
        analyze = ["analyze", str(shot), "--json", str(folder / "out.json")]
        cold_s, cold_err = _timed(analyze, folder / "empty-cache")
        precompile_s, _ = _timed(["precompile"], folder / "installed-cache")
        warm_s, warm_err = _timed(analyze, folder / "installed-cache")
    load = os.getloadavg()[0]
    return [
        BenchResult(NAME, "first analyze, empty numba cache", cold_s, "s", lower_is_better=True,
                    note=f"{_compiled(cold_err)} kernels compiled; load {load:.1f}"),
        BenchResult(NAME, "fieldrig precompile (part of fieldrig install)", precompile_s, "s",
                    lower_is_better=True),
        BenchResult(NAME, "first analyze after precompile", warm_s, "s",
                    baseline="first analyze, empty numba cache", target=TARGET_S,
                    lower_is_better=True, note=f"{_compiled(warm_err)} kernels compiled"),
    ]
