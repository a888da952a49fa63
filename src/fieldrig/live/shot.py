"""The shot lifecycle (DESIGN.md): idle -> armed -> triggered -> recording -> finalizing -> idle.

Disarm and faults return to idle from any state. Every transition is appended to
the audit log (JSON lines, one file per daemon) with who asked for it and why.
"""

from __future__ import annotations

import json
import logging
import re
import threading
from collections.abc import Callable
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from fieldrig.errors import FieldrigError

log = logging.getLogger(__name__)


class ShotState(StrEnum):
    IDLE = "idle"
    ARMED = "armed"
    TRIGGERED = "triggered"
    RECORDING = "recording"
    FINALIZING = "finalizing"


_ALLOWED = {
    ShotState.IDLE: {ShotState.ARMED},
    ShotState.ARMED: {ShotState.TRIGGERED, ShotState.IDLE},
    ShotState.TRIGGERED: {ShotState.RECORDING, ShotState.IDLE},
    ShotState.RECORDING: {ShotState.FINALIZING, ShotState.IDLE},
    ShotState.FINALIZING: {ShotState.IDLE},
}


class TransitionRefused(FieldrigError):
    """A transition the state machine does not allow from its current state."""


class ShotWindow(BaseModel):
    """What an operator asks for when arming."""

    model_config = ConfigDict(extra="forbid")

    label: str = Field(default="", max_length=80)
    """Free text kept with the shot (file, summary, audit log)."""
    pre_trigger_ms: float = Field(default=20.0, ge=0, le=1000)
    """Kept from before the fire pulse (the pre-trigger ring buffer)."""
    post_trigger_ms: float = Field(default=60.0, gt=0, le=60_000)
    """Recorded after the fire pulse."""
    timeout_s: float = Field(default=600.0, gt=0, le=86_400)
    """Disarm automatically when no fire pulse comes within this time."""


class Transition(BaseModel):
    """One line of the audit log."""

    at: str
    """UTC wall time, ISO 8601."""
    shot_id: str | None
    from_state: ShotState
    to_state: ShotState
    actor: str
    """Who asked: a token's name, ``controller``, ``timer``, ``system``."""
    reason: str


def shot_id_for(label: str, now: datetime | None = None) -> str:
    """``YYYYmmddTHHMMSSZ[-label]``: sortable, safe as a file name."""
    now = now or datetime.now(UTC)
    slug = re.sub(r"[^A-Za-z0-9_.-]+", "-", label).strip("-.")[:40]
    stamp = now.strftime("%Y%m%dT%H%M%SZ")
    return f"{stamp}-{slug}" if slug else stamp


class ShotMachine:
    """Thread-safe state, current shot and audit log."""

    def __init__(self, audit_path: Path | None = None, keep: int = 200) -> None:
        self._lock = threading.RLock()
        self.state = ShotState.IDLE
        self.shot_id: str | None = None
        self.window: ShotWindow | None = None
        self.fire_time_us: int | None = None
        self.last_fault: str | None = None
        self.audit_path = audit_path
        self._recent: list[Transition] = []
        self._keep = keep
        self._listeners: list[Callable[[Transition], None]] = []

    def listen(self, listener: Callable[[Transition], None]) -> None:
        self._listeners.append(listener)

    @property
    def lock(self) -> threading.RLock:
        return self._lock

    def transition(self, to: ShotState, actor: str, reason: str,
                   expect: set[ShotState] | None = None) -> Transition:
        """Move to ``to`` (refused unless allowed, and unless the state is in ``expect`` if given)."""
        with self._lock:
            current = self.state
            if expect is not None and current not in expect:
                raise TransitionRefused(f"shot is {current.value}, not {' or '.join(sorted(expect))}")
            if to not in _ALLOWED[current]:
                raise TransitionRefused(f"cannot go from {current.value} to {to.value}")
            record = Transition(at=datetime.now(UTC).isoformat(timespec="milliseconds"),
                                shot_id=self.shot_id, from_state=current, to_state=to,
                                actor=actor, reason=reason)
            self.state = to
            if to == ShotState.IDLE:
                self.shot_id, self.window, self.fire_time_us = None, None, None
            self._record(record)
        for listener in self._listeners:
            listener(record)
        return record

    def begin(self, shot_id: str, window: ShotWindow, actor: str, reason: str) -> Transition:
        """idle -> armed for a new shot."""
        with self._lock:
            if self.state != ShotState.IDLE:
                raise TransitionRefused(f"shot {self.shot_id} is {self.state.value}; disarm it first")
            self.shot_id, self.window, self.fire_time_us = shot_id, window, None
            self.last_fault = None
            return self.transition(ShotState.ARMED, actor, reason)

    def record(self, record: Transition) -> None:
        """Log a transition made outside this machine (a shot recovered at start)."""
        with self._lock:
            self._record(record)
        for listener in self._listeners:
            listener(record)

    def _record(self, record: Transition) -> None:
        log.info("shot %s: %s -> %s by %s: %s", record.shot_id, record.from_state.value,
                 record.to_state.value, record.actor, record.reason)
        self._recent = [*self._recent[-(self._keep - 1):], record]
        if self.audit_path is not None:
            try:
                with self.audit_path.open("a") as f:
                    f.write(json.dumps(record.model_dump(mode="json")) + "\n")
            except OSError as error:  # a full disk must not stop a disarm
                log.error("audit log %s: cannot append: %s", self.audit_path, error)

    def recent(self, shot_id: str | None = None) -> list[Transition]:
        with self._lock:
            if shot_id is None:
                return list(self._recent)
            return [t for t in self._recent if t.shot_id == shot_id]
