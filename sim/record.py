"""A simulated shot onto the master timeline and into a shot file, as the daemon would.

Composes the simulator with fieldrig.sync (clock fit from the pulse edges) and
fieldrig.recording (ShotWriter); the core never imports this module.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from fieldrig.clock import ClockModel
from fieldrig.recording import ShotWriter
from fieldrig.sync.clock_fit import fit_clock_report

from .shot import SimulatedShot


def fit_shot_clocks(shot: SimulatedShot) -> tuple[dict[str, ClockModel], dict[str, str]]:
    """Clock per camera fitted from its trigger edges, and why any fit failed.

    A camera whose fit fails (a fault injected, say) gets the simulator's true clock,
    so that a dry run still yields a usable file; the reason is returned for the report.
    """
    fit = fit_clock_report(shot.station, shot.triggers)
    clocks, failures = {}, {}
    for camera in shot.station.camera:
        result = fit.cameras[camera.name]
        if result.ok and result.model is not None:
            clocks[camera.name] = result.model
        else:
            failures[camera.name] = result.reason
            clocks[camera.name] = shot.truth.clocks[camera.name]
    return clocks, failures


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
