"""Driver of the pulse controller (docs/pulsebox.md) on pyserial.

:class:`PulseBox` opens any pyserial URL (``/dev/ttyACM0``, a pty path,
``socket://127.0.0.1:7001``, ``loop://``) or ``sim://`` (starts the simulated box
in this process). A reader thread owns the port: it splits lines, hands replies to
the waiting command and notifications to a callback and a queue, and reopens the
port with backoff when the line drops. Commands time out. The state is explicit:
``disconnected``, ``idle``, ``running``, ``armed``, ``fired`` or ``error`` with a
reason; an error stays until :meth:`PulseBox.recover` (an operator's
acknowledgement), so nobody arms through a fault nobody saw.

:class:`AsyncPulseBox` is the same box for an asyncio event loop: every call runs
in a worker thread and notifications arrive on an ``asyncio.Queue``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

import serial

from fieldrig.errors import FieldrigError
from fieldrig.pulsebox.protocol import (
    Command,
    LineSplitter,
    Notification,
    ProtocolError,
    Reply,
    format_command,
    parse_reply,
)
from fieldrig.station import Controller

log = logging.getLogger(__name__)


class PulseBoxError(FieldrigError):
    """The controller refused a command, did not answer, or the line is down."""


class BoxState(StrEnum):
    DISCONNECTED = "disconnected"
    IDLE = "idle"
    RUNNING = "running"
    ARMED = "armed"
    FIRED = "fired"
    ERROR = "error"


@dataclass(frozen=True)
class Fault:
    """One thing that went wrong, kept in :attr:`PulseBox.faults` after it clears."""

    time: float
    """``time.time()`` when it was seen."""
    kind: str
    """``line`` (serial link), ``garbage``, ``timeout``, ``box`` (a !FAULT) or ``reset``."""
    reason: str


@dataclass
class FireEvent:
    """The fire input seen by the box: pulse number and microseconds after its rising edge."""

    pulse: int
    offset_us: int
    received: float = field(default_factory=time.time)


class PulseBox:
    """The pulse controller behind a pyserial URL."""

    def __init__(self, url: str, *, timeout_s: float = 1.0, reconnect: bool = True,
                 backoff_s: tuple[float, float] = (0.1, 5.0), baudrate: int = 115200,
                 on_notification: Callable[[Notification], None] | None = None) -> None:
        self.url = url
        self.timeout_s = timeout_s
        self.reconnect = reconnect
        self.backoff_s = backoff_s
        self.baudrate = baudrate
        self.on_notification = on_notification
        self.notifications: queue.Queue[Notification] = queue.Queue(maxsize=1000)
        self.notifications_dropped = 0
        self.faults: list[Fault] = []
        self.fire_event: FireEvent | None = None
        self.last_status: dict[str, str | int] = {}
        self.pulses = 0
        """Latest pulse count the box reported (status or !COUNT)."""
        self._box_state = BoxState.IDLE
        self._error: str | None = None
        self._port: serial.SerialBase | None = None
        self._replies: queue.Queue[Reply] = queue.Queue()
        self._command_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._closing = threading.Event()
        self._connected = threading.Event()
        self._reader: threading.Thread | None = None
        self._sim: object | None = None

    @classmethod
    def from_station(cls, controller: Controller, **kwargs: object) -> PulseBox:
        return cls(controller.url, **kwargs)

    # -- state ---------------------------------------------------------------
    @property
    def state(self) -> BoxState:
        with self._state_lock:
            if self._error is not None:
                return BoxState.ERROR
            if not self._connected.is_set():
                return BoxState.DISCONNECTED
            return self._box_state

    @property
    def error(self) -> str | None:
        """Why the state is ``error`` (None otherwise)."""
        return self._error

    def _fail(self, kind: str, reason: str) -> None:
        log.warning("pulse box %s: %s", self.url, reason)
        with self._state_lock:
            self.faults.append(Fault(time.time(), kind, reason))
            if self._error is None:
                self._error = reason

    # -- connection ----------------------------------------------------------
    def open(self) -> PulseBox:
        """Open the port and start the reader; raises :class:`PulseBoxError` if it cannot."""
        if self.url.startswith("sim://"):
            from fieldrig.sim.pulsebox import SimPulseBox

            self._sim = SimPulseBox()
            self.url = self._sim.serve_tcp()
        self._port = self._open_port()
        self._connected.set()
        self._closing.clear()
        self._reader = threading.Thread(target=self._read_loop, name=f"pulsebox {self.url}", daemon=True)
        self._reader.start()
        return self

    def _open_port(self) -> serial.SerialBase:
        try:
            return serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=0.05,
                                         write_timeout=self.timeout_s)
        except (serial.SerialException, OSError, ValueError) as error:
            raise PulseBoxError(f"pulse box {self.url}: cannot open: {error}") from None

    def close(self) -> None:
        self._closing.set()
        self._connected.clear()
        if self._reader is not None:
            self._reader.join(timeout=2.0)
        if self._port is not None:
            with contextlib.suppress(Exception):
                self._port.close()
        if self._sim is not None:
            self._sim.close()

    def __enter__(self) -> PulseBox:
        return self.open()

    def __exit__(self, *_: object) -> None:
        self.close()

    def _read_loop(self) -> None:
        splitter = LineSplitter()
        while not self._closing.is_set():
            port = self._port
            try:
                data = port.read(port.in_waiting or 1) if port is not None else b""
            except (serial.SerialException, OSError) as error:
                self._line_lost(str(error))
                splitter = LineSplitter()
                continue
            for line in splitter.feed(data):
                self._dispatch(line)

    def _line_lost(self, reason: str) -> None:
        self._connected.clear()
        if self._closing.is_set():
            return
        self._fail("line", f"serial line lost: {reason}")
        with contextlib.suppress(Exception):
            self._port.close()
        self._port = None
        delay = self.backoff_s[0]
        while self.reconnect and not self._closing.wait(delay):
            try:
                self._port = self._open_port()
            except PulseBoxError as error:
                log.debug("%s", error)
                delay = min(delay * 2, self.backoff_s[1])
                continue
            self._connected.set()
            log.info("pulse box %s: reconnected", self.url)
            threading.Thread(target=self._refresh_after_reconnect, daemon=True).start()
            return
        while not self.reconnect and not self._closing.wait(0.1):
            pass

    def _refresh_after_reconnect(self) -> None:
        with contextlib.suppress(PulseBoxError):
            self.status()

    def _dispatch(self, line: str | ProtocolError) -> None:
        try:
            if isinstance(line, ProtocolError):
                raise line
            message = parse_reply(line)
        except ProtocolError as error:
            self._fail("garbage", f"garbage on the serial line: {error}")
            return
        if isinstance(message, Reply):
            self._replies.put(message)
            return
        self._note(message)

    def _note(self, note: Notification) -> None:
        if note.kind == "COUNT":
            self.pulses = int(note.fields.get("pulses", self.pulses))
        elif note.kind == "FIRE":
            self.fire_event = FireEvent(int(note.fields["pulse"]), int(note.fields["offset_us"]))
            with self._state_lock:
                self._box_state = BoxState.FIRED
        elif note.kind == "FAULT":
            self._fail("box", f"box fault {note.code.value}: {note.text}")
        elif note.kind == "BOOT" and self._box_state in (BoxState.RUNNING, BoxState.ARMED, BoxState.FIRED):
            self._fail("reset", f"box announced a boot ({note.fields}) while {self._box_state}")
        try:
            self.notifications.put_nowait(note)
        except queue.Full:
            self.notifications_dropped += 1
        if self.on_notification is not None:
            self.on_notification(note)

    # -- commands ------------------------------------------------------------
    def command(self, verb: str, **args: str | int) -> Reply:
        """Send one command and wait for its reply; ERR replies raise :class:`PulseBoxError`."""
        with self._command_lock:
            port = self._port
            if port is None or not self._connected.is_set():
                raise PulseBoxError(f"pulse box {self.url}: not connected ({self._error or 'closed'})")
            while not self._replies.empty():  # a late reply to an earlier, timed-out command
                self._replies.get_nowait()
            try:
                port.write(format_command(Command(verb, dict(args))))
            except (serial.SerialException, OSError) as error:
                raise PulseBoxError(f"pulse box {self.url}: write of {verb} failed: {error}") from None
            try:
                reply = self._replies.get(timeout=self.timeout_s)
            except queue.Empty:
                reason = f"no reply to {verb} within {self.timeout_s:g} s"
                self._fail("timeout", reason)
                raise PulseBoxError(f"pulse box {self.url}: {reason}") from None
        if not reply.ok:
            raise PulseBoxError(f"pulse box {self.url}: {verb} refused: {reply.code.value} {reply.text}")
        if reply.verb != verb.removesuffix("?"):
            raise PulseBoxError(f"pulse box {self.url}: reply to {reply.verb} while waiting for {verb}")
        return reply

    def _set_box_state(self, name: str | int) -> None:
        with self._state_lock:
            self._box_state = BoxState(str(name))

    def identify(self) -> dict[str, str | int]:
        return self.command("ID?").fields

    def status(self) -> dict[str, str | int]:
        fields = self.command("STATUS?").fields
        self.last_status = fields
        self.pulses = int(fields["pulses"])
        self._set_box_state(fields["state"])
        return fields

    def set_mode(self, role: str) -> None:
        self.command("MODE", role=role)

    def set_train(self, period_us: int, width_us: int) -> None:
        self.command("TRAIN", period_us=period_us, width_us=width_us, code="lfsr20")

    def set_led(self, hz: int) -> None:
        self.command("LED", hz=hz)

    def configure(self, controller: Controller, led_hz: float | None = None) -> None:
        """Set the station's pulse train (box idle) and the LED rate (0 = off)."""
        self.set_train(controller.pulse_period_us, controller.pulse_width_us)
        self.set_led(round(led_hz or 0))

    def start(self) -> None:
        self.command("START")
        self._set_box_state(BoxState.RUNNING)

    def stop(self) -> None:
        self.command("STOP")
        self._set_box_state(BoxState.IDLE)

    def arm(self) -> None:
        """Arm (starting the train if it is not running). Refused while in error."""
        if self._error is not None:
            raise PulseBoxError(f"pulse box {self.url}: not arming while in error: {self._error}")
        self.command("ARM")
        self.fire_event = None
        self._set_box_state(BoxState.ARMED)

    def disarm(self) -> None:
        self.command("DISARM")
        self._set_box_state(BoxState.RUNNING)

    def recover(self) -> dict[str, str | int]:
        """Acknowledge the error: clear latched box faults, re-read the box's state."""
        self.command("CLEAR")
        with self._state_lock:
            self._error = None
        return self.status()


class AsyncPulseBox:
    """:class:`PulseBox` for asyncio: calls run in worker threads, notifications on a queue."""

    def __init__(self, box: PulseBox) -> None:
        self.box = box
        self.notifications: asyncio.Queue[Notification] = asyncio.Queue(maxsize=1000)
        self._loop: asyncio.AbstractEventLoop | None = None

    async def open(self) -> AsyncPulseBox:
        self._loop = asyncio.get_running_loop()
        self.box.on_notification = self._from_thread
        await asyncio.to_thread(self.box.open)
        return self

    def _from_thread(self, note: Notification) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._put, note)

    def _put(self, note: Notification) -> None:
        try:
            self.notifications.put_nowait(note)
        except asyncio.QueueFull:
            self.box.notifications_dropped += 1

    async def call(self, method: str, *args: object) -> object:
        return await asyncio.to_thread(getattr(self.box, method), *args)

    async def close(self) -> None:
        await asyncio.to_thread(self.box.close)

    @property
    def state(self) -> BoxState:
        return self.box.state
