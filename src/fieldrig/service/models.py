"""Bodies and replies of the HTTP API."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, field_validator

from fieldrig.clock import ClockModel
from fieldrig.live.bus import SubscriptionStats
from fieldrig.live.controller import ControllerStatus
from fieldrig.live.estimates import ExtractorReading, LiveEstimate
from fieldrig.live.recorder import RecorderStatus
from fieldrig.live.rig import SyncReport
from fieldrig.live.shot import ShotWindow, Transition


class ArmRequest(ShotWindow):
    """Arm a shot: its window and label (every field has a default; no body arms with them)."""

    # Strict: `false` is not 0 ms; every number finite.
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    @field_validator("label")
    @classmethod
    def _printable(cls, label: str) -> str:
        if not label.isprintable():
            raise ValueError("must be printable text (no control characters or lone surrogates)")
        return label


class ArmReply(BaseModel):
    shot_id: str
    state: str
    window: ShotWindow


class DisarmReply(BaseModel):
    state: str
    disarmed: bool
    """False when nothing was armed."""


class FireReply(BaseModel):
    requested: bool


class ShotStatus(BaseModel):
    state: str
    shot_id: str | None
    fire_time_us: int | None
    window: ShotWindow | None
    last_fault: str | None


class CameraStatus(BaseModel):
    name: str
    state: str
    error: str | None
    events: int
    triggers: int
    packets: int
    rate_ev_s: float
    source_dropped: int
    backlog: int
    temperature_c: float | None
    last_t_master_us: int | None
    clock: ClockModel | None
    clock_locked: bool


class Status(BaseModel):
    station: str
    uptime_s: float
    shot: ShotStatus
    cameras: dict[str, CameraStatus]
    controller: ControllerStatus
    bus: list[SubscriptionStats]
    recorder: RecorderStatus
    live: dict[str, Any] | None
    sync: SyncReport | None
    shots_finalized: int
    faults: list[str]
    """Standing faults (LiveRig.faults); empty when healthy."""
    fault_log: list[str] = []
    """The last faults seen since start, oldest first."""


class ShotSummary(BaseModel):
    """A shot as the daemon closed it (also ``<shot_id>.json`` beside the file)."""

    model_config = {"extra": "allow"}

    shot_id: str
    label: str
    file: str
    fire_time_us: int | None
    ended_by: str
    fault: str | None
    cameras: dict[str, dict[str, Any]]
    audit: list[Transition]
    complete: bool = True
    """False for a failed shot (a fault, a camera lost, events lost) or a recovered one."""
    reason: str | None = None
    """Why it is not complete."""


class ShotList(BaseModel):
    shots: list[ShotSummary]


class Health(BaseModel):
    ok: bool
    state: str
    detail: str = ""
    faults: list[str] = []


class CameraDrops(BaseModel):
    """Events of one camera lost or not read within shot windows, by cause (not the events
    the live extractor does not need outside them)."""

    camera: int
    """Lost by the camera or its driver."""
    bus: int
    """Dropped by the bus queue to the recorder (not in the file)."""
    extractor_skipped: int
    """Skipped by the live extractor (in the file; not in the live estimate)."""
    extractor_thinned: int
    """Passed over at first by the live extractor's thinned reading (in the file; read again
    once the extractor caught up, so in the shot's live result too)."""


class CameraLive(BaseModel):
    state: str
    error: str | None
    rate_ev_s: float
    t_master_us: int | None
    temperature_c: float | None
    clock_locked: bool
    clock_residual_us: float | None
    clock_method: str
    drops: CameraDrops


class LiveShot(BaseModel):
    state: str
    shot_id: str | None
    fire_time_us: int | None
    last_fault: str | None
    window: ShotWindow | None


class LiveUpdate(BaseModel):
    """The body of a ``live`` event of /api/v1/live (besides ``seq`` and ``skipped``)."""

    station: str
    shot: LiveShot
    cameras: dict[str, CameraLive]
    controller: ControllerStatus
    sync: SyncReport | None
    estimates: LiveEstimate | None
    extractor: ExtractorReading | None
    tracks_revision: str | None
    """Shot id and revision of the newest tracks (a ``tracks`` event follows a change)."""
    result_key: str | None
    """Shot id and offline state of the newest result (a ``result`` event follows a change)."""
    faults: list[str]
    """The standing faults (what /healthz names)."""
