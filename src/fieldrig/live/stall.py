"""Stall detection over the rig's parts, for the service manager's watchdog.

A part is stalled when it should be making progress and has not for ``limit_s``:
a streaming camera whose reads stopped returning packets (a hung driver or USB
transfer), a bus consumer (the recorder, the live extractor) with packets waiting and
none taken (a hung write, a dead thread). Progress is read from counters the parts
already keep; the detector only remembers when each counter last moved, on its own
clock, so tests step that clock instead of sleeping. The rig's supervision loop pings
the watchdog only while nothing is stalled: a hung daemon is then restarted by
systemd instead of staying "active" with a dead recorder.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fieldrig.live.acquisition import CameraState

if TYPE_CHECKING:
    from fieldrig.live.rig import LiveRig

WATCHED_CONSUMERS = {"recorder": "recorder", "live": "live extractor"}
"""Bus consumers whose queue must keep moving (subscription name -> part name)."""


@dataclass(frozen=True)
class Progress:
    """One part's progress as sampled: ``expected`` says whether it should be moving now;
    ``marker`` is any value that changes whenever it moves."""

    expected: bool
    marker: Hashable
    doing: str = ""
    """What it is expected to do, for the stall message."""


def rig_progress(rig: LiveRig) -> dict[str, Progress]:
    """Progress of every camera, the recorder and the live extractor, from their counters,
    and of the parts the daemon added (``rig.watched``: the HTTP loop)."""
    parts = {f"camera {name!r}": Progress(worker.stats.state == CameraState.STREAMING,
                                         worker.stats.reads, "read packets while streaming")
             for name, worker in rig.workers.items()}
    for stats in rig.bus.stats():
        part = WATCHED_CONSUMERS.get(stats.name)
        if part is not None:
            parts[part] = Progress(stats.queued_events > 0, stats.delivered_events,
                                   f"take the {stats.queued_events} events waiting in its queue")
    for name, probe in list(rig.watched.items()):
        parts[name] = probe()
    return parts


class StallDetector:
    """Remembers when each part last moved; :meth:`update` names those stalled."""

    def __init__(self, limit_s: float, clock: Callable[[], float]) -> None:
        self.limit_s = limit_s
        self.clock = clock
        self._moved: dict[str, tuple[Hashable, float]] = {}

    def update(self, parts: dict[str, Progress]) -> dict[str, str]:
        """Feed a sample of every part; the parts stalled for ``limit_s`` or more, each with
        a line saying what it did not do."""
        now = self.clock()
        stalled = {}
        for name, progress in parts.items():
            last = self._moved.get(name)
            if not progress.expected or last is None or last[0] != progress.marker:
                self._moved[name] = (progress.marker, now)
                continue
            idle = now - last[1]
            if idle >= self.limit_s:
                stalled[name] = f"{name} stalled: did not {progress.doing} for {idle:.0f} s"
        return stalled
