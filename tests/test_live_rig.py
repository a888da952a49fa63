"""The live rig over the real sim adapter (rig double behind it), faster than real time.

The recorder runs in its own process with the real writer; the tests read its files."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from fieldrig.drivers.sim import sim_camera, sim_session
from fieldrig.live.acquisition import CameraState, SharedTimebase
from fieldrig.live.adapters import AdapterEnvironment, build_adapters
from fieldrig.live.rig import ArmRefused, LiveRig, RigSettings, clock_check
from fieldrig.live.shot import ShotState, ShotWindow
from fieldrig.recording import ShotReader

from ._live_doubles import (
    FakeController,
    UniformRig,
    shot_writer_where_the_disk_fills,
    slow_disk,
    very_slow_disk,
)

SPEED = 10.0


def wait_for(predicate, timeout_s=60.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def rig(station, tmp_path):
    env = AdapterEnvironment(station, speed=SPEED)
    session = sim_session(env, rig=UniformRig(station))
    adapters = build_adapters(station, env, {"sim": sim_camera})
    controller = FakeController(session.clock.now_us)
    # The ring keeps 200 ms past the window by default: 20 ms of wall time at 10x, less
    # than a busy machine may take to deliver the fire notice (the window's start was then
    # evicted, one run in a few on 2 loaded cores). 3 s of sim time is 300 ms of wall time.
    live = LiveRig(station, adapters, controller, shot_writer_where_the_disk_fills,
                   RigSettings(shots_dir=tmp_path, flush_interval_s=0.05, min_free_bytes=0,
                               assumed_rate_ev_s=1.0, ring_margin_ms=3000.0),
                   clock_factory=lambda camera, station: SharedTimebase(), sync_check=clock_check)
    live.session = session
    live.start()
    wait_for(lambda: all(w.stats.packets > 3 for w in live.workers.values()), what="packets")
    yield live
    live.stop()


def test_arm_fire_records_pre_and_post_window(rig):
    window = ShotWindow(label="t", pre_trigger_ms=20, post_trigger_ms=50)
    shot_id = rig.arm(window, "alice")
    assert rig.machine.state == ShotState.ARMED
    # The ring fills with what streams after the arm: wait until every camera has streamed
    # the pre-trigger window past it (a fixed sleep was short whenever the machine was busy).
    armed_at = rig.session.clock.now_us()
    wait_for(lambda: all((w.stats.last_t_master_us or 0) >= armed_at + 25_000
                         for w in rig.workers.values()), what="the pre-trigger window streamed")
    rig.fire("alice")
    wait_for(lambda: rig.machine.state == ShotState.IDLE and rig.shots_finalized == 1, what="shot end")
    with ShotReader(rig.settings.shots_dir / f"{shot_id}.h5") as shot:
        fire = shot.fire_time_us
        assert shot.complete and shot.shot_id == shot_id
        for camera in ("left", "middle", "right"):
            t = shot.events(camera)["t"]
            assert np.all(np.diff(t) >= 0)
            # The rig double emits one event per 10 us: the file holds the whole window, no gap.
            assert t[0] - (fire - 20_000) < 20 and (fire + 50_000) - t[-1] <= 20
            assert len(t) == pytest.approx(7000, abs=3)
    summary = rig.shot_summary(shot_id)
    assert summary["ended_by"] == "window complete" and summary["fault"] is None
    assert [a["to_state"] for a in summary["audit"]][:4] == ["armed", "triggered", "recording",
                                                             "finalizing"]
    assert summary["cameras"]["middle"]["events"] == 7000 or \
        summary["cameras"]["middle"]["events"] == pytest.approx(7000, abs=3)


def test_a_shots_result_is_announced_only_once_its_summary_is_listed(rig):
    """The page reloads the shot list when the latest result changes: announced before its
    summary was written, the shot was missing from the list until the next shot."""
    write, announced = rig.store.write_summary, []

    def write_summary(summary):
        announced.append(rig.latest_result)  # as it stood while the summary was written
        return write(summary)

    rig.store.write_summary = write_summary
    shot_id = rig.arm(ShotWindow(label="t", pre_trigger_ms=10, post_trigger_ms=20), "alice")
    rig.fire("alice")
    wait_for(lambda: rig.machine.state == ShotState.IDLE and rig.shots_finalized == 1, what="shot end")
    assert announced == [None]
    assert rig.latest_result["shot_id"] == shot_id and not rig.latest_result["offline_pending"]
    assert rig.shot_summary(shot_id) is not None


def test_auto_disarm_after_timeout(rig):
    rig.arm(ShotWindow(timeout_s=0.2), "alice")
    wait_for(lambda: rig.machine.state == ShotState.IDLE, what="auto-disarm")
    last = rig.machine.recent()[-1]
    assert last.actor == "timer" and "auto-disarm" in last.reason


def test_arm_refused_lists_every_reason(rig):
    rig.controller.connected = False
    rig.settings.min_free_bytes = 1 << 62
    with pytest.raises(ArmRefused) as refused:
        rig.arm(ShotWindow(), "alice")
    text = str(refused.value)
    assert "pulse controller not connected" in text and "disk at" in text
    assert rig.machine.state == ShotState.IDLE


def test_camera_unplugged_mid_shot_others_keep_recording(rig):
    # A window of 2 s of wall time: the unplug must come while the shot records, however
    # late this thread gets to run on a loaded machine.
    shot_id = rig.arm(ShotWindow(post_trigger_ms=20_000), "alice")
    time.sleep(0.03)
    rig.fire("alice")
    wait_for(lambda: rig.machine.state == ShotState.RECORDING, what="recording")
    rig.session.unplugged.add("right")
    wait_for(lambda: rig.shots_finalized == 1, what="shot end")
    summary = rig.shots()[0]
    assert summary["cameras"]["right"]["state"] == CameraState.LOST.value
    assert "unplugged" in summary["cameras"]["right"]["error"]
    with ShotReader(rig.settings.shots_dir / f"{shot_id}.h5") as shot:
        for camera in ("left", "middle"):
            assert shot.events(camera)["t"][-1] > shot.fire_time_us + 19_999_000
    assert any("right" in f for f in rig.status()["faults"])


def test_disk_full_ends_the_shot_in_a_visible_fault(rig):
    (rig.settings.shots_dir / "disk-full").touch()
    shot_id = rig.arm(ShotWindow(post_trigger_ms=20_000), "alice")  # the fault comes first
    time.sleep(0.03)
    rig.fire("alice")
    wait_for(lambda: rig.shots_finalized == 1, what="fault summary")
    assert rig.machine.state == ShotState.IDLE
    assert "No space left" in rig.machine.last_fault
    summary = rig.shots()[0]
    assert summary["ended_by"] == "fault" and "No space left" in summary["fault"]
    with ShotReader(rig.settings.shots_dir / f"{shot_id}.h5") as shot:  # closed, readable
        assert shot.event_count("middle") > 0


def test_the_recorder_process_dying_mid_shot_is_seen_and_stated(rig):
    import os
    import signal

    shot_id = rig.arm(ShotWindow(post_trigger_ms=20_000), "alice")
    time.sleep(0.03)
    rig.fire("alice")
    wait_for(lambda: rig.machine.state == ShotState.RECORDING, what="recording")
    wait_for(lambda: rig.status()["recorder"]["cameras"]["middle"]["flushed_events"] > 0,
             what="a timed flush with events")
    status = rig.status()["recorder"]
    assert status["alive"] and status["fault"] is None
    os.kill(status["pid"], signal.SIGKILL)
    wait_for(lambda: rig.shots_finalized == 1, what="the shot's fault summary")
    assert rig.recorder.fault == "recorder process died (exit code -9)"
    status = rig.status()
    assert status["recorder"]["alive"] is False and status["recorder"]["fault"] == rig.recorder.fault
    assert status["shot"]["state"] == "idle" and "recorder process died" in status["shot"]["last_fault"]
    summary = rig.shot_summary(shot_id)
    assert summary["ended_by"] == "fault" and "recorder process died" in summary["fault"]
    with ShotReader(rig.settings.shots_dir / f"{shot_id}.h5") as shot:  # what was flushed
        assert not shot.complete and shot.event_count("middle") > 0
    with pytest.raises(ArmRefused, match="recorder process died"):
        rig.arm(ShotWindow(), "alice")


def test_controller_lost_while_armed_disarms_with_the_reason(rig):
    rig.arm(ShotWindow(), "alice")
    rig.controller.connected = False
    wait_for(lambda: rig.machine.state == ShotState.IDLE, what="disarm on controller loss")
    assert "pulse controller lost" in rig.machine.recent()[-1].reason
    assert "line gone" in rig.status()["shot"]["last_fault"]


def test_disarm_while_recording_keeps_what_was_recorded(rig):
    rig.arm(ShotWindow(post_trigger_ms=5000), "alice")
    time.sleep(0.03)
    rig.fire("alice")
    wait_for(lambda: rig.machine.state == ShotState.RECORDING)
    # Disarm once the recorder has flushed events of every camera (a 50 ms sleep was
    # sometimes too short for any to be written on a loaded machine).
    wait_for(lambda: all(c["flushed_events"] > 0
                         for c in rig.status()["recorder"]["cameras"].values()),
             what="flushed events of every camera")
    assert rig.disarm("bob")
    wait_for(lambda: rig.shots_finalized == 1)
    summary = rig.shots()[0]
    assert summary["ended_by"] == "disarmed" and summary["cameras"]["left"]["events"] > 0
    with ShotReader(rig.settings.shots_dir / summary["file"]) as shot:
        assert shot.complete and shot.event_count("left") == summary["cameras"]["left"]["events"]


def record_one_shot(station, tmp_path, writer, post_trigger_ms, **settings):
    """A rig of its own writing with ``writer``: arm, fire, the shot's summary."""
    env = AdapterEnvironment(station, speed=SPEED)
    session = sim_session(env, rig=UniformRig(station))
    adapters = build_adapters(station, env, {"sim": sim_camera})
    live = LiveRig(station, adapters, FakeController(session.clock.now_us), writer,
                   RigSettings(shots_dir=tmp_path, min_free_bytes=0, assumed_rate_ev_s=1.0,
                               **settings),
                   clock_factory=lambda camera, station: SharedTimebase(), sync_check=clock_check)
    live.start()
    try:
        wait_for(lambda: all(w.stats.packets > 3 for w in live.workers.values()))
        shot_id = live.arm(ShotWindow(pre_trigger_ms=10, post_trigger_ms=post_trigger_ms), "alice")
        time.sleep(0.02)
        live.fire("alice")
        wait_for(lambda: live.shots_finalized == 1, timeout_s=30, what="shot end")
        live.last_status = live.status()
    finally:
        live.stop()
    return live.shot_summary(shot_id), live.last_status


def test_a_write_slower_than_the_stall_timeout_is_not_a_stalled_camera(station, tmp_path,
                                                                        monkeypatch):
    """Behind on a backlog, the recorder must keep writing the window, not end the shot as
    if the cameras had stopped (which lost the rest of the window, uncounted)."""
    import fieldrig.live.recorder as recorder

    monkeypatch.setattr(recorder, "_STALL_S", 0.2)
    summary, _ = record_one_shot(station, tmp_path, very_slow_disk, post_trigger_ms=1000)
    assert summary["ended_by"] == "window complete"
    for camera in ("left", "middle", "right"):
        assert summary["cameras"][camera]["recorder_dropped"] == 0
        assert summary["cameras"][camera]["events"] >= 101_000 - 50  # UniformRig: 100 per ms


def test_recorder_drops_are_counted_in_the_file_and_summary(station, tmp_path):
    summary, status = record_one_shot(station, tmp_path, slow_disk, post_trigger_ms=300,
                                      recorder_queue_events=900)
    dropped = {c: summary["cameras"][c]["recorder_dropped"] for c in ("left", "middle", "right")}
    assert sum(dropped.values()) > 0
    for camera in dropped:  # in status too, per camera (since start: at least the shot's)
        assert status["recorder"]["cameras"][camera]["dropped_events"] >= dropped[camera]
    bus = next(s for s in status["bus"] if s["name"] == "recorder")
    assert bus["dropped_by_camera"] == {c: n for c, n in
                                        ((c, status["recorder"]["cameras"][c]["dropped_events"])
                                         for c in dropped) if n}
    with ShotReader(tmp_path / summary["file"]) as shot:
        assert {c: shot.counters(c)["dropped"] for c in dropped} == dropped
    for camera in dropped:  # nothing vanished: recorded + counted covers the window
        assert summary["cameras"][camera]["events"] + dropped[camera] >= 31_000 - 50


def test_idle_rig_keeps_a_passed_sync_check_for_arming(rig):
    # The supervisor runs it in the background: an arm need not wait for the check's data.
    wait_for(lambda: rig.last_sync is not None and rig.last_sync.ok, what="background sync check")
    assert rig.last_sync.method == "clock-fit"


def test_the_recorder_warm_up_loads_the_writers_kernels_before_any_shot(station, tmp_path):
    """The first append of a process took 200 ms more than the next, and it comes at the
    first shot's fire; the recorder process takes that cost at start (here in-process)."""
    import numba

    import fieldrig.recording._kernels as kernels
    from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE
    from fieldrig.live.recorder_host import RecorderHost, RecorderProgress, shot_writer

    progress = RecorderProgress.create([c.name for c in station.camera])
    try:
        host = RecorderHost({}, progress, station, send=lambda message: None,
                            flush_interval_s=0.25, ring_margin_us=0)
        assert host.warm_up(shot_writer) is None
    finally:
        progress.close()
    assert not list(tmp_path.glob("*.h5"))  # the throwaway file is elsewhere, and gone
    dispatchers = [k for k in vars(kernels).values() if isinstance(k, numba.core.registry.CPUDispatcher)]
    before = [len(k.signatures) for k in dispatchers]
    writer = shot_writer(tmp_path / "shot.h5", station, "s1", ShotWindow())
    packet_events = np.zeros(1000, EVENT_DTYPE)
    packet_events["t"] = np.arange(1000)
    triggers = np.zeros(3, TRIGGER_DTYPE)
    triggers["t"] = [0, 10, 20]
    writer.append("middle", packet_events[100:], triggers)
    writer.close()
    assert [len(k.signatures) for k in dispatchers] == before


def test_a_rig_that_fails_to_build_leaves_no_shared_memory(station, tmp_path):
    """The recorder's rings are made before the extractor; an extractor that cannot be made
    must not leave 1 GiB of tmpfs pages behind."""
    from pathlib import Path

    def broken_extractor(*parts):
        raise RuntimeError("no extractor")

    def ours() -> set[str]:
        return {p.name for p in Path("/dev/shm").glob(f"fieldrig-*-{os.getpid()}-*")}

    before = ours()
    env = AdapterEnvironment(station, speed=SPEED)
    sim_session(env, rig=UniformRig(station))
    adapters = build_adapters(station, env, {"sim": sim_camera})
    with pytest.raises(RuntimeError, match="no extractor"):
        LiveRig(station, adapters, FakeController(lambda: 0), shot_writer_where_the_disk_fills,
                RigSettings(shots_dir=tmp_path, recorder_queue_events=1_000_000),
                extractor_factory=broken_extractor)
    assert ours() <= before  # (an earlier test's rig may still be removing its own)
