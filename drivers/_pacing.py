"""Wall-clock pacing shared by the sim and replay adapters."""

from __future__ import annotations

import threading
import time


class PaceClock:
    """Source time in microseconds that advances ``speed`` times faster than the wall clock.

    ``now_us()`` starts at ``origin_us`` when the clock is created; one clock is
    shared by every camera of a simulated rig so that they all see the same master time.
    """

    def __init__(self, speed: float = 1.0, origin_us: int = 0) -> None:
        if speed <= 0:
            raise ValueError(f"speed must be positive, got {speed}")
        self.speed = speed
        self.origin_us = origin_us
        self._start_ns = time.monotonic_ns()

    def now_us(self) -> int:
        return self.origin_us + int((time.monotonic_ns() - self._start_ns) / 1000 * self.speed)

    def wait_until(self, t_us: int, timeout_s: float, stop: threading.Event | None = None) -> bool:
        """Sleep until source time ``t_us`` (at most ``timeout_s``); True when it was reached."""
        remaining_s = (t_us - self.now_us()) / 1e6 / self.speed
        if remaining_s <= 0:
            return True
        delay = min(remaining_s, timeout_s)
        if stop is not None:
            stop.wait(delay)
        else:
            time.sleep(delay)
        return self.now_us() >= t_us
