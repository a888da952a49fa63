"""The recorder's parts: the shared-memory ring, and the recorder process's loop driven
in-process (its clock injected) for fairness and the timer flush."""

from __future__ import annotations

import contextlib
import os

import numpy as np
import pytest

from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE, Packet
from fieldrig.live import recorder_host as host
from fieldrig.live.shm_ring import DROPPED_EVENTS, DROPPED_PACKETS, EV_HEAD, PacketRing
from fieldrig.live.shot import ShotWindow

from ._live_doubles import MemoryWriter


def packet(camera: str, t0: int, n: int, rng: np.random.Generator, span_us: int = 1000,
           triggers: int = 0) -> Packet:
    events = np.zeros(n, EVENT_DTYPE)
    events["x"], events["y"] = rng.integers(0, 1280, n), rng.integers(0, 720, n)
    events["p"] = rng.integers(0, 2, n)
    events["t"] = np.sort(rng.integers(t0, t0 + span_us, n))
    edges = np.zeros(triggers, TRIGGER_DTYPE)
    edges["t"] = np.sort(rng.integers(t0, t0 + span_us, triggers))
    edges["p"] = 1
    return Packet(camera, events, edges, t0, t0 + span_us)


@pytest.fixture
def rings():
    made: list[PacketRing] = []

    def make(camera: str, capacity_events: int, **capacities) -> PacketRing:
        made.append(PacketRing.create(camera, capacity_events, **capacities))
        return made[-1]

    yield make
    for ring in made:
        ring.close()


def test_the_ring_gives_back_every_packet_it_took_intact_across_wraps(rings):
    rng = np.random.default_rng(3)
    ring = rings("left", 1000, capacity_packets=8, capacity_triggers=20)
    accepted, refused, got_events, got_triggers = [], [], [], []
    t = 0
    for step in range(300):
        p = packet("left", t, int(rng.integers(0, 400)), rng, triggers=int(rng.integers(0, 4)))
        t += 1000
        (accepted if ring.put(p) else refused).append(p)
        if step % 3 == 2:  # the consumer takes now and then, sometimes less than is there
            for taken in ring.take(int(rng.integers(1, 900))):
                got_events.append(taken.events.copy())
                got_triggers.append(taken.triggers.copy())
            ring.release()
    for taken in ring.take(10_000):
        got_events.append(taken.events.copy())
        got_triggers.append(taken.triggers.copy())
    ring.release()
    assert ring.header[EV_HEAD] > 10 * 1000  # the event area wrapped many times
    assert refused and accepted  # both paths taken
    expected = np.concatenate([p.events for p in accepted])
    np.testing.assert_array_equal(np.concatenate(got_events), expected)
    np.testing.assert_array_equal(np.concatenate(got_triggers),
                                  np.concatenate([p.triggers for p in accepted]))
    assert ring.header[DROPPED_EVENTS] == sum(len(p.events) for p in refused)
    assert ring.header[DROPPED_PACKETS] == len(refused)
    assert ring.empty() and ring.queued_events() == 0


def test_packets_on_either_side_of_the_areas_end_come_back_whole(rings):
    """The one packet ends exactly at the end of the event area and the next starts over
    at its beginning: adjacent positions, not one slice (merged, the second was cut off)."""
    rng = np.random.default_rng(4)
    ring = rings("left", 300)
    assert ring.put(packet("left", 0, 100, rng))
    ring.take(1000)
    ring.release()
    ending, starting = packet("left", 1000, 200, rng), packet("left", 2000, 100, rng)
    assert ring.put(ending) and ring.put(starting)
    taken = ring.take(1000)
    np.testing.assert_array_equal(np.concatenate([p.events for p in taken]),
                                  np.concatenate([ending.events, starting.events]))
    assert (taken[0].t_start, taken[-1].t_end) == (1000, 3000)
    del taken  # views into the segment: gone before it is unmapped


def test_a_packet_larger_than_the_ring_is_refused_and_counted(rings):
    ring = rings("left", 100)
    assert not ring.put(packet("left", 0, 101, np.random.default_rng(0)))
    assert ring.header[DROPPED_EVENTS] == 101 and ring.empty()


def test_a_new_rings_pages_are_in_memory_before_its_first_packet(rings):
    """A page fault per 4 KiB on a ring's first pass put the sources 0.3-0.4 s behind
    schedule in a shot's first seconds at 3 x 20 M events/s: the pages come in at creation."""
    import resource

    events = 4_000_000  # 56 MB, about 13,700 pages
    big = packet("left", 0, events, np.random.default_rng(0))
    ring = rings("left", events + 1)
    other = PacketRing.attach(ring.spec)
    # This thread's faults only: other threads of the test process may be winding down.
    faults = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    assert ring.put(big)
    taken = other.take(events)  # a second mapping, as the recorder process has
    newest = max(int(p.events["t"].max()) for p in taken)
    faults = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - faults
    assert sum(len(p.events) for p in taken) == events and newest == int(big.events["t"][-1])
    del taken  # views into the segment: it cannot close under them
    other.close()
    assert faults < 1_000


def test_a_consumer_attached_by_name_sees_the_producers_packets(rings):
    rng = np.random.default_rng(1)
    ring = rings("middle", 10_000)
    other = PacketRing.attach(ring.spec)  # as the recorder process does
    try:
        sent = [packet("middle", k * 1000, 50, rng) for k in range(4)]
        for p in sent:
            assert ring.put(p)
        taken = other.take(1_000_000)
        assert len(taken) == 1  # adjacent packets come back as one run
        np.testing.assert_array_equal(taken[0].events, np.concatenate([p.events for p in sent]))
        assert (taken[0].t_start, taken[0].t_end) == (0, 4000)
        del taken  # views into the segment: gone before it is unmapped
        other.release()
        assert ring.empty()
    finally:
        other.close()


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def recording_host(station, tmp_path, rings):
    """A recorder loop in-process, a shot fired at t = 0 with a 1 s window."""
    cameras = [c.name for c in station.camera]
    progress = host.RecorderProgress.create(cameras)
    clock = FakeClock()
    sent: list = []
    recorder = host.RecorderHost({c: rings(c, 1 << 20) for c in cameras}, progress, station,
                                 sent.append, flush_interval_s=0.25, ring_margin_us=0,
                                 clock=clock, turn_events=100)
    MemoryWriter.instances.clear()
    recorder.handle(host.Arm("s1", ShotWindow(pre_trigger_ms=0, post_trigger_ms=1000)))
    recorder.handle(host.Fire("s1", tmp_path / "s1.h5", 0, {}, MemoryWriter))
    assert isinstance(sent[-1], host.Opened)
    yield recorder, clock, sent
    progress.close()


def test_one_cameras_backlog_does_not_delay_another(recording_host):
    recorder, _, _ = recording_host
    rng = np.random.default_rng(2)
    for k in range(10):  # left: ten turns' worth queued
        recorder.rings["left"].put(packet("left", k * 1000, 100, rng))
    recorder.rings["right"].put(packet("right", 0, 100, rng))
    recorder.step()
    writer = MemoryWriter.instances[-1]
    assert len(writer.camera_events("right")) == 100  # written in the first turn
    assert len(writer.camera_events("left")) == 100  # one turn's bound of the backlog
    for _ in range(9):
        recorder.step()
    assert len(writer.camera_events("left")) == 1000
    assert recorder.rings["left"].empty()


def test_the_flush_follows_the_clock_not_the_appends(recording_host):
    recorder, clock, _ = recording_host
    writer = MemoryWriter.instances[-1]
    rng = np.random.default_rng(4)
    progress = recorder.progress
    row = progress.rows["middle"]
    assert writer.flushes == 1  # at the open: the pre-trigger window (empty here) is durable
    recorder.rings["middle"].put(packet("middle", 0, 100, rng))
    clock.now += 0.1
    recorder.step()
    assert writer.flushes == 1 and np.isnan(progress.table[row, host.FLUSHED_THROUGH_US])
    clock.now += 0.2  # 0.3 s since the fire: due, though only 100 events came
    recorder.step()
    assert writer.flushes == 2
    assert progress.table[row, host.FLUSHED_THROUGH_US] == 1000
    assert progress.table[row, host.LAST_FLUSH_S] == clock.now
    assert progress.table[0, host.FLUSHES] == 2
    # Many appends within one interval: still one flush per interval.
    for k in range(1, 8):
        recorder.rings["middle"].put(packet("middle", k * 1000, 100, rng))
        clock.now += 0.03
        recorder.step()
    assert writer.flushes == 2 and progress.table[row, host.FLUSHED_THROUGH_US] == 1000
    clock.now += 0.05  # 0.26 s since the last flush
    recorder.step()
    assert writer.flushes == 3 and progress.table[row, host.FLUSHED_THROUGH_US] == 8000
    assert progress.table[row, host.FLUSHED] == progress.table[row, host.WRITTEN] == 800


def test_a_failed_write_ends_the_shot_with_the_reason(recording_host):
    recorder, _, sent = recording_host
    writer = MemoryWriter.instances[-1]
    writer.fail_after_events = 0
    recorder.rings["left"].put(packet("left", 0, 10, np.random.default_rng(5)))
    recorder.step()
    failed = [m for m in sent if isinstance(m, host.Failed)]
    closed = [m for m in sent if isinstance(m, host.Closed)]
    assert failed and "No space left" in failed[0].reason
    assert closed and "No space left" in closed[0].fault and writer.closed
    assert recorder.shot is None and recorder.rings["left"].empty()  # later data is let go


def test_with_the_daemon_gone_the_recorder_writes_what_the_rings_hold_and_leaves_the_file_open(
        station, tmp_path, rings):
    """A daemon killed mid-shot: its recorder process writes what it had been handed and
    exits, the file incomplete (as after a crash, for recovery), nothing of it lost."""
    import logging
    import multiprocessing

    from fieldrig.recording import ShotReader

    cameras = [c.name for c in station.camera]
    shared = {c: rings(c, 1 << 20) for c in cameras}
    progress = host.RecorderProgress.create(cameras)
    context = multiprocessing.get_context("spawn")
    ours, theirs = context.Pipe()
    child = context.Process(target=host.host_main, daemon=True, args=(
        theirs, [r.spec for r in shared.values()], progress.name, station, host.shot_writer,
        60.0, 0, logging.WARNING))  # no timed flush within the test
    child.start()
    theirs.close()
    try:
        assert ours.poll(120) and isinstance(ours.recv(), host.Ready)
        path = tmp_path / "s1.h5"
        ours.send(host.Arm("s1", ShotWindow(pre_trigger_ms=0, post_trigger_ms=1000)))
        ours.send(host.Fire("s1", path, 0, {}, host.shot_writer))
        assert ours.poll(60) and isinstance(ours.recv(), host.Opened)
        rng = np.random.default_rng(6)
        sent = {c: [packet(c, k * 1000, 500, rng) for k in range(20)] for c in cameras}
        for c in cameras:
            for p in sent[c]:
                assert shared[c].put(p)
        ours.close()  # the daemon is gone
        child.join(60)
        assert child.exitcode == 1
        with ShotReader(path) as shot:
            assert not shot.complete
            for c in cameras:
                np.testing.assert_array_equal(shot.events(c), np.concatenate([p.events for p in sent[c]]))
    finally:
        if child.is_alive():
            child.kill()
        progress.close()


def test_segments_left_by_a_dead_daemon_are_removed_and_a_live_ones_kept(rings):
    import subprocess
    import sys
    from multiprocessing import shared_memory

    from fieldrig.live.shm_ring import remove_stale_segments

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    left = shared_memory.SharedMemory(name=f"fieldrig-ring-{gone.pid}-0", create=True, size=64)
    left.close()
    ours = rings("left", 10)  # named after this (running) process
    try:
        assert f"fieldrig-ring-{gone.pid}-0" in remove_stale_segments()
        assert ours.spec.name.startswith(f"fieldrig-ring-{os.getpid()}-")
        PacketRing.attach(ours.spec).close()  # still there
    finally:
        with contextlib.suppress(FileNotFoundError):
            shared_memory.SharedMemory(name=f"fieldrig-ring-{gone.pid}-0").unlink()


@pytest.mark.parametrize("fire_in_shared_memory", [True, False])
def test_a_fire_read_late_loses_nothing_silently(station, tmp_path, rings, fire_in_shared_memory):
    """The Fire message comes after the cameras streamed past the pre-trigger ring's span.
    With the fire time in shared memory (as the daemon writes it) the ring keeps everything;
    without it, what the ring let go of the window is counted as dropped."""
    cameras = [c.name for c in station.camera]
    progress = host.RecorderProgress.create(cameras)
    sent: list = []
    try:
        recorder = host.RecorderHost({c: rings(c, 1 << 20) for c in cameras}, progress, station,
                                     sent.append, flush_interval_s=0.25, ring_margin_us=0)
        MemoryWriter.instances.clear()
        recorder.handle(host.Arm("s1", ShotWindow(pre_trigger_ms=2, post_trigger_ms=100)))
        fire_us = 10_000
        if fire_in_shared_memory:
            progress.table[0, host.FIRE_TIME_US] = fire_us
        rng = np.random.default_rng(7)
        sent_packets = [packet("left", k * 1000, 10, rng) for k in range(40)]  # to 40 ms
        for p in sent_packets:
            recorder.rings["left"].put(p)
            recorder.step()
        recorder.handle(host.Fire("s1", tmp_path / "s1.h5", fire_us, {}, MemoryWriter))
        writer = MemoryWriter.instances[-1]
        opened = next(m for m in sent if isinstance(m, host.Opened))
        in_window = np.concatenate([p.events for p in sent_packets])
        in_window = in_window[in_window["t"] >= fire_us - 2000]
        written = len(writer.camera_events("left"))
        if fire_in_shared_memory:
            assert written == len(in_window) and opened.dropped == {}
        else:
            assert written < len(in_window)
            assert opened.dropped["left"] >= len(in_window) - written
            assert writer.dropped == opened.dropped
    finally:
        progress.close()


def test_packets_that_come_before_the_arm_message_are_kept(station, tmp_path, rings):
    cameras = [c.name for c in station.camera]
    progress = host.RecorderProgress.create(cameras)
    try:
        recorder = host.RecorderHost({c: rings(c, 1 << 20) for c in cameras}, progress, station,
                                     lambda message: None, flush_interval_s=0.25, ring_margin_us=0)
        MemoryWriter.instances.clear()
        first = packet("left", 0, 10, np.random.default_rng(8))
        recorder.rings["left"].put(first)  # the daemon armed; its message not yet read
        recorder.step()
        recorder.handle(host.Arm("s1", ShotWindow(pre_trigger_ms=5, post_trigger_ms=10)))
        recorder.handle(host.Fire("s1", tmp_path / "s1.h5", 1000, {}, MemoryWriter))
        np.testing.assert_array_equal(MemoryWriter.instances[-1].camera_events("left"), first.events)
    finally:
        progress.close()


def test_the_rings_fit_the_room_left_in_dev_shm(monkeypatch, caplog):
    import fieldrig.live.recorder as recorder

    monkeypatch.setattr(recorder, "shm_room_bytes", lambda: 100 << 20)
    sink = recorder.RingSink(["left", "right"], 1 << 30, wanted=lambda: True,
                             on_drop=lambda packet: None)
    try:
        total = sum(r.spec.capacity_events for r in sink.rings.values()) * EVENT_DTYPE.itemsize
        assert total <= 80 << 20 and "/dev/shm has 100 MB free" in caplog.text
    finally:
        sink.release()


def test_a_close_writes_what_the_daemon_had_received_first(recording_host):
    recorder, _, sent = recording_host
    writer = MemoryWriter.instances[-1]
    rng = np.random.default_rng(9)
    queued = [packet("right", k * 1000, 50, rng) for k in range(5)]
    for p in queued:
        recorder.rings["right"].put(p)
    recorder.handle(host.Close("s1", "disarmed"))
    closed = next(m for m in sent if isinstance(m, host.Closed))
    assert closed.events == {"right": 250} and writer.closed
    np.testing.assert_array_equal(writer.camera_events("right"), np.concatenate([p.events for p in queued]))
