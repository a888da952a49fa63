"""The offline pass at the end of a shot: measure's analysis of the closed file.

The full result goes beside the file (``<shot_id>.analysis.json``, the format of
``fieldrig analyze --json``); the summary keeps the headline numbers. The daemon
runs it in a child process at lower priority (:class:`ProcessAnalyzer`): the
analysis takes a core and the GIL for about a second, which the camera threads
need to keep real time while the next shot may already be armed.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

ANALYSIS_NICE = 10
"""Niceness of the analysing process: acquisition goes first when the CPU is short."""


def analyze_shot_file(path: Path) -> dict[str, Any]:
    """Analyse a shot file; the summary's ``offline`` block."""
    from fieldrig.measure.analysis import analyze
    from fieldrig.recording import ShotReader

    with ShotReader(path) as reader:
        station = reader.station
        events = {camera: reader.events(camera) for camera in reader.cameras}
        fire_us = reader.fire_time_us
    result = analyze(station, events, detonation_hint_us=fire_us, motion_field=False).result
    full = result.model_dump(mode="json")
    path.with_suffix(".analysis.json").write_text(json.dumps(full, indent=1))
    return {
        "analysis_file": path.with_suffix(".analysis.json").name,
        "detonation_us": result.detonation_us,
        "detonation_source": result.detonation_source,
        "velocity_at": [row.model_dump(mode="json") for row in result.velocity_at],
        "charge_equivalent": [row.model_dump(mode="json") for row in result.charge_equivalent],
        "charge_combined": result.charge_combined.model_dump(mode="json"),
        "cameras": {name: {"events": cam.events, "sectors": len(cam.angles),
                           "sectors_ok": sum(1 for a in cam.angles if a.status == "ok")}
                    for name, cam in result.cameras.items()},
    }


PARENT_CHECK_S = 1.0
"""How often the analysing process checks that the daemon still runs."""


def _start_child(parent: int) -> None:
    """In the analysing process: lower its priority, and end it once the daemon (pid
    ``parent``) is gone: a daemon killed with -9 cannot stop it, and an idle worker
    would wait forever. A kernel it has to compile is named in the daemon's log."""
    from fieldrig.compiling import report_compiles

    os.nice(ANALYSIS_NICE)
    report_compiles()

    def watch_parent() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_CHECK_S)
        os._exit(0)

    threading.Thread(target=watch_parent, name="parent-watch", daemon=True).start()


def _warm_up() -> None:
    """Import measure (and load its compiled kernels) before the first shot needs them."""
    import fieldrig.measure.analysis  # noqa: F401


class ProcessAnalyzer:
    """:func:`analyze_shot_file` in one long-lived child process (spawned: the daemon's
    threads make fork unsafe), niced by ANALYSIS_NICE; shots are analysed in turn."""

    def __init__(self) -> None:
        self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_start_child, initargs=(os.getpid(),))
        self._pool.submit(_warm_up)

    def __call__(self, path: Path) -> dict[str, Any]:
        return self._pool.submit(analyze_shot_file, path).result()

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
