"""The simulated pulse controller: the box's firmware behaviour behind a pty or a TCP port.

It speaks the protocol of docs/pulsebox.md byte for byte (parsing with
fieldrig.pulsebox.protocol), keeps the box's state (idle, running, armed, fired),
counts pulses from its own clock and sends the notifications a real box sends.
The simulated rig listens through :class:`PulseBoxHooks` (train parameters,
train start and stop, LED rate, fire), so arming the simulated box drives the
simulated cameras' trigger inputs and the LED exactly as the real box drives
coax lines. Faults are injected with :meth:`SimPulseBox.drop_line`,
:meth:`SimPulseBox.send_garbage`, :meth:`SimPulseBox.mute` and
:meth:`SimPulseBox.raise_fault`.

Transports (both at once if wanted):
- :meth:`SimPulseBox.serve_pty`: a pseudo-terminal; the host opens its path (or a
  stable symlink, like udev's ``/dev/serial/by-id``) as a serial port;
- :meth:`SimPulseBox.serve_tcp`: ``socket://127.0.0.1:PORT`` for pyserial.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import socket
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from fieldrig.pulsebox.protocol import (
    PROTOCOL_VERSION,
    Command,
    ErrorCode,
    FaultCode,
    LineSplitter,
    Notification,
    ProtocolError,
    Reply,
    format_notification,
    format_reply,
    parse_command,
)

if TYPE_CHECKING:
    from fieldrig.sim.rig import SimRig

log = logging.getLogger(__name__)

FIRMWARE = "sim-1.0.0"
OUTPUTS = 4
"""Trigger outputs on the simulated box (one per camera, like the hardware)."""


class PulseBoxHooks(Protocol):
    """What the simulated rig hears from the box. Times are box microseconds since START."""

    def train_started(self, period_us: int, width_us: int) -> None: ...
    def train_stopped(self, pulses: int) -> None: ...
    def led_changed(self, hz: int) -> None: ...
    def fired(self, pulse: int, offset_us: int, t_box_us: int) -> None: ...


class NoHooks:
    """Hooks that do nothing: a box with nothing plugged in."""

    def train_started(self, period_us: int, width_us: int) -> None:
        pass

    def train_stopped(self, pulses: int) -> None:
        pass

    def led_changed(self, hz: int) -> None:
        pass

    def fired(self, pulse: int, offset_us: int, t_box_us: int) -> None:
        pass


class RigHooks(NoHooks):
    """Hooks onto a :class:`fieldrig.sim.rig.SimRig`: fire -> ``rig.detonate``.

    The simulated box's clock is the master's (no drift between them), and its
    pulse 0 is at the rig's ``pulse_epoch_us``, so box time maps to master time by
    that shift.
    """

    def __init__(self, rig: SimRig) -> None:
        self.rig = rig

    def fired(self, pulse: int, offset_us: int, t_box_us: int) -> None:
        self.rig.detonate(self.rig.config.pulse_epoch_us + t_box_us)


class _Link:
    """One host connection: how to write to it and how to cut it."""

    def __init__(self, write: Callable[[bytes], None], close: Callable[[], None]) -> None:
        self.write = write
        self.close = close


class SimPulseBox:
    """The box: state machine, pulse clock, notifications, fault injection."""

    def __init__(self, hooks: PulseBoxHooks | None = None, *, serial: str = "SIM0001",
                 count_every: int = 1000, clock: Callable[[], float] = time.monotonic) -> None:
        self.hooks: PulseBoxHooks = hooks or NoHooks()
        self.serial = serial
        self.count_every = count_every
        """Send ``!COUNT`` every this many pulses."""
        self._clock = clock
        self._lock = threading.RLock()
        self.role = "master"
        self.period_us = 1000
        self.width_us = 100
        self.led_hz = 0
        self.state = "idle"
        self._started_at: float | None = None
        self._stopped_pulses = 0
        self._fire: tuple[int, int] | None = None
        self.fault: FaultCode | None = None
        self.commands_seen: list[str] = []
        self._links: list[_Link] = []
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._next_count = count_every
        self._pty_link: Path | None = None
        self._booted = False
        self.muted = False
        self._start_thread(self._ticker, "pulsebox-ticker")

    # -- the box's behaviour -------------------------------------------------
    def pulses(self) -> int:
        """Pulses sent since START (the number of the next pulse)."""
        with self._lock:
            if self._started_at is None:
                return self._stopped_pulses
            elapsed_us = (self._clock() - self._started_at) * 1e6
            return int(elapsed_us // self.period_us) + 1

    def handle_line(self, line: str) -> Reply:
        """One command line in, its reply out (what the firmware's main loop does)."""
        with self._lock:
            self.commands_seen.append(line)
            try:
                command = parse_command(line)
            except ProtocolError as error:
                return Reply(ok=False, code=error.code, text=str(error))
            return self._execute(command)

    def _execute(self, command: Command) -> Reply:
        verb, args = command.verb, command.args
        ok = lambda **fields: Reply(ok=True, verb=verb.removesuffix("?"), fields=fields)  # noqa: E731
        if verb == "ID?":
            return ok(model="fieldrig-pulsebox", fw=FIRMWARE, proto=PROTOCOL_VERSION,
                      serial=self.serial, outputs=OUTPUTS)
        if verb == "STATUS?":
            return ok(**self.status_fields())
        if verb == "CLEAR":
            self.fault = None
            return ok()
        if verb in ("MODE", "TRAIN") and self.state != "idle":
            return Reply(ok=False, code=ErrorCode.STATE, text=f"{verb} needs state idle, box is {self.state}")
        if verb == "MODE":
            self.role = str(args["role"])
            return ok(role=self.role)
        if verb == "TRAIN":
            self.period_us, self.width_us = int(args["period_us"]), int(args["width_us"])
            return ok(period_us=self.period_us, width_us=self.width_us, code="lfsr20")
        if verb == "LED":
            self.led_hz = int(args["hz"])
            self.hooks.led_changed(self.led_hz)
            return ok(hz=self.led_hz)
        if verb == "START":
            self._start_train()
            return ok(pulse=0)
        if verb == "STOP":
            pulses = self._stop_train()
            return ok(pulses=pulses)
        if verb == "ARM":
            if self.fault is not None:
                return Reply(ok=False, code=ErrorCode.FAULT, text=f"fault {self.fault.value} latched; CLEAR first")
            if self.state in ("armed", "fired"):
                return Reply(ok=False, code=ErrorCode.STATE, text=f"already {self.state}")
            self._start_train()
            self.state = "armed"
            self._fire = None
            return ok(pulse=self.pulses())
        if verb == "DISARM":
            if self.state not in ("armed", "fired"):
                return Reply(ok=False, code=ErrorCode.STATE, text=f"not armed (box is {self.state})")
            self.state = "running"
            return ok(pulses=self.pulses())
        raise AssertionError(f"parse_command accepted {verb} but the box has no handler")

    def _start_train(self) -> None:
        if self._started_at is None:
            self._started_at = self._clock()
            self._next_count = self.count_every
            self.state = "running"
            self.hooks.train_started(self.period_us, self.width_us)

    def _stop_train(self) -> int:
        pulses = self.pulses()
        self._started_at = None
        self._stopped_pulses = pulses
        self.state = "idle"
        self.hooks.train_stopped(pulses)
        return pulses

    def status_fields(self) -> dict[str, str | int]:
        with self._lock:
            fire = self._fire
            return {"state": self.state, "role": self.role, "period_us": self.period_us,
                    "width_us": self.width_us, "led_hz": self.led_hz, "pulses": self.pulses(),
                    "fire_pulse": fire[0] if fire else -1,
                    "fault": self.fault.value if self.fault else "none"}

    def fire(self) -> bool:
        """The range's firing system pulls the fire input. Returns whether the box was armed."""
        with self._lock:
            if self.state != "armed" or self._started_at is None:
                log.info("fire input seen while %s: ignored", self.state)
                return False
            t_box_us = int((self._clock() - self._started_at) * 1e6)
            pulse, offset_us = divmod(t_box_us, self.period_us)
            self._fire = (pulse, offset_us)
            self.state = "fired"
        self._notify(Notification("FIRE", {"pulse": pulse, "offset_us": offset_us}))
        self.hooks.fired(pulse, offset_us, t_box_us)
        return True

    # -- fault injection -----------------------------------------------------
    def raise_fault(self, code: FaultCode, text: str = "") -> None:
        """Latch a fault and tell the host, as the firmware does when it detects one."""
        with self._lock:
            self.fault = code
        self._notify(Notification("FAULT", code=code, text=text or code.name.lower()))

    def send_garbage(self, data: bytes) -> None:
        """Write raw bytes to every host link (noise, a baud-rate mismatch, a reset)."""
        for link in list(self._links):
            link.write(data)

    def mute(self, muted: bool = True) -> None:
        """A hung firmware: commands are read but never answered."""
        self.muted = muted

    def drop_line(self) -> None:
        """Cut every host link, as pulling the USB cable does. The box keeps running.

        A TCP host can connect again at once; a pty is replaced by a new one behind
        the same symlink (as udev re-creates ``/dev/serial/by-id/...`` on replug).
        """
        for link in list(self._links):
            link.close()

    # -- transports ----------------------------------------------------------
    def serve_tcp(self, port: int = 0) -> str:
        """Listen on 127.0.0.1; returns the pyserial URL ``socket://127.0.0.1:PORT``."""
        server = socket.create_server(("127.0.0.1", port))
        server.settimeout(0.1)
        self._start_thread(lambda: self._accept_loop(server), "pulsebox-tcp")
        return f"socket://127.0.0.1:{server.getsockname()[1]}"

    def _accept_loop(self, server: socket.socket) -> None:
        with server:
            while not self._stop.is_set():
                try:
                    conn, _ = server.accept()
                except TimeoutError:
                    continue
                conn.settimeout(0.1)
                self._serve_socket(conn)

    def _serve_socket(self, conn: socket.socket) -> None:
        closed = threading.Event()

        def write(data: bytes) -> None:
            with contextlib.suppress(OSError):
                conn.sendall(data)

        def close() -> None:
            closed.set()
            with contextlib.suppress(OSError):
                conn.shutdown(socket.SHUT_RDWR)

        link = _Link(write, close)
        self._attach(link)
        splitter = LineSplitter()
        try:
            while not (self._stop.is_set() or closed.is_set()):
                try:
                    data = conn.recv(4096)
                except TimeoutError:
                    continue
                except OSError:
                    break
                if not data:
                    break
                self._receive(link, splitter, data)
        finally:
            self._detach(link)
            conn.close()

    def serve_pty(self, link_path: str | Path | None = None) -> str:
        """Open a pty; returns the path the host opens (``link_path`` if given, a symlink)."""
        if link_path is not None:
            self._pty_link = Path(link_path)
        path = self._open_pty()
        return str(self._pty_link) if self._pty_link else path

    def _open_pty(self) -> str:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo or line discipline before the host configures it
        name = os.ttyname(slave)
        if self._pty_link is not None:
            tmp = self._pty_link.with_name(self._pty_link.name + ".new")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(name)
            tmp.replace(self._pty_link)
        self._start_thread(lambda: self._serve_pty(master, slave), "pulsebox-pty")
        return name

    def _serve_pty(self, master: int, slave: int) -> None:
        closed = threading.Event()
        write_lock = threading.Lock()

        def write(data: bytes) -> None:
            with write_lock, contextlib.suppress(OSError):
                os.write(master, data)

        def close() -> None:
            closed.set()

        link = _Link(write, close)
        self._attach(link)
        splitter = LineSplitter()
        try:
            while not (self._stop.is_set() or closed.is_set()):
                ready, _, _ = select.select([master], [], [], 0.05)
                if not ready:
                    continue
                try:
                    data = os.read(master, 4096)
                except OSError:  # the host closed its side; keep serving for a reopen
                    time.sleep(0.05)
                    continue
                self._receive(link, splitter, data)
        finally:
            self._detach(link)
            os.close(master)
            os.close(slave)
        if closed.is_set() and not self._stop.is_set():
            time.sleep(0.2)  # the cable is out for a moment, then plugged back in
            self._open_pty()

    def _attach(self, link: _Link) -> None:
        with self._lock:
            self._links.append(link)
            first = not self._booted
            self._booted = True
        if first:  # power-on: the first host to connect hears the box boot
            link.write(format_notification(Notification("BOOT", {"fw": FIRMWARE, "proto": PROTOCOL_VERSION})))

    def _detach(self, link: _Link) -> None:
        with self._lock, contextlib.suppress(ValueError):
            self._links.remove(link)

    def _receive(self, link: _Link, splitter: LineSplitter, data: bytes) -> None:
        for line in splitter.feed(data):
            if self.muted:
                continue
            if isinstance(line, ProtocolError):
                reply = Reply(ok=False, code=ErrorCode.SYNTAX, text=str(line))
            else:
                reply = self.handle_line(line)
            link.write(format_reply(reply))

    def _notify(self, note: Notification) -> None:
        data = format_notification(note)
        for link in list(self._links):
            link.write(data)

    def _ticker(self) -> None:
        while not self._stop.wait(0.02):
            with self._lock:
                due = self._started_at is not None and self.pulses() >= self._next_count
                if due:
                    count = self._next_count
                    self._next_count += self.count_every
            if due:
                self._notify(Notification("COUNT", {"pulses": count}))

    def _start_thread(self, target: Callable[[], None], name: str) -> None:
        thread = threading.Thread(target=target, name=name, daemon=True)
        thread.start()
        self._threads.append(thread)

    def close(self) -> None:
        """Stop serving and cut every link."""
        self._stop.set()
        self.drop_line()
        for thread in self._threads:
            thread.join(timeout=1.0)
        if self._pty_link is not None:
            self._pty_link.unlink(missing_ok=True)

    def __enter__(self) -> SimPulseBox:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()
