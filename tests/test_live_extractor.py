"""The live extractor on the simulated blast: the front it tracks only grows."""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from fieldrig import physics
from fieldrig.events import Packet
from fieldrig.live.bus import PacketBus
from fieldrig.live.extractor import FrontState, LiveExtractor
from fieldrig.live.rig import RigSettings
from fieldrig.live.shot import ShotMachine, ShotState, ShotWindow
from fieldrig.sim import SimConfig, SimRig

FIRE_US = 50_000
PACKET_US = 5000
# The products cloud stays (it is what the leading edge fell back to); fewer events elsewhere.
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
    live = LiveExtractor(rig)
    live.start()
    yield live, rig
    live.stop()


def test_estimate_after_the_front_left_the_frame_holds_its_last_valid_value(extractor, station):
    live, rig = extractor
    sim = SimRig(station, SimConfig(**SCENE))
    sim.detonate(FIRE_US)
    rig.machine.begin("s1", ShotWindow(post_trigger_ms=80), "test", "armed")
    rig.machine.fire_time_us = FIRE_US
    rig.machine.transition(ShotState.TRIGGERED, "controller", "fire")
    seen = []
    for t0 in range(FIRE_US, FIRE_US + 80_000, PACKET_US):
        events, triggers = sim.window("middle", t0, t0 + PACKET_US)
        rig.bus.publish(Packet("middle", events, triggers, t0, t0 + PACKET_US))

        def caught_up(end=t0 + PACKET_US) -> bool:
            latest = live.latest()
            return latest is not None and \
                latest["cameras"]["middle"]["t_after_fire_ms"] == (end - FIRE_US) / 1000
        wait_for(caught_up, what=f"the estimate at {t0 + PACKET_US} us")
        seen.append(live.latest()["cameras"]["middle"])
    # The default scene's front leaves the middle camera's view near 14 m, ~36 ms after fire.
    gone = [c for c in seen if c["t_after_fire_ms"] >= 45]
    assert gone and all(c["front"] == FrontState.LEFT_VIEW for c in gone)
    reached = max(c["radius_m"] for c in seen if c["radius_m"] is not None)
    assert reached > 12.0
    for camera in gone:
        assert camera["radius_m"] >= reached
        expected = float(physics.empirical_velocity(camera["radius_m"], station.blast.charge_kg))
        assert camera["velocity_mps"] == pytest.approx(expected, rel=0.03)
        assert camera["sectors_left_view"] > 0


def test_a_shot_counts_only_the_skipped_events_of_its_window(station, tmp_path):
    import numpy as np

    from fieldrig.events import EVENT_DTYPE, empty_triggers

    machine = ShotMachine(tmp_path / "audit.jsonl")
    rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                          settings=RigSettings(shots_dir=tmp_path))
    live = LiveExtractor(rig, queue_events=10)  # not started: the queue stays full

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
    live._sync_shot()
    assert live.stats()["skipped_events"] == 9  # since start
    assert live.shot_summary("s1", timeout_s=0)["skipped_events"] == 4


def test_packets_that_waited_too_long_are_skipped_and_counted_in_the_shot(station, tmp_path):
    import numpy as np

    from fieldrig.events import EVENT_DTYPE, empty_triggers

    machine = ShotMachine(tmp_path / "audit.jsonl")
    rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                          settings=RigSettings(shots_dir=tmp_path, live_max_age_s=0.005))
    live = LiveExtractor(rig)  # not started: packets wait in its queue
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
    assert live.latest()["cameras"]["middle"]["t_after_fire_ms"] == 4.0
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
                          settings=RigSettings(shots_dir=tmp_path, live_max_age_s=0.005))
    live = LiveExtractor(rig)  # not started: this test drives it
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
    assert live._track.newest_us["middle"] == FIRE_US + 4000  # its columns count as done
    assert live._track.events["middle"] == 0
    live._consume(live.subscription.get(0))
    assert live._track.events["middle"] > 0  # the fresh one is taken


def fire(live: LiveExtractor, machine: ShotMachine) -> SimRig:
    """Arm and fire a 20 ms shot that ``live`` (not started) takes; the blast to feed it."""
    sim = SimRig(live.rig.station, SimConfig(**SCENE))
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
    live = LiveExtractor(rig)  # not started: this test drives it
    dispatchers = {name: k for name, k in vars(kernels).items()
                   if isinstance(k, numba.core.registry.CPUDispatcher)}
    before = {name: len(k.signatures) for name, k in dispatchers.items()}
    sim = fire(live, machine)
    for t0 in range(FIRE_US, FIRE_US + 20_000, PACKET_US):
        events, triggers = sim.window("middle", t0, t0 + PACKET_US)
        live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + PACKET_US),
                               time.monotonic_ns()))
    live._refit(force=True)
    assert live._track.events["middle"] > 0
    assert {name: len(k.signatures) for name, k in dispatchers.items()} == before


def test_thinning_reads_less_while_behind_and_everything_once_caught_up():
    from fieldrig.live.extractor import Thinning

    thinning = Thinning(max_age_ns=15_000_000, max_keep_every=64)
    assert thinning.update(1_000_000, more_waiting=True) == 1
    assert thinning.update(6_000_000, more_waiting=False) == 1  # nothing newer waits
    assert [thinning.update(6_000_000, more_waiting=True) for _ in range(3)] == [2, 4, 8]
    assert thinning.update(3_000_000, more_waiting=True) == 8  # between the bounds: holds
    for _ in range(10):
        thinning.update(14_000_000, more_waiting=True)
    assert thinning.keep_every == 64
    assert thinning.update(1_000_000, more_waiting=True) == 32
    never = Thinning(max_age_ns=15_000_000, max_keep_every=1)
    assert [never.update(14_000_000, more_waiting=True) for _ in range(3)] == [1, 1, 1]


def test_a_backlog_is_read_thinned_and_what_was_passed_over_is_counted(station, tmp_path):
    from fieldrig.live.bus import Delivery

    machine = ShotMachine(tmp_path / "audit.jsonl")
    rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                          settings=RigSettings(shots_dir=tmp_path))
    now_ns = time.monotonic_ns()
    # Stopped clock: each slice has waited the same however long the machine takes to read
    # it (with the real clock, a slow slice went past the age bound and the rest was skipped).
    live = LiveExtractor(rig, clock_ns=lambda: now_ns)  # not started: this test drives it
    sim = fire(live, machine)
    t0 = FIRE_US + 8000  # the front is in view
    events, triggers = sim.window("middle", t0, t0 + PACKET_US)
    rig.bus.publish(Packet("middle", events[:0], triggers, t0 + PACKET_US, t0 + 2 * PACKET_US))
    waited_ms = 10  # within the age bound (15 ms), past a third of it
    live._consume(Delivery(Packet("middle", events, triggers, t0, t0 + PACKET_US),
                           now_ns - waited_ms * 1_000_000))
    stats = live.stats()
    assert stats["keep_every"] == 32  # doubled on each of the packet's five 1 ms slices
    assert stats["skipped_events"] == 0
    assert 0 < stats["thinned_events"] < len(events)
    live._refit(force=True)
    result = live._shot_result(live._track)
    assert result["thinned_events"] == stats["thinned_events"]
    assert result["keep_every_max"] == 32
    assert live._track.events["middle"] > 0


@pytest.mark.parametrize("keep_every", [1, 16])
def test_thinned_reading_keeps_the_velocity_in_a_noisy_scene(station, tmp_path, keep_every):
    """Read 1 event run in 16 throughout, with ten times the default background and hot
    pixels: a lone noise pixel weighs 16 and must not pass for the leading edge (before
    the 2-samples rule, the velocities were lost)."""
    from fieldrig.live.bus import Delivery

    machine = ShotMachine(tmp_path / "audit.jsonl")
    rig = SimpleNamespace(station=station, bus=PacketBus(), machine=machine,
                          settings=RigSettings(shots_dir=tmp_path))
    live = LiveExtractor(rig)  # not started: this test drives it
    live.thinning.update = lambda waited_ns, more_waiting: keep_every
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
    live._refit(force=True)
    result = live._shot_result(live._track)
    assert (result["thinned_events"] > 0) == (keep_every > 1)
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
        live = LiveExtractor(rig)  # not started: this test drives it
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
        return dict(live._track.events)

    on_time, late = run(0), run(12_000)
    assert on_time["middle"] > 1000
    assert late == on_time
