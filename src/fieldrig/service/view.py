"""The read-only view of the rig that the viewer-facing routers (shots, live, health) get.

Arming, disarming, firing, the sync check and the controller's recovery are the control
router's: it alone takes the whole :class:`~fieldrig.live.rig.LiveRig` (``RigDep``). The
others take :class:`RigView` (``RigViewDep``), which names only what they read: states,
counters and snapshots. The daemon passes the same rig object; the view is its type.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

from fieldrig.clock import ClockModel
from fieldrig.live.acquisition import CameraStats
from fieldrig.live.bus import SubscriptionStats
from fieldrig.live.controller import ControllerStatus
from fieldrig.live.estimates import ExtractorReading, LiveEstimate, LiveTracks
from fieldrig.live.rig import SyncReport
from fieldrig.live.shot import ShotState, ShotWindow
from fieldrig.station import Station


class ClockView(Protocol):
    @property
    def locked(self) -> bool: ...
    @property
    def model(self) -> ClockModel: ...


class WorkerView(Protocol):
    """A camera as the read-only routers see it: its counters and its clock."""

    @property
    def stats(self) -> CameraStats: ...
    @property
    def clock(self) -> ClockView: ...


class MachineView(Protocol):
    """The shot state (read under ``lock``)."""

    @property
    def lock(self) -> threading.RLock: ...
    state: ShotState
    shot_id: str | None
    fire_time_us: int | None
    window: ShotWindow | None
    last_fault: str | None


class ControllerView(Protocol):
    def status(self) -> ControllerStatus: ...


class BusView(Protocol):
    def stats(self) -> list[SubscriptionStats]: ...


class RecorderView(Protocol):
    @property
    def flushes(self) -> int: ...


class ExtractorView(Protocol):
    def latest(self) -> LiveEstimate | None: ...
    def tracks(self) -> LiveTracks | None: ...
    def reading(self) -> ExtractorReading: ...
    def stats(self) -> dict[str, Any]: ...


class RigView(Protocol):
    """What a viewer's request may read of the rig."""

    station: Station
    last_sync: SyncReport | None
    latest_result: dict[str, Any] | None
    shots_finalized: int

    @property
    def workers(self) -> Mapping[str, WorkerView]: ...
    @property
    def machine(self) -> MachineView: ...
    @property
    def controller(self) -> ControllerView: ...
    @property
    def bus(self) -> BusView: ...
    @property
    def recorder(self) -> RecorderView: ...
    @property
    def extractor(self) -> ExtractorView | None: ...

    def faults(self) -> list[str]: ...
    def status(self) -> dict[str, Any]: ...
    def shots(self) -> list[dict[str, Any]]: ...
    def shot_summary(self, shot_id: str) -> dict[str, Any] | None: ...
    def shot_file(self, shot_id: str) -> Path | None: ...
