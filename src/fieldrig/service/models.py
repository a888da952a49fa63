"""Bodies and replies of the HTTP API."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, field_validator

from fieldrig.clock import ClockModel
from fieldrig.live.bus import SubscriptionStats
from fieldrig.live.controller import ControllerStatus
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
