"""A whole simulated shot in memory: every camera's local events and edges, and the truth."""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from fieldrig.station import Station

from .config import SimConfig, SimError
from .rig import SimRig
from .truth import ShotTruth

DEFAULT_FIRE_US = 1_000_000
"""Master time of detonation when the config leaves it unset (1 s after the master starts)."""
DEFAULT_PRE_TRIGGER_MS = 2.0
MAX_DURATION_MS = 60_000.0
"""A minute of simulated master time: far past any front, and memory stays bounded."""


@dataclass(frozen=True)
class SimulatedShot:
    """What each camera recorded (LOCAL clocks) over the shot's master window, and the truth."""

    station: Station
    config: SimConfig
    events: dict[str, np.ndarray]
    """Camera -> EVENT_DTYPE events, local time, sorted."""
    triggers: dict[str, np.ndarray]
    """Camera -> TRIGGER_DTYPE pulse edges, local time, sorted."""
    truth: ShotTruth
    t0_us: int
    """Master time the shot window starts (inclusive)."""
    t1_us: int
    """Master time it ends (exclusive)."""
    rig: SimRig | None = field(default=None, repr=False, compare=False)
    """The rig that made it: more windows of the same scene cost no new set-up."""

    @property
    def event_count(self) -> int:
        return sum(len(e) for e in self.events.values())


def simulate_shot(station: Station, config: SimConfig | None = None, duration_ms: float = 40.0,
                  pre_trigger_ms: float = DEFAULT_PRE_TRIGGER_MS,
                  progress: Callable[[str], None] | None = None) -> SimulatedShot:
    """Simulate a shot: ``duration_ms`` of master time, ``pre_trigger_ms`` of it before
    detonation. ``progress(camera)`` is called after each camera is done."""
    # (Written so that NaN fails too.)
    if not (0 < duration_ms <= MAX_DURATION_MS and 0 <= pre_trigger_ms < duration_ms):
        raise SimError(f"need 0 <= pre_trigger_ms < duration_ms <= {MAX_DURATION_MS:g}, got "
                       f"pre_trigger_ms={pre_trigger_ms}, duration_ms={duration_ms}")
    rig = SimRig(station, config)
    if rig.detonation_time_us is None:
        rig.detonate(DEFAULT_FIRE_US)
    fire = rig.detonation_time_us
    t0 = fire - round(pre_trigger_ms * 1000)
    t1 = t0 + round(duration_ms * 1000)
    def one_camera(camera: str) -> tuple[np.ndarray, np.ndarray]:
        result = rig.window(camera, t0, t1)
        if progress is not None:
            progress(camera)
        return result

    # Cameras are independent and the kernels release the GIL: one thread per core.
    names = list(station.cameras)
    with ThreadPoolExecutor(max_workers=max(1, min(len(names), os.cpu_count() or 1))) as pool:
        results = list(pool.map(one_camera, names))
    events = {name: r[0] for name, r in zip(names, results, strict=True)}
    triggers = {name: r[1] for name, r in zip(names, results, strict=True)}
    return SimulatedShot(station=station, config=rig.config, events=events, triggers=triggers,
                         truth=rig.truth, t0_us=t0, t1_us=t1, rig=rig)
