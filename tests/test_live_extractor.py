"""The live extractor on the simulated blast: the front it tracks only grows."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from fieldrig import physics
from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE, Packet
from fieldrig.live.bus import PacketBus
from fieldrig.live.extractor import LiveExtractor
from fieldrig.live.rig import RigSettings
from fieldrig.live.shot import ShotMachine, ShotState, ShotWindow
from fieldrig.sim import SimConfig, SimRig

FIRE_US = 50_000
PACKET_US = 5000
# The products cloud stays (it trails the front in the d-t diagram); fewer events elsewhere.
SCENE = {"flash": False, "front_events_per_pixel": 2.0, "hot_pixels": 5, "background_hz": 0.2}


def wait_for(predicate, timeout_s=60.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.005)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def extractor(station, tmp_path):
    machine = ShotMachine(tmp_path / "audit.jsonl")
    rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                          settings=RigSettings(shots_dir=tmp_path))
    live = LiveExtractor(rig.station, rig.machine, rig.bus, rig.settings)
    live.start()
    yield live, rig
    live.stop()


def test_fed_the_whole_shot_the_live_result_is_the_offline_result(extractor, station):
    """One extraction: the live path runs measure's chain on the first events it gathered;
    with nothing skipped and every slice it read thinned read again at the close (here,
    those after the front, once the census stopped growing), its result is the offline one."""
    import numpy as np

    from fieldrig.measure.analysis import analyze

    live, rig = extractor
    sim = SimRig(station, SimConfig(**SCENE))
    sim.detonate(FIRE_US)
    rig.machine.begin("s1", ShotWindow(post_trigger_ms=60), "test", "armed")
    wait_for(lambda: getattr(live.latest(), "shot_id", None) == "s1", what="the armed shot's estimate")
    rig.machine.fire_time_us = FIRE_US
    rig.machine.transition(ShotState.TRIGGERED, "controller", "fire")
    parts, revisions = [], []
    for t0 in range(FIRE_US - 5000, FIRE_US + 60_000, PACKET_US):
        events, triggers = sim.window("middle", t0, t0 + PACKET_US)
        parts.append(events)
        rig.bus.publish(Packet("middle", events, triggers, t0, t0 + PACKET_US))
        wait_for(lambda end=t0 + PACKET_US: live._track is not None and
                 live._track.census["middle"].newest_us >= end and not live._track.dirty,
                 what=f"the estimate at {t0 + PACKET_US} us")
        revisions.append(live.tracks().revision)
    tracks = live.tracks()
    assert tracks.shot_id == "s1" and revisions == sorted(revisions)
    tracked = [s for s in tracks.cameras["middle"] if s.status == "ok"]
    assert len(tracked) > 10
    for sector in tracked:  # the whole track so far, in time order
        assert sector.t_us == sorted(sector.t_us) and len(sector.t_us) >= 5
    rig.machine.transition(ShotState.RECORDING, "recorder", "recording")
    rig.machine.transition(ShotState.FINALIZING, "recorder", "window complete")
    result = live.shot_summary("s1")
    assert result["skipped_events"] == 0 and result["not_revisited_events"] == 0
    offline = analyze(station, {"middle": np.concatenate(parts)}, detonation_hint_us=FIRE_US,
                      motion_field=False).result
    for row, expected in zip(result["velocity_at"], offline.velocity_at, strict=True):
        assert expected.velocity_mps is not None
        assert row["velocity_mps"] == pytest.approx(expected.velocity_mps, rel=1e-3), row
        assert row["count"] == pytest.approx(expected.count, abs=2)
    # A new shot starts empty: nothing of s1 under its id.
    rig.machine.transition(ShotState.IDLE, "recorder", "closed")
    rig.machine.begin("s2", ShotWindow(post_trigger_ms=60), "test", "armed")
    wait_for(lambda: getattr(live.latest(), "shot_id", None) == "s2", what="the new shot's estimate")
    assert live.latest().cameras == {} and live.tracks().cameras == {}


def test_a_shot_counts_only_the_skipped_events_of_its_window(station, tmp_path):
    import numpy as np

    from fieldrig.events import empty_triggers

    machine = ShotMachine(tmp_path / "audit.jsonl")
    rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                          settings=RigSettings(shots_dir=tmp_path))
    live = LiveExtractor(rig.station, rig.machine, rig.bus, rig.settings, queue_events=10)  # not started: the queue stays full

    def publish(*t_us: int) -> None:
        events = np.zeros(len(t_us), EVENT_DTYPE)
        events["t"] = t_us
        rig.bus.publish(Packet("middle", events, empty_triggers(), t_us[0], t_us[-1] + 1))

    publish(*range(10))
    publish(1, 2, 3)  # skipped before the shot
    machine.begin("s1", ShotWindow(post_trigger_ms=10), "test", "armed")
    machine.fire_time_us = FIRE_US
    machine.transition(ShotState.TRIGGERED, "controller", "fire")
    # Skipped before the extractor saw the fire: the flash (first 600 us), 2 in the window, 1 after.
    publish(FIRE_US + 100, FIRE_US + 700, FIRE_US + 9_000, FIRE_US + 10_000)
    live._sync_shot()
    publish(FIRE_US + 5_000, FIRE_US + 5_001)
    machine.transition(ShotState.RECORDING, "recorder", "recording")
    machine.transition(ShotState.FINALIZING, "recorder", "window complete")
    live.subscription.drain()  # what the thread would have taken: the shot ends once it has
    live._sync_shot()
    # Only the window's events count as skipped; the rest were not needed (not drops).
    assert live.stats()["skipped_events"] == 4
    assert live.stats()["not_needed_events"] == 9 - 4
    assert live.shot_summary("s1", timeout_s=0)["skipped_events"] == 4


def test_packets_that_waited_too_long_are_skipped_and_counted_in_the_shot(station, tmp_path):
    import numpy as np

    from fieldrig.events import EVENT_DTYPE, empty_triggers

    machine = ShotMachine(tmp_path / "audit.jsonl")
    rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                          settings=RigSettings(shots_dir=tmp_path, live_max_age_s=0.005))
    live = LiveExtractor(rig.station, rig.machine, rig.bus, rig.settings)  # not started: packets wait in its queue
    machine.begin("s1", ShotWindow(post_trigger_ms=10), "test", "armed")
    machine.fire_time_us = FIRE_US
    machine.transition(ShotState.TRIGGERED, "controller", "fire")
    live._sync_shot()
    for t0 in (FIRE_US + 1_000, FIRE_US + 2_000, FIRE_US + 3_000):
        events = np.zeros(5, EVENT_DTYPE)
        events["t"] = t0 + np.arange(5)
        rig.bus.publish(Packet("middle", events, empty_triggers(), t0, t0 + 1_000))
    time.sleep(0.02)  # all three are now older than 5 ms
    live.start()
    wait_for(lambda: live.latest() is not None, what="the newest packet's estimate")
    assert live.latest().cameras["middle"].t_after_fire_ms == 4.0
    machine.transition(ShotState.RECORDING, "recorder", "recording")
    machine.transition(ShotState.FINALIZING, "recorder", "window complete")
    wait_for(lambda: live.shot_summary("s1", timeout_s=0) is not None, what="the shot's live result")
    live.stop()
    assert live.stats()["skipped_events"] == 10
    assert live.shot_summary("s1", timeout_s=0)["skipped_events"] == 10


def test_a_packet_gone_stale_while_newer_ones_wait_is_left_for_them(station, tmp_path):
    import numpy as np

    from fieldrig.events import EVENT_DTYPE, empty_triggers
    from fieldrig.live.bus import Delivery

    machine = ShotMachine(tmp_path / "audit.jsonl")
    rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                          settings=RigSettings(shots_dir=tmp_path, live_max_age_s=0.005,
                                            live_max_keep_every=1))
    live = LiveExtractor(rig.station, rig.machine, rig.bus, rig.settings)  # not started: this test drives it; it may not thin, so it skips
    machine.begin("s1", ShotWindow(post_trigger_ms=10), "test", "armed")
    machine.fire_time_us = FIRE_US
    machine.transition(ShotState.TRIGGERED, "controller", "fire")
    live._sync_shot()

    def packet(t0: int) -> Packet:
        events = np.zeros(3000, EVENT_DTYPE)  # three 1 ms slices
        events["t"] = t0 + np.arange(3000)
        events["x"] = np.arange(3000) % 1280
        return Packet("middle", events, empty_triggers(), t0, t0 + 3000)

    rig.bus.publish(packet(FIRE_US + 4000))  # a newer packet waits in the queue
    live._consume(Delivery(packet(FIRE_US + 1000), time.monotonic_ns() - 50_000_000))
    assert live.stats()["skipped_events"] == 3000
    assert live.stats()["skipped_by_camera"] == {"middle": 3000}
    assert live._track.census["middle"].newest_us == FIRE_US + 4000  # taken as passed
    assert live._track.census["middle"].n == 0
    live._consume(live.subscription.get(0))
    assert live._track.census["middle"].n > 0  # the fresh one is taken


def fire(live: LiveExtractor, machine: ShotMachine) -> SimRig:
    """Arm and fire a 20 ms shot that ``live`` (not started) takes; the blast to feed it."""
    sim = SimRig(live.station, SimConfig(**SCENE))
    sim.detonate(FIRE_US)
    machine.begin("s1", ShotWindow(post_trigger_ms=20), "test", "armed")
    live._sync_shot()
    machine.fire_time_us = FIRE_US
    machine.transition(ShotState.TRIGGERED, "controller", "fire")
    live._sync_shot()
    return sim


def test_the_warm_up_compiles_every_kernel_layout_a_shot_uses(station, tmp_path):
    """A kernel first compiled (or loaded from cache) mid-shot stalls the extractor at the
    flash, when it is already furthest behind."""
    import numba

    import fieldrig.live._kernels as kernels
    from fieldrig.live.bus import Delivery

    machine = ShotMachine(tmp_path / "audit.jsonl")
    rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                          settings=RigSettings(shots_dir=tmp_path))
    live = LiveExtractor(rig.station, rig.machine, rig.bus, rig.settings)  # not started: this test drives it
    from fieldrig.measure import _extract_kernels, _fit_kernels, _stats_kernels

    dispatchers = {f"{module.__name__}.{name}": k
                   for module in (kernels, _extract_kernels, _fit_kernels, _stats_kernels)
                   for name, k in vars(module).items()
                   if isinstance(k, numba.core.registry.CPUDispatcher)}
    before = {name: len(k.signatures) for name, k in dispatchers.items()}
    sim = fire(live, machine)
    for t0 in range(FIRE_US, FIRE_US + 20_000, PACKET_US):
        events, triggers = sim.window("middle", t0, t0 + PACKET_US)
        live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + PACKET_US),
                               time.monotonic_ns()))
    live._refit(force_chain=True)
    live._finish(live._track)
    assert live._track.census["middle"].n > 0
    assert {name: len(k.signatures) for name, k in dispatchers.items()} == before


def test_thinning_reads_less_while_behind_and_everything_once_caught_up():
    from fieldrig.live.extractor import Thinning

    thinning = Thinning(max_keep_every=64, behind_s=0.005, caught_up_s=0.002)
    assert thinning.update(1_000_000, more_waiting=True) == 1
    assert thinning.update(6_000_000, more_waiting=False) == 1  # nothing newer waits
    assert [thinning.update(6_000_000, more_waiting=True) for _ in range(3)] == [2, 4, 8]
    assert thinning.update(3_000_000, more_waiting=True) == 8  # between the bounds: holds
    for _ in range(10):
        thinning.update(14_000_000, more_waiting=True)
    assert thinning.keep_every == 64
    assert thinning.update(1_000_000, more_waiting=True) == 32
    never = Thinning(max_keep_every=1, behind_s=0.005, caught_up_s=0.002)
    assert [never.update(14_000_000, more_waiting=True) for _ in range(3)] == [1, 1, 1]
    # The recording behind: read less though this slice is fresh and nothing else waits.
    yielding = Thinning(max_keep_every=64, behind_s=0.005, caught_up_s=0.002)
    assert [yielding.update(0, False, recording_behind=True) for _ in range(3)] == [2, 4, 8]
    assert yielding.update(0, False) == 4  # caught up once the recording is


def test_while_the_recording_is_behind_the_extractor_reads_thinned(station, tmp_path):
    """On 2 cores the CPU the live pass saves is the recorder's: while a lossless consumer
    (the recorder's rings) is fuller than RECORDING_BEHIND_FILL, fresh packets are read
    thinned too; what was passed over is read again at the close. The fill is looked up
    once per FILL_LOOKUP_PERIOD_S, not per packet."""
    import numpy as np

    from fieldrig.live.bus import Delivery
    from fieldrig.live.extractor import FILL_LOOKUP_PERIOD_S, RECORDING_BEHIND_FILL

    machine = ShotMachine(tmp_path / "audit.jsonl")
    bus = PacketBus()
    recording = bus.subscribe("recorder", 1_000_000, lossless=True)
    rig = SimpleNamespace(station=station, bus=bus, machine=machine,
                          settings=RigSettings(shots_dir=tmp_path))
    now_ns = [time.monotonic_ns()]
    live = LiveExtractor(rig.station, rig.machine, rig.bus, rig.settings,
                         clock_ns=lambda: now_ns[0])  # not started: this test drives it
    sim = fire(live, machine)
    t0 = FIRE_US + 8000

    def consume(k: int) -> None:  # the k-th millisecond after t0, fresh
        events, triggers = sim.window("middle", t0 + 1000 * k, t0 + 1000 * (k + 1))
        live._consume(Delivery(Packet("middle", events, triggers, t0 + 1000 * k,
                                      t0 + 1000 * (k + 1)), now_ns[0]))

    backlog = np.zeros(int(1_000_000 * RECORDING_BEHIND_FILL) + 1, EVENT_DTYPE)
    recording.put(Packet("middle", backlog, np.zeros(0, TRIGGER_DTYPE), 0, 1))
    assert bus.lossless_fill() > RECORDING_BEHIND_FILL
    consume(0)
    assert live.stats()["keep_every"] == 2 and live.stats()["thinned_events"] > 0
    recording.drain()
    assert bus.lossless_fill() == 0.0
    consume(1)  # within the lookup period: still read as if behind
    assert live.stats()["keep_every"] == 4
    now_ns[0] += int(FILL_LOOKUP_PERIOD_S * 1e9)
    consume(2)
    assert live.stats()["keep_every"] == 2  # caught up: halved towards reading everything
    consume(3)
    assert live.stats()["keep_every"] == 1


def test_a_backlog_is_read_thinned_and_what_was_passed_over_is_counted(station, tmp_path):
    from fieldrig.live.bus import Delivery

    machine = ShotMachine(tmp_path / "audit.jsonl")
    rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                          settings=RigSettings(shots_dir=tmp_path))
    now_ns = time.monotonic_ns()
    # Stopped clock: each slice has waited the same however long the machine takes to read
    # it (with the real clock, a slow slice went past the age bound and the rest was skipped).
    live = LiveExtractor(rig.station, rig.machine, rig.bus, rig.settings, clock_ns=lambda: now_ns)  # not started: this test drives it
    sim = fire(live, machine)
    t0 = FIRE_US + 8000  # the front is in view
    events, triggers = sim.window("middle", t0, t0 + PACKET_US)
    rig.bus.publish(Packet("middle", events[:0], triggers, t0 + PACKET_US, t0 + 2 * PACKET_US))
    waited_ms = 60  # within the age bound (1 s), past the thinning's 50 ms
    live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + PACKET_US),
                           now_ns - waited_ms * 1_000_000))
    stats = live.stats()
    assert stats["keep_every"] == 32  # doubled on each of the packet's five 1 ms slices
    assert stats["skipped_events"] == 0
    assert 0 < stats["thinned_events"] < len(events)
    live._refit(force_chain=True)
    live._finish(live._track)
    result = live._finished["s1"]
    assert result["thinned_events"] == stats["thinned_events"]
    assert result["keep_every_max"] == 32
    assert live._track.census["middle"].n > 0


@pytest.mark.parametrize("census_grows", [True, False])
def test_estimates_are_published_at_most_once_a_period(station, tmp_path, census_grows):
    """Per packet, chains and even publishing unchanged estimates would cost the recorder's
    CPU at rated load: packets that come within one period are published together (a
    chain period while the census grows, a publish period while the chain's input stays)."""
    from fieldrig.live.bus import Delivery
    from fieldrig.live.extractor import CHAIN_PERIOD_S, PUBLISH_PERIOD_S

    machine = ShotMachine(tmp_path / "audit.jsonl")
    now_ns = [time.monotonic_ns()]
    live = LiveExtractor(station, machine, PacketBus(), RigSettings(shots_dir=tmp_path),
                         clock_ns=lambda: now_ns[0])  # not started: this test drives it
    sim = fire(live, machine)
    period = CHAIN_PERIOD_S if census_grows else PUBLISH_PERIOD_S
    revisions = []
    for k, t0 in enumerate(range(FIRE_US + 8000, FIRE_US + 20_000, 1000)):  # 1 ms packets
        if k == 1 and not census_grows:  # from the second packet on, the same input
            live._chain_would_change = lambda track, name: False
        if k == 6:
            now_ns[0] += int(period * 1e9)  # one period later
        events, triggers = sim.window("middle", t0, t0 + 1000)
        live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + 1000), now_ns[0]))
        revisions.append(live.tracks().revision)
    first = revisions[0]
    assert revisions == [first] * 6 + [first + 1] * 6
    live._refit(force_chain=True)  # idle: what came is published at once
    assert live.tracks().revision == first + 2
    assert live.tracks().cameras["middle"] and live._track.dirty == set()


def test_after_a_long_chain_reading_goes_on_as_long_before_the_next(station, tmp_path):
    """Behind, chains back to back would leave the queue waiting behind them: after a
    chain that took longer than the chain period, the next waits as long."""
    from fieldrig.live.bus import Delivery
    from fieldrig.live.extractor import CHAIN_PERIOD_S

    machine = ShotMachine(tmp_path / "audit.jsonl")
    now_ns = [time.monotonic_ns()]
    live = LiveExtractor(station, machine, PacketBus(), RigSettings(shots_dir=tmp_path),
                         clock_ns=lambda: now_ns[0])  # not started: this test drives it
    sim = fire(live, machine)
    chain, chain_ns = live._chain, int(5 * CHAIN_PERIOD_S * 1e9)

    def slow_chain(*args, **kwargs):  # a chain that takes five chain periods
        chain(*args, **kwargs)
        now_ns[0] += chain_ns

    live._chain = slow_chain
    fits, before = [], live.fits
    for t0 in range(FIRE_US + 8000, FIRE_US + 20_000, 1000):
        events, triggers = sim.window("middle", t0, t0 + 1000)
        live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + 1000), now_ns[0]))
        fits.append(live.fits - before)
        now_ns[0] += int(CHAIN_PERIOD_S * 1e9)  # a packet every chain period
    # A chain, then five packets read before the next (by the period alone, one each).
    assert fits == [1, 1, 1, 1, 1, 2, 2, 2, 2, 2, 3, 3]


def test_the_camera_whose_slices_waited_longest_is_chained_first(station, tmp_path):
    """Chosen by how much its census grew, a camera that grew less than the others waited
    for the shot's close; chosen by its oldest slice, no camera waits behind the others."""
    from fieldrig.live.bus import Delivery

    machine = ShotMachine(tmp_path / "audit.jsonl")
    now_ns = [time.monotonic_ns()]
    live = LiveExtractor(station, machine, PacketBus(), RigSettings(shots_dir=tmp_path),
                         clock_ns=lambda: now_ns[0])  # not started: this test drives it
    sim = fire(live, machine)
    live._last_chain_end = now_ns[0]  # a chain just ended: the next waits a chain period
    t0 = FIRE_US + 8000
    # The same front seen by both (on left's sensor map): 1 ms of it for left, first, then
    # 4 ms for middle, whose census then grows more.
    for name, span_us, arrived_ms in (("left", 1000, 0), ("middle", 4000, 5)):
        events, triggers = sim.window("middle", t0, t0 + span_us)
        live._consume(Delivery(Packet(name, events, triggers, t0, t0 + span_us),
                               now_ns[0] + arrived_ms * 1_000_000))
    census = live._track.census
    assert census["middle"].n > census["left"].n > 0 and live._track.dirty == {"left", "middle"}
    chained = []
    chain = live._chain
    live._chain = lambda track, name, final=False: (chained.append(name), chain(track, name, final))
    live._refit(force_chain=True)
    assert chained == ["left"]


def test_at_the_close_what_came_is_published_before_the_revisit(station, tmp_path):
    """The close's revisit and final fits take tenths of a second: slices taken since their
    camera's last estimate are not kept waiting for them."""
    from fieldrig.live.bus import Delivery

    machine = ShotMachine(tmp_path / "audit.jsonl")
    now_ns = [time.monotonic_ns()]
    live = LiveExtractor(station, machine, PacketBus(), RigSettings(shots_dir=tmp_path),
                         clock_ns=lambda: now_ns[0])  # not started: this test drives it
    sim = fire(live, machine)
    for t0 in range(FIRE_US + 8000, FIRE_US + 12_000, 1000):  # one clock instant: one chain
        events, triggers = sim.window("middle", t0, t0 + 1000)
        live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + 1000), now_ns[0]))
    assert live._pending.get("middle")  # taken, not yet in an estimate
    seen = []
    revisit = live._revisit
    live._revisit = lambda track: (seen.append(dict(live._pending)), revisit(track))
    live._finish(live._track)
    assert seen == [{}]


def test_the_close_revisit_runs_at_a_lower_priority_than_the_extractor(station, tmp_path,
                                                                        monkeypatch):
    """At the close the cameras go on streaming and the recorder writes its last chunks:
    the revisit (up to a second of a core) must not take their CPU, so it runs on a thread
    of its own, niced, while the extractor's thread keeps its priority. Only the kernel,
    which holds no GIL: a niced thread holding it would keep the others waiting."""
    import os

    from fieldrig.live import extractor
    from fieldrig.live.bus import Delivery

    machine = ShotMachine(tmp_path / "audit.jsonl")
    live = LiveExtractor(station, machine, PacketBus(), RigSettings(shots_dir=tmp_path))
    live.thinning.update = lambda waited_ns, more_waiting, recording_behind: 16
    sim = fire(live, machine)
    for t0 in range(FIRE_US + 8000, FIRE_US + 12_000, 1000):
        events, triggers = sim.window("middle", t0, t0 + 1000)
        live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + 1000),
                               time.monotonic_ns()))
    assert live._track.census["middle"].deferred
    ran = []
    kernel = extractor.revisit_first_events

    def watched(*args):
        ran.append((threading.get_native_id(), os.getpriority(os.PRIO_PROCESS, 0)))
        return kernel(*args)

    monkeypatch.setattr(extractor, "revisit_first_events", watched)
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    live._finish(live._track)
    assert os.getpriority(os.PRIO_PROCESS, 0) == mine
    assert ran and all(tid != threading.get_native_id() for tid, _ in ran)
    assert {nice for _, nice in ran} == {min(19, mine + extractor.REVISIT_NICE)}
    assert live._finished["s1"]["revisited_events"] > 0
    live.stop()


def test_latency_samples_keep_the_newest_rows_as_a_bounded_deque_would():
    from collections import deque

    from fieldrig.live.extractor import _LatencySamples

    rng = np.random.default_rng(3)
    samples, reference = _LatencySamples(50), deque(maxlen=50)
    for size in [0, 7, 30, 13, 1, 49, 50, 120, 3, 0, 44]:
        rows = [tuple(row) for row in rng.random((size, 3))]
        samples.extend(rows)
        reference.extend(rows)
        assert sorted(map(tuple, samples.array().tolist())) == sorted(reference)
    samples.clear()
    assert samples.array().shape == (0, 3)


def test_the_latency_reports_the_wait_in_the_queue_as_its_own_part(station, tmp_path):
    """A slice's latency is the wait to be read plus the wait for the chain; the queue's
    part is reported on its own (events weighted), so a bench can tell the two apart."""
    from fieldrig.live.bus import Delivery

    machine = ShotMachine(tmp_path / "audit.jsonl")
    now_ns = [time.monotonic_ns()]
    live = LiveExtractor(station, machine, PacketBus(), RigSettings(shots_dir=tmp_path),
                         clock_ns=lambda: now_ns[0])  # not started: this test drives it
    sim = fire(live, machine)
    for t0, waited_ms in ((FIRE_US + 8000, 30), (FIRE_US + 9000, 2)):
        events, triggers = sim.window("middle", t0, t0 + 1000)
        live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + 1000),
                               now_ns[0] - waited_ms * 1_000_000))
    live._refit(force_chain=True)
    stats = live.stats()
    assert stats["latency_samples"] == 2
    assert stats["latency_queue_p99_s"] == pytest.approx(0.030)  # the slice that waited longest
    assert stats["latency_p99_s"] >= stats["latency_queue_p99_s"]


def test_a_camera_whose_census_stopped_growing_is_read_sparsely_until_it_grows(station, tmp_path):
    """Once a camera's pixels have all fired, reading every later event of theirs finds
    nothing (a 30 s window at 3 x 20 M events/s spent most of the extractor's CPU on
    that): it reads the sparsest share until a slice brings new first events again."""
    from fieldrig.events import EVENT_DTYPE, empty_triggers
    from fieldrig.live.bus import Delivery

    machine = ShotMachine(tmp_path / "audit.jsonl")
    now_ns = [time.monotonic_ns()]
    live = LiveExtractor(station, machine, PacketBus(), RigSettings(shots_dir=tmp_path),
                         clock_ns=lambda: now_ns[0])  # not started: this test drives it
    fire(live, machine)
    census = live._track.census["middle"]
    rng = np.random.default_rng(3)
    seen = np.zeros(20_000, EVENT_DTYPE)  # the same 20 k pixels in every packet
    seen["x"], seen["y"] = rng.integers(0, 1280, seen.size), rng.integers(0, 720, seen.size)
    fresh = seen.copy()  # then 20 k pixels that have not fired yet
    fresh["x"], fresh["y"] = rng.integers(0, 1280, seen.size), rng.integers(300, 420, seen.size)
    thinned = []
    for k, pixels in enumerate([seen, seen, seen, fresh, seen]):
        t0 = FIRE_US + 8000 + k * 1000
        events = pixels.copy()
        events["t"] = np.sort(rng.integers(t0, t0 + 1000, events.size))
        before = census.thinned
        live._consume(Delivery(Packet("middle", events, empty_triggers(), t0, t0 + 1000),
                               now_ns[0]))
        thinned.append(census.thinned - before)
    full, sparse = 0, seen.size - seen.size // live.thinning.max_keep_every
    # Read in full while it grows; the sparsest share once a slice added nothing; in full
    # again after a sparse read found new pixels.
    assert thinned[0] == full and thinned[1] == full
    assert thinned[2] == pytest.approx(sparse, rel=0.05) and thinned[3] == pytest.approx(sparse, rel=0.05)
    assert thinned[4] == full


def test_after_the_window_what_came_last_is_published_as_the_stream_goes_on(station, tmp_path):
    """After the window the cameras keep streaming, so the extractor is never idle until
    the shot closes: the packets it does not need still let the last slices' estimate out
    (they waited for the close's fits: 100-150 ms in the simulated shot)."""
    from fieldrig.live.bus import Delivery
    from fieldrig.live.extractor import CHAIN_PERIOD_S

    machine = ShotMachine(tmp_path / "audit.jsonl")
    now_ns = [time.monotonic_ns()]
    live = LiveExtractor(station, machine, PacketBus(), RigSettings(shots_dir=tmp_path),
                         clock_ns=lambda: now_ns[0])  # not started: this test drives it
    sim = fire(live, machine)
    end_us = live._track.end_us
    for t0 in range(end_us - 3000, end_us, 1000):  # the window's last packets, one instant
        events, triggers = sim.window("middle", t0, t0 + 1000)
        live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + 1000), now_ns[0]))
    assert live._pending.get("middle")  # taken, not yet in an estimate
    now_ns[0] += int(CHAIN_PERIOD_S * 1e9)
    events, triggers = sim.window("middle", end_us, end_us + 1000)  # past the window
    live._consume(Delivery(Packet("middle", events, triggers, end_us, end_us + 1000), now_ns[0]))
    assert not live._pending.get("middle") and live._track.dirty == set()


@pytest.mark.parametrize("keep_every", [1, 16])
def test_thinned_reading_keeps_the_velocity_in_a_noisy_scene(station, tmp_path, keep_every):
    """Read 1 event run in 16 throughout, with ten times the default background and hot
    pixels: a pixel whose first events fall between the runs read enters late or not at all."""
    from fieldrig.live.bus import Delivery

    machine = ShotMachine(tmp_path / "audit.jsonl")
    rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                          settings=RigSettings(shots_dir=tmp_path))
    live = LiveExtractor(rig.station, rig.machine, rig.bus, rig.settings)  # not started: this test drives it
    live.thinning.update = lambda waited_ns, more_waiting, recording_behind: keep_every
    sim = SimRig(station, SimConfig(flash=False, background_hz=5.0, hot_pixels=200))
    sim.detonate(FIRE_US)
    machine.begin("s1", ShotWindow(post_trigger_ms=40), "test", "armed")
    machine.fire_time_us = FIRE_US
    machine.transition(ShotState.TRIGGERED, "controller", "fire")
    live._sync_shot()
    for t0 in range(FIRE_US, FIRE_US + 40_000, 1000):
        events, triggers = sim.window("middle", t0, t0 + 1000)
        live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + 1000),
                               time.monotonic_ns()))
    live._refit(force_chain=True)
    live._finish(live._track)
    result = live._finished["s1"]
    assert (result["thinned_events"] > 0) == (keep_every > 1)
    # What was passed over was read again at the close: the result is that of reading all.
    assert result["revisited_events"] >= result["thinned_events"]
    for row in result["velocity_at"]:
        expected = float(physics.empirical_velocity(row["distance_m"], station.blast.charge_kg))
        # Measured, one camera: +0.2 to +0.3 % reading everything, +0.0 to +1.7 % thinned.
        assert row["velocity_mps"] == pytest.approx(expected, rel=0.025), row


def test_packets_past_the_fire_that_came_before_its_notice_are_taken(station, tmp_path):
    """The fire is known only after the controller's notice and the master's edges; the
    cameras have streamed past it by then. What came meanwhile is held while armed and
    taken at the fire: the same first events as with a notice on time."""
    from fieldrig.live.bus import Delivery

    def run(notice_after_us: int) -> dict:
        machine = ShotMachine(tmp_path / f"audit{notice_after_us}.jsonl")
        rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                              settings=RigSettings(shots_dir=tmp_path, live_max_age_s=60.0))
        live = LiveExtractor(rig.station, rig.machine, rig.bus, rig.settings)  # not started: this test drives it
        sim = SimRig(station, SimConfig(**SCENE))
        sim.detonate(FIRE_US)
        machine.begin("s1", ShotWindow(post_trigger_ms=20), "test", "armed")
        live._sync_shot()
        for t0 in range(FIRE_US - 2000, FIRE_US + 20_000, 1000):
            if t0 == FIRE_US + notice_after_us:
                machine.fire_time_us = FIRE_US
                machine.transition(ShotState.TRIGGERED, "controller", "fire")
                live._sync_shot()
            events, triggers = sim.window("middle", t0, t0 + 1000)
            live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + 1000),
                                   time.monotonic_ns()))
        census = live._track.census["middle"]
        return {"middle": census.n, "t": census.t[:census.n].tolist()}

    on_time, late = run(0), run(12_000)
    assert on_time["middle"] > 1000
    assert late == on_time


def test_the_hot_pixels_at_the_fire_are_those_of_the_held_pre_trigger_data(station, tmp_path):
    """Counted as the held packets come and go while armed: the pixels with more than
    ``hot_pixel_events`` events of what was held before the fire (measure's rule), whatever
    left the ring on the way and whatever of the held packets lies past the fire."""
    from fieldrig.live.bus import Delivery
    from fieldrig.measure._extract_kernels import pixel_census
    from fieldrig.measure.extract import census_state_dtype

    machine = ShotMachine(tmp_path / "audit.jsonl")
    settings = RigSettings(shots_dir=tmp_path, ring_margin_ms=30.0, live_max_age_s=60.0)
    live = LiveExtractor(station, machine, PacketBus(), settings)  # not started: this test drives it
    sim = SimRig(station, SimConfig(**{**SCENE, "hot_pixels": 400, "hot_pixel_hz": 2000.0}))
    sim.detonate(FIRE_US)
    machine.begin("s1", ShotWindow(post_trigger_ms=20), "test", "armed")
    live._sync_shot()
    held = []
    for t0 in range(FIRE_US - 100_000, FIRE_US + 3000, 1000):  # 100 ms armed: most leave the ring
        events, triggers = sim.window("middle", t0, t0 + 1000)
        live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + 1000), 0))
        held.append(events)
    machine.fire_time_us = FIRE_US
    machine.transition(ShotState.TRIGGERED, "controller", "fire")
    live._sync_shot()
    kept = live.ring_margin_us // 1000  # the ring holds the 1 ms packets ending within its span
    before = np.concatenate(held[-kept:])
    before = before[before["t"] < FIRE_US]
    polar, config = live.polars["middle"], live.config  # the offline census's own count
    state = np.empty(polar.sector.size, census_state_dtype(config.sector_count))
    want, *_ = pixel_census(before["x"], before["y"], before["t"], polar.sector, state,
                            before.size, 0, config.hot_pixel_events)
    got = live._track.census["middle"].hot
    assert 50 < int(np.count_nonzero(want)) < 1000  # hot pixels both above and below the threshold
    np.testing.assert_array_equal(got, want)


def test_what_is_held_for_the_revisit_is_bounded_and_the_rest_counted(station, tmp_path):
    """A long overload reads thinned for as long as it lasts: holding every such slice for
    the revisit grew the daemon by 12 GB over 30 s at 3 x 30 M events/s."""
    import numpy as np

    from fieldrig.live.bus import Delivery

    machine = ShotMachine(tmp_path / "audit.jsonl")
    bound = 30_000
    rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                          settings=RigSettings(shots_dir=tmp_path, live_max_revisit_events=bound))
    live = LiveExtractor(rig.station, rig.machine, rig.bus, rig.settings)  # not started: this test drives it
    live.thinning.update = lambda waited_ns, more_waiting, recording_behind: 16
    sim = fire(live, machine)
    held, packets = [], []
    for t0 in range(FIRE_US, FIRE_US + 20_000, 1000):
        events, triggers = sim.window("middle", t0, t0 + 1000)
        packets.append(events)
        live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + 1000),
                               time.monotonic_ns()))
        held.append(live._track.census["middle"].deferred_events)
    assert max(held) <= bound and held[-1] > 0
    # Copies in the extractor's own buffer: the packets' memory is free for new packets.
    deferred = [live._revisit_store.events()[start:stop]
                for start, stop in live._track.census["middle"].deferred]
    assert not any(np.shares_memory(d, e) for d in deferred for e in packets)
    everything = np.concatenate(packets).tobytes()
    assert all(d.tobytes() in everything for d in deferred)
    live._refit(force_chain=True)
    live._finish(live._track)
    result = live._finished["s1"]
    assert result["not_revisited_events"] > 0
    assert live._revisit_store.used == 0  # free for the next shot
    census = live._track.census["middle"]
    assert census.deferred == [] and census.deferred_events == 0
    assert result["revisited_events"] == held[-1]  # what was held was read again
    assert result["thinned_events"] > result["not_revisited_events"]


def test_a_census_that_did_not_grow_is_not_fitted_again(station, tmp_path):
    """Under a long overload every pixel has been seen: the chain would fit the same census
    again and again (taking the CPU the recorder needs). It runs again on new first events
    or once the outer window has moved; meanwhile the estimate's reach moves on."""
    from fieldrig.live.bus import Delivery
    from fieldrig.live.extractor import RECHAIN_OUTER_M

    machine = ShotMachine(tmp_path / "audit.jsonl")
    rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                          settings=RigSettings(shots_dir=tmp_path))
    live = LiveExtractor(rig.station, rig.machine, rig.bus, rig.settings)  # not started: this test drives it
    sim = fire(live, machine)
    t0 = FIRE_US + 8000  # the front is in view
    events, triggers = sim.window("middle", t0, t0 + 1000)

    def feed(shift_us: int) -> None:  # the same pixels again, later: no new first events
        later = events.copy()
        later["t"] += shift_us
        live._consume(Delivery(Packet("middle", later, triggers[:0], t0 + shift_us,
                                      t0 + shift_us + 1000), time.monotonic_ns()))
        live._refit(force_chain=True)

    feed(0)
    fits, first = live.fits, live.latest().cameras["middle"]
    assert first.first_events > 0
    feed(200)  # the front moves about 0.1 m meanwhile
    now = live.latest().cameras["middle"]
    assert live.fits == fits and now.first_events == first.first_events
    assert now.t_after_fire_ms == pytest.approx(first.t_after_fire_ms + 0.2)
    track = live._track
    assert abs(live.outer_window_m(track, "middle") - first.outer_window_m) < RECHAIN_OUTER_M
    feed(3000)  # the outer window has moved on: fitted again
    assert abs(live.outer_window_m(track, "middle") - first.outer_window_m) >= RECHAIN_OUTER_M
    assert live.fits == fits + 1
