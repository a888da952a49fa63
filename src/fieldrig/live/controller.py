"""What the shot logic needs of the pulse controller (the driver is fieldrig.drivers.pulsebox).

The controller arms the fire circuit, reports the fire pulse on the master
timeline, and (simulated controllers only) fires on command. Calls never block
the HTTP loop: drivers run their serial line in a thread and call the fire
listener from there.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from pydantic import BaseModel

from fieldrig.errors import FieldrigError


class ControllerError(FieldrigError):
    """The pulse controller refused or is unreachable; the message names the port."""


class ControllerStatus(BaseModel):
    connected: bool
    armed: bool = False
    can_fire: bool = False
    """True for simulated controllers, which fire on command."""
    detail: str = ""
    """The port and, when disconnected, why."""
    line_faults: int = 0
    """Serial-line faults seen since start (a drop that healed still counts)."""


class ShotController(Protocol):
    def arm(self) -> None: ...
    def disarm(self) -> None: ...
    def fire(self) -> None:
        """Fire now (simulated controllers); real ones raise ControllerError."""
        ...
    def set_fire_listener(self, listener: Callable[[int], None]) -> None:
        """``listener(t_master_us)`` is called once per fire pulse."""
        ...
    def status(self) -> ControllerStatus: ...
    def recover(self) -> None:
        """Acknowledge a latched fault (an operator's decision) so arming is possible again."""
        ...
    def close(self) -> None: ...
