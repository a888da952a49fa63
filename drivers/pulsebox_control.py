"""The shot logic's view of the pulse box (fieldrig.drivers.pulsebox.PulseBox).

Maps the box's ``!FIRE pulse=N offset_us=O`` notification onto the master
timeline and hands it to the rig; ``status()`` reads the box's state without
serial I/O, so the HTTP loop never waits on the line.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from fieldrig.drivers.pulsebox import BoxState, PulseBox, PulseBoxError
from fieldrig.live.controller import ControllerError, ControllerStatus
from fieldrig.pulsebox.protocol import Notification

log = logging.getLogger(__name__)


class PulseBoxControl:
    """:class:`fieldrig.live.controller.ShotController` over a :class:`PulseBox`.

    ``fire_time`` turns a FIRE notification into master microseconds (it may wait for
    the master camera's edges: it runs in its own thread); None from it falls back to
    ``epoch_us + pulse * period + offset``, which holds when pulse 0 rises at master
    time ``epoch_us``. The daemon passes the rig's ``master_pulses.fire_time``.
    ``fire_input`` is the simulated box's fire input (None on hardware: it fires from
    the range's firing system, not over HTTP).
    """

    def __init__(self, box: PulseBox, period_us: int, epoch_us: int = 0,
                 fire_time: Callable[[Notification], int | None] | None = None,
                 fire_input: Callable[[], bool] | None = None,
                 on_close: Callable[[], None] | None = None) -> None:
        self.box = box
        self.period_us = period_us
        self.epoch_us = epoch_us
        self.fire_time = fire_time
        self._fire_input = fire_input
        self._listener: Callable[[int], None] | None = None
        self._on_close = on_close
        box.on_notification = self._notified

    def _pulse_time(self, note: Notification) -> int:
        return self.epoch_us + int(note.fields["pulse"]) * self.period_us + int(note.fields["offset_us"])

    def _notified(self, note: Notification) -> None:
        if note.kind == "FIRE" and self._listener is not None:
            # Off the serial reader thread: the lookup may wait for the cameras' edges.
            threading.Thread(target=self._report_fire, args=(note,), name="fire-time",
                             daemon=True).start()

    def _report_fire(self, note: Notification) -> None:
        t = self.fire_time(note) if self.fire_time is not None else None
        if t is None:
            t = self._pulse_time(note)
            if self.fire_time is not None:
                log.warning("pulse box %s: fire at pulse %s not found in the master's trigger "
                            "edges; using the train's nominal time %d us", self.box.url,
                            note.fields.get("pulse"), t)
        assert self._listener is not None
        self._listener(t)

    def _call(self, what: str, fn: Callable[[], object]) -> None:
        try:
            fn()
        except PulseBoxError as error:
            raise ControllerError(str(error)) from None

    def arm(self) -> None:
        self._call("arm", self.box.arm)

    def disarm(self) -> None:
        self._call("disarm", self.box.disarm)

    def fire(self) -> None:
        if self._fire_input is None:
            raise ControllerError(f"pulse box {self.box.url}: fires from the range's firing system only")
        if not self._fire_input():
            raise ControllerError(f"pulse box {self.box.url}: fire input ignored (box not armed)")

    def recover(self) -> None:
        self._call("recover", self.box.recover)

    def set_fire_listener(self, listener: Callable[[int], None]) -> None:
        self._listener = listener

    def status(self) -> ControllerStatus:
        state = self.box.state
        line_faults = sum(1 for f in list(self.box.faults) if f.kind == "line")
        detail = f"{self.box.url}: {state.value}" + (f" ({self.box.error})" if self.box.error else "")
        return ControllerStatus(connected=state not in (BoxState.DISCONNECTED, BoxState.ERROR),
                                armed=state == BoxState.ARMED, can_fire=self._fire_input is not None,
                                detail=detail, line_faults=line_faults)

    def close(self) -> None:
        self.box.close()
        if self._on_close is not None:
            self._on_close()
