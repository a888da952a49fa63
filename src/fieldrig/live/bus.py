"""The packet bus: one bounded queue per consumer, a counter for every event dropped.

Producers (one acquisition thread per camera) never block on a slow consumer: a
full queue drops the packet and counts its events against that consumer only, so
a stalled live view cannot stall the recorder. A consumer marked ``lossless``
(the recorder) gets a large bound, and every drop it suffers is logged at WARNING
and reported by :meth:`Subscription.stats`, which reaches the status endpoint,
``/metrics`` and the shot file.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

from fieldrig.events import Packet

log = logging.getLogger(__name__)

_DROP_LOG_INTERVAL_S = 1.0


@dataclass(frozen=True)
class SubscriptionStats:
    """Counters of one consumer's queue (events unless said otherwise)."""

    name: str
    delivered_events: int
    dropped_events: int
    dropped_packets: int
    queued_events: int
    max_events: int
    high_water_events: int
    dropped_by_camera: dict[str, int]


class Delivery(NamedTuple):
    """A packet and when it arrived at the rig (``time.monotonic_ns()`` as its camera's
    read returned, else as it was published), for latency accounting."""

    packet: Packet
    arrived_ns: int


class BusClosed(Exception):
    """Raised by :meth:`Subscription.get` once the bus is closed and the queue is empty."""


class Subscription:
    """One consumer's bounded queue of packets."""

    def __init__(self, name: str, max_events: int, lossless: bool = False) -> None:
        if max_events <= 0:
            raise ValueError(f"subscription {name!r}: max_events must be positive")
        self.name = name
        self.max_events = max_events
        self.lossless = lossless
        self._queue: deque[Delivery] = deque()
        self._cond = threading.Condition()
        self._queued = 0
        self._high_water = 0
        self._delivered = 0
        self._dropped = 0
        self._dropped_packets = 0
        self._dropped_by_camera: dict[str, int] = {}
        self._closed = False
        self._last_drop_log = 0.0
        self.on_drop: Callable[[Packet], None] | None = None
        """Called (from the producer's thread) with each packet dropped here."""

    def put(self, packet: Packet, arrived_ns: int | None = None) -> bool:
        """Queue ``packet``; False (and counted) when the queue has no room for it."""
        n = len(packet.events)
        with self._cond:
            if self._closed:
                return False
            # An empty queue always takes one packet, however large: progress over bounds.
            dropped = bool(self._queue) and self._queued + n > self.max_events
            if dropped:
                self._dropped += n
                self._dropped_packets += 1
                self._dropped_by_camera[packet.camera] = self._dropped_by_camera.get(packet.camera, 0) + n
                self._log_drop()
            else:
                self._queue.append(Delivery(packet, arrived_ns or time.monotonic_ns()))
                self._queued += n
                self._high_water = max(self._high_water, self._queued)
                self._cond.notify()
        if dropped and self.on_drop is not None:
            self.on_drop(packet)
        return not dropped

    def _log_drop(self) -> None:
        now = time.monotonic()
        if self.lossless and now - self._last_drop_log >= _DROP_LOG_INTERVAL_S:
            self._last_drop_log = now
            log.warning("bus consumer %r is full: %d events dropped so far (by camera: %s)",
                        self.name, self._dropped, self._dropped_by_camera)

    def get(self, timeout_s: float | None = None) -> Delivery | None:
        """The oldest packet; None after ``timeout_s``; :class:`BusClosed` once closed and drained."""
        with self._cond:
            if not self._queue and not self._closed:
                self._cond.wait(timeout_s)
            if self._queue:
                delivery = self._queue.popleft()
                self._queued -= len(delivery.packet.events)
                self._delivered += len(delivery.packet.events)
                return delivery
            if self._closed:
                raise BusClosed(self.name)
            return None

    def queued(self) -> int:
        """Packets waiting now (no lock: a consumer's hint of whether it is behind)."""
        return len(self._queue)

    def drain(self) -> list[Delivery]:
        """Everything queued now, oldest first (for consumers that batch their work)."""
        with self._cond:
            deliveries = list(self._queue)
            self._queue.clear()
            self._delivered += self._queued
            self._queued = 0
            return deliveries

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def stats(self) -> SubscriptionStats:
        with self._cond:
            return SubscriptionStats(self.name, self._delivered, self._dropped, self._dropped_packets,
                                     self._queued, self.max_events, self._high_water,
                                     dict(self._dropped_by_camera))


class PacketBus:
    """Fans every published packet out to every subscription, never blocking the producer."""

    def __init__(self) -> None:
        self._subscriptions: list[Subscription] = []
        self._lock = threading.Lock()
        self.published_events = 0
        self.published_packets = 0

    def subscribe(self, name: str, max_events: int, lossless: bool = False) -> Subscription:
        subscription = Subscription(name, max_events, lossless)
        with self._lock:
            if any(s.name == name for s in self._subscriptions):
                raise ValueError(f"bus already has a consumer named {name!r}")
            self._subscriptions = [*self._subscriptions, subscription]
        return subscription

    def unsubscribe(self, subscription: Subscription) -> None:
        subscription.close()
        with self._lock:
            self._subscriptions = [s for s in self._subscriptions if s is not subscription]

    def publish(self, packet: Packet, arrived_ns: int | None = None) -> None:
        now = arrived_ns or time.monotonic_ns()
        with self._lock:
            subscriptions = self._subscriptions
            self.published_events += len(packet.events)
            self.published_packets += 1
        for subscription in subscriptions:
            subscription.put(packet, now)

    def close(self) -> None:
        with self._lock:
            subscriptions = self._subscriptions
        for subscription in subscriptions:
            subscription.close()

    def stats(self) -> list[SubscriptionStats]:
        with self._lock:
            subscriptions = self._subscriptions
        return [s.stats() for s in subscriptions]
