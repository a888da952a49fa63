"""systemd's service notification protocol (``sd_notify``), client side.

A ``Type=notify`` unit hands its service a datagram socket in ``$NOTIFY_SOCKET`` (a path,
or ``@name`` for the abstract namespace); the service sends newline-separated
``KEY=VALUE`` lines to it: ``READY=1`` once it is up, ``WATCHDOG=1`` at least every
``$WATCHDOG_USEC`` microseconds while ``WatchdogSec=`` is set, ``STOPPING=1`` as it shuts
down, ``STATUS=...`` for ``systemctl status``. Without ``$NOTIFY_SOCKET`` (a shell, a test)
every call does nothing. The protocol is one ``sendto`` per message; libsystemd is not needed.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Callable, MutableMapping

log = logging.getLogger(__name__)


def _address(value: str) -> str | bytes:
    # A leading '@' names a socket in Linux's abstract namespace (a leading NUL byte).
    return b"\0" + value[1:].encode() if value.startswith("@") else value


class Notifier:
    """Sends notifications to the service manager; inert without an address."""

    def __init__(self, address: str | None, watchdog_usec: int | None = None) -> None:
        self.address = address or None
        self.watchdog_interval_s = watchdog_usec / 1e6 if watchdog_usec else None
        """The watchdog timeout the manager enforces (None: no watchdog asked for)."""
        self._socket: socket.socket | None = None
        self._lock = threading.Lock()
        self._failed = False

    @classmethod
    def from_environment(cls, environ: MutableMapping[str, str] | None = None) -> Notifier:
        """The notifier systemd set up for this process; the variables are removed from the
        environment, so that child processes (the offline analysis) do not notify as us."""
        env = os.environ if environ is None else environ
        address = env.pop("NOTIFY_SOCKET", None)
        usec, pid = env.pop("WATCHDOG_USEC", None), env.pop("WATCHDOG_PID", None)
        watchdog = int(usec) if usec and usec.isdigit() and int(usec) > 0 else None
        if pid is not None and pid.isdigit() and int(pid) != os.getpid():
            watchdog = None  # meant for another process (we were forked or exec'd from it)
        return cls(address, watchdog)

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, **fields: object) -> bool:
        """Send ``KEY=value`` lines (keys as given, upper-cased); False when not sent."""
        if self.address is None:
            return False
        message = "\n".join(f"{key.upper()}={value}" for key, value in fields.items()).encode()
        with self._lock:
            try:
                if self._socket is None:
                    self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._socket.sendto(message, _address(self.address))
            except OSError as error:
                if not self._failed:  # once: a manager gone away is not worth a log line a ping
                    log.error("cannot notify the service manager at %s: %s", self.address, error)
                    self._failed = True
                return False
        return True

    def ready(self, status: str = "") -> bool:
        return self.notify(ready=1, **({"status": status} if status else {}))

    def stopping(self, status: str = "") -> bool:
        return self.notify(stopping=1, **({"status": status} if status else {}))

    def status(self, text: str) -> bool:
        return self.notify(status=text)

    def close(self) -> None:
        with self._lock:
            if self._socket is not None:
                self._socket.close()
                self._socket = None


class WatchdogPinger:
    """``WATCHDOG=1`` at most every ``interval_s`` (a quarter of the manager's timeout):
    call :meth:`ping` as often as the supervision loop finds the daemon healthy."""

    def __init__(self, notifier: Notifier, clock: Callable[[], float] = time.monotonic) -> None:
        self.notifier = notifier
        self.clock = clock
        timeout = notifier.watchdog_interval_s
        self.interval_s = timeout / 4 if timeout else None
        self.pings = 0
        self._last: float | None = None

    def ping(self) -> None:
        if self.interval_s is None:
            return
        now = self.clock()
        if self._last is None or now - self._last >= self.interval_s:
            if self.notifier.notify(watchdog=1):
                self.pings += 1
            self._last = now
