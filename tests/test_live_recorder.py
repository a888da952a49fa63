"""The recorder's parts: the shared-memory ring, and the recorder process's loop driven
in-process (its clock injected) for fairness and the timer flush."""

from __future__ import annotations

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


def test_a_packet_larger_than_the_ring_is_refused_and_counted(rings):
    ring = rings("left", 100)
    assert not ring.put(packet("left", 0, 101, np.random.default_rng(0)))
    assert ring.header[DROPPED_EVENTS] == 101 and ring.empty()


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
    recorder.rings["middle"].put(packet("middle", 0, 100, rng))
    clock.now += 0.1
    recorder.step()
    assert writer.flushes == 0 and np.isnan(progress.table[row, host.FLUSHED_THROUGH_US])
    clock.now += 0.2  # 0.3 s since the fire: due, though only 100 events came
    recorder.step()
    assert writer.flushes == 1
    assert progress.table[row, host.FLUSHED_THROUGH_US] == 1000
    assert progress.table[row, host.LAST_FLUSH_S] == clock.now
    assert progress.table[0, host.FLUSHES] == 1
    # Many appends within one interval: still one flush per interval.
    for k in range(1, 8):
        recorder.rings["middle"].put(packet("middle", k * 1000, 100, rng))
        clock.now += 0.03
        recorder.step()
    assert writer.flushes == 1 and progress.table[row, host.FLUSHED_THROUGH_US] == 1000
    clock.now += 0.05  # 0.26 s since the last flush
    recorder.step()
    assert writer.flushes == 2 and progress.table[row, host.FLUSHED_THROUGH_US] == 8000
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
