"""The packet bus: one bounded queue per consumer, a counter for every event dropped.

Producers (one acquisition thread per camera) never block on a slow consumer: a
full queue drops the packet and counts its events against that consumer only, so
a stalled live view cannot stall the recorder. A lossy consumer may also bound the
age of what it gets (``max_age_s``): a live view wants the newest data, so packets
that waited longer are dropped as it asks for the next one, and counted the same
way. A consumer marked ``lossless``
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
from typing import NamedTuple, Protocol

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

    def __init__(self, name: str, max_events: int, lossless: bool = False,
                 max_age_s: float | None = None) -> None:
        if max_events <= 0:
            raise ValueError(f"subscription {name!r}: max_events must be positive")
        if max_age_s is not None and (lossless or max_age_s <= 0):
            raise ValueError(f"subscription {name!r}: max_age_s needs a lossy consumer and a "
                             "positive age")
        self.name = name
        self.max_age_ns = None if max_age_s is None else int(max_age_s * 1e9)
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
        """Called with each packet dropped here: from the producer's thread when the queue is
        full, from the consumer's for a packet older than ``max_age_s``."""

    def put(self, packet: Packet, arrived_ns: int | None = None) -> bool:
        """Queue ``packet``; False (and counted) when the queue has no room for it."""
        n = len(packet.events)
        with self._cond:
            if self._closed:
                return False
            # An empty queue always takes one packet, however large: progress over bounds.
            dropped = bool(self._queue) and self._queued + n > self.max_events
            if dropped:
                self._count_drop(packet)
            else:
                self._queue.append(Delivery(packet, arrived_ns or time.monotonic_ns()))
                self._queued += n
                self._high_water = max(self._high_water, self._queued)
                self._cond.notify()
        if dropped and self.on_drop is not None:
            self.on_drop(packet)
        return not dropped

    def _count_drop(self, packet: Packet) -> None:
        n = len(packet.events)
        self._dropped += n
        self._dropped_packets += 1
        self._dropped_by_camera[packet.camera] = self._dropped_by_camera.get(packet.camera, 0) + n
        self._log_drop()

    def _log_drop(self) -> None:
        now = time.monotonic()
        if self.lossless and now - self._last_drop_log >= _DROP_LOG_INTERVAL_S:
            self._last_drop_log = now
            log.warning("bus consumer %r is full: %d events dropped so far (by camera: %s)",
                        self.name, self._dropped, self._dropped_by_camera)

    def get(self, timeout_s: float | None = None) -> Delivery | None:
        """The oldest packet (younger than ``max_age_s``, when set); None after ``timeout_s``;
        :class:`BusClosed` once closed and drained."""
        with self._cond:
            if not self._queue and not self._closed:
                self._cond.wait(timeout_s)
            stale = self._drop_stale()
            delivery = self._queue.popleft() if self._queue else None
            if delivery is not None:
                self._queued -= len(delivery.packet.events)
                self._delivered += len(delivery.packet.events)
            closed = self._closed
        if self.on_drop is not None:
            for packet in stale:
                self.on_drop(packet)
        if delivery is None and closed:
            raise BusClosed(self.name)
        return delivery

    def _drop_stale(self) -> list[Packet]:
        """(Lock held) drop the packets older than ``max_age_s``, keeping the newest one
        (progress, as in :meth:`put`)."""
        stale: list[Packet] = []
        if self.max_age_ns is None:
            return stale
        oldest_ns = time.monotonic_ns() - self.max_age_ns
        while len(self._queue) > 1 and self._queue[0].arrived_ns < oldest_ns:
            packet = self._queue.popleft().packet
            self._queued -= len(packet.events)
            self._count_drop(packet)
            stale.append(packet)
        return stale

    def queued(self) -> int:
        """Packets waiting now (no lock: a consumer's hint of whether it is behind)."""
        return len(self._queue)

    def fill(self) -> float:
        """The share of the bound that waits now (no lock: a hint)."""
        return self._queued / self.max_events

    def drain(self, max_events: int | None = None) -> list[Delivery]:
        """What is queued now, oldest first, up to ``max_events`` (at least one packet, if
        any): for consumers that batch their work."""
        with self._cond:
            if max_events is None or self._queued <= max_events:
                deliveries = list(self._queue)
                self._queue.clear()
            else:
                deliveries, taken = [], 0
                while self._queue and (not deliveries or
                                       taken + len(self._queue[0].packet.events) <= max_events):
                    deliveries.append(self._queue.popleft())
                    taken += len(deliveries[-1].packet.events)
            n = sum(len(d.packet.events) for d in deliveries)
            self._delivered += n
            self._queued -= n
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


class Consumer(Protocol):
    """What the bus needs of a consumer: a :class:`Subscription`, or another queue (the
    recorder's shared-memory rings, fieldrig.live.recorder.RingSink)."""

    name: str
    lossless: bool

    def put(self, packet: Packet, arrived_ns: int | None = None) -> bool: ...
    def close(self) -> None: ...
    def stats(self) -> SubscriptionStats: ...
    def fill(self) -> float: ...


class PacketBus:
    """Fans every published packet out to every consumer, never blocking the producer."""

    def __init__(self) -> None:
        self._subscriptions: list[Consumer] = []
        self._lock = threading.Lock()
        self.published_events = 0
        self.published_packets = 0

    def subscribe(self, name: str, max_events: int, lossless: bool = False,
                  max_age_s: float | None = None) -> Subscription:
        subscription = Subscription(name, max_events, lossless, max_age_s)
        self.attach(subscription)
        return subscription

    def attach(self, consumer: Consumer) -> None:
        """Add a consumer made elsewhere; its name must be new on this bus."""
        with self._lock:
            if any(s.name == consumer.name for s in self._subscriptions):
                raise ValueError(f"bus already has a consumer named {consumer.name!r}")
            self._subscriptions = [*self._subscriptions, consumer]

    def unsubscribe(self, subscription: Consumer) -> None:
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

    def lossless_fill(self) -> float:
        """The fullest lossless consumer's share of its bound now (0 with none): how far the
        recording is behind, for consumers that can do with less to give it the CPU."""
        return max((s.fill() for s in self._subscriptions if s.lossless), default=0.0)
