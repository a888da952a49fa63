"""The packet bus: bounds, drop counters per consumer and camera, no blocking producer."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE, Packet
from fieldrig.live.bus import BusClosed, PacketBus


def packet(camera: str, n: int, t0: int = 0) -> Packet:
    events = np.zeros(n, EVENT_DTYPE)
    events["t"] = np.arange(t0, t0 + n)
    return Packet(camera, events, np.zeros(0, TRIGGER_DTYPE), t0, t0 + n)


def test_every_consumer_gets_every_packet_in_order():
    bus = PacketBus()
    a, b = bus.subscribe("a", 1000), bus.subscribe("b", 1000)
    for i in range(5):
        bus.publish(packet("cam", 10, 10 * i))
    for sub in (a, b):
        got = [sub.get(0).packet.t_start for _ in range(5)]
        assert got == [0, 10, 20, 30, 40]
        assert sub.get(0) is None
        assert sub.stats().delivered_events == 50
        assert sub.stats().dropped_events == 0


def test_full_queue_drops_and_counts_for_that_consumer_only():
    bus = PacketBus()
    slow, fast = bus.subscribe("slow", 25), bus.subscribe("fast", 1000)
    for i in range(4):
        bus.publish(packet("left" if i % 2 else "right", 10, 10 * i))
    stats = slow.stats()
    assert stats.queued_events == 20
    assert stats.dropped_events == 20 and stats.dropped_packets == 2
    assert stats.dropped_by_camera == {"right": 10, "left": 10}
    assert fast.stats().dropped_events == 0 and fast.stats().queued_events == 40
    assert bus.published_events == 40


def test_an_oversized_packet_still_passes_an_empty_queue():
    bus = PacketBus()
    sub = bus.subscribe("r", 5)
    bus.publish(packet("cam", 50))
    assert len(sub.get(0).packet.events) == 50


def test_an_age_bound_drops_stale_packets_counts_them_and_keeps_the_newest():
    bus = PacketBus()
    live = bus.subscribe("live", 1000, max_age_s=0.010)
    dropped = []
    live.on_drop = dropped.append
    old_ns = time.monotonic_ns() - 50_000_000  # 50 ms ago
    bus.publish(packet("left", 10, 0), old_ns)
    bus.publish(packet("right", 7, 10), old_ns)
    bus.publish(packet("left", 5, 20))
    assert live.get(0).packet.t_start == 20
    stats = live.stats()
    assert stats.dropped_events == 17 and stats.dropped_packets == 2
    assert stats.dropped_by_camera == {"left": 10, "right": 7}
    assert [p.t_start for p in dropped] == [0, 10]
    assert stats.queued_events == 0 and stats.delivered_events == 5
    # All stale: the newest still comes through (progress over bounds).
    bus.publish(packet("left", 3, 30), old_ns)
    bus.publish(packet("left", 4, 40), old_ns)
    assert live.get(0).packet.t_start == 40


def test_an_age_bound_needs_a_lossy_consumer():
    with pytest.raises(ValueError, match="lossy"):
        PacketBus().subscribe("recorder", 10, lossless=True, max_age_s=0.01)


def test_lossless_consumer_logs_its_drops(caplog):
    bus = PacketBus()
    bus.subscribe("recorder", 10, lossless=True)
    bus.publish(packet("cam", 10))
    bus.publish(packet("cam", 10))
    assert "recorder" in caplog.text and "10 events dropped" in caplog.text


def test_get_waits_for_a_packet_and_close_ends_the_consumer():
    bus = PacketBus()
    sub = bus.subscribe("c", 100)
    threading.Timer(0.05, bus.publish, args=(packet("cam", 3),)).start()
    assert len(sub.get(2.0).packet.events) == 3
    bus.close()
    with pytest.raises(BusClosed):
        sub.get(0.01)


def test_drain_takes_everything_queued():
    bus = PacketBus()
    sub = bus.subscribe("c", 100)
    for i in range(3):
        bus.publish(packet("cam", 2, 2 * i))
    assert [d.packet.t_start for d in sub.drain()] == [0, 2, 4]
    assert sub.stats().queued_events == 0 and sub.stats().delivered_events == 6


def test_drain_takes_at_most_what_is_asked_and_at_least_one_packet():
    bus = PacketBus()
    sub = bus.subscribe("c", 100)
    for i, n in enumerate([3, 3, 5, 2]):
        bus.publish(packet("cam", n, 10 * i))
    assert [d.packet.t_start for d in sub.drain(7)] == [0, 10]
    assert [d.packet.t_start for d in sub.drain(2)] == [20]  # larger than asked: taken alone
    assert sub.stats().queued_events == 2 and sub.stats().delivered_events == 11
    assert [d.packet.t_start for d in sub.drain(100)] == [30]


def test_names_are_unique():
    bus = PacketBus()
    bus.subscribe("c", 1)
    with pytest.raises(ValueError, match="'c'"):
        bus.subscribe("c", 1)
