"""A simulated shot onto the master timeline and into a shot file, as the daemon would.

Composes the simulator with fieldrig.sync (clock fit from the pulse edges) and
fieldrig.recording (ShotWriter); the core never imports this module.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fieldrig.clock import ClockModel
from fieldrig.recording import ShotWriter
from fieldrig.sync.check import SyncReport, sync_check
from fieldrig.sync.sources import Recording, place_clocks
from fieldrig.sync.stored import store_check

from .rig import SimRig
from .shot import SimulatedShot

PRESHOT_WINDOW_MS = 200.0
"""The LED check's window before the shot (docs/sync.md), as the daemon runs it armed."""
PRESHOT_MARGIN_MS = 5.0
"""It ends this long before the shot window starts."""


@dataclass(frozen=True)
class PreShot:
    """What every camera emitted over the LED window before the shot (LOCAL clocks)."""

    events: dict[str, np.ndarray]
    triggers: dict[str, np.ndarray]
    t0_us: int
    t1_us: int


def simulate_preshot(shot: SimulatedShot, window_ms: float = PRESHOT_WINDOW_MS) -> PreShot:
    """The LED window before ``shot`` from the same rig (same seed, same clocks)."""
    rig = shot.rig or SimRig(shot.station, shot.config)
    t1 = shot.t0_us - round(PRESHOT_MARGIN_MS * 1000)
    t0 = t1 - round(window_ms * 1000)
    windows = {name: rig.window(name, t0, t1) for name in shot.station.cameras}
    return PreShot(events={n: w[0] for n, w in windows.items()},
                   triggers={n: w[1] for n, w in windows.items()}, t0_us=t0, t1_us=t1)


def fit_shot_clocks(shot: SimulatedShot, preshot: PreShot | None = None
                    ) -> tuple[dict[str, ClockModel], dict[str, str]]:
    """Clock per camera placed as ``fieldrig analyze --raw`` does (each camera's station
    ``sync`` source, fieldrig.sync.sources), and why any could not be placed.

    With ``preshot``, its edges and events come first, as a streaming camera's would.
    A camera that cannot be placed (a fault injected, say) gets the simulator's true
    clock, so that a dry run still yields a usable file; the reason is returned.
    """
    recordings = {}
    for name in shot.station.cameras:
        events, triggers = shot.events[name], shot.triggers[name]
        if preshot is not None:
            events = np.concatenate([preshot.events[name], events])
            triggers = np.concatenate([preshot.triggers[name], triggers])
        recordings[name] = Recording(events, triggers)
    placements = place_clocks(shot.station, recordings)
    clocks, failures = {}, {}
    for camera in shot.station.camera:
        placement = placements[camera.name]
        if placement.model is not None:
            clocks[camera.name] = placement.model
        else:
            failures[camera.name] = placement.reason
            clocks[camera.name] = shot.truth.clocks[camera.name]
    return clocks, failures


def check_preshot(shot: SimulatedShot, preshot: PreShot, clocks: dict[str, ClockModel],
                  threshold_us: float = 10.0) -> tuple[SyncReport, dict[str, np.ndarray]]:
    """The LED check over the pre-shot window, events moved by ``clocks``."""
    events = {}
    for name, local in preshot.events.items():
        on_master = local.copy()
        on_master["t"] = clocks[name].to_master(local["t"])
        events[name] = on_master
    return sync_check(shot.station, events, clocks, threshold_us=threshold_us), events


def record_shot(shot: SimulatedShot, path: str | Path, clocks: dict[str, ClockModel],
                shot_id: str | None = None,
                progress: Callable[[str], None] | None = None) -> Path:
    """Write the shot: events and edges moved to the master timeline by ``clocks``, the
    clock models, the fire time and the truth group. ``progress(camera)`` after each."""
    path = Path(path)
    with ShotWriter(path, shot.station, shot_id=shot_id or path.stem,
                    label=f"simulated, seed {shot.config.seed}",
                    truth=shot.truth.to_hdf5_dict(), clocks=clocks) as writer:
        if shot.truth.detonation_time_us is not None:
            writer.set_fire_time(shot.truth.detonation_time_us)
        for camera in shot.station.camera:
            clock = clocks[camera.name]
            events = shot.events[camera.name].copy()
            events["t"] = clock.to_master(events["t"])
            triggers = shot.triggers[camera.name].copy()
            triggers["t"] = clock.to_master(triggers["t"])
            writer.append(camera.name, events, triggers)
            if progress is not None:
                progress(camera.name)
    return path


def store_preshot_check(path: str | Path, shot: SimulatedShot, preshot: PreShot,
                        clocks: dict[str, ClockModel]) -> SyncReport:
    """Run the pre-shot LED check and keep it in the shot file (fieldrig.sync.stored)."""
    report, events = check_preshot(shot, preshot, clocks)
    triggers = {}
    for name, local in preshot.triggers.items():  # on the master timeline, as record_shot's
        triggers[name] = local.copy()
        triggers[name]["t"] = clocks[name].to_master(local["t"])
    store_check(path, shot.station, events, report, (preshot.t0_us, preshot.t1_us),
                when=f"simulated dry run, seed {shot.config.seed}", triggers=triggers)
    return report
