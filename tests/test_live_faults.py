"""Faults are visible: LiveRig.faults() (what /healthz answers 503 with), failed shots
listed with the reason, summaries written whole even on a full disk, recovery at start."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import uuid

import h5py
import pytest

from fieldrig.drivers.sim import sim_camera, sim_session
from fieldrig.live.acquisition import SharedTimebase
from fieldrig.live.adapters import AdapterEnvironment, build_adapters
from fieldrig.live.recorder import shot_writer
from fieldrig.live.rig import LiveRig, RigSettings, clock_check
from fieldrig.live.shot import ShotMachine, ShotState, ShotWindow
from fieldrig.live.shot_store import RESERVE_NAME, ShotStore
from fieldrig.recording import ShotReader

from ._live_doubles import FakeController, UniformRig, shot_writer_where_the_disk_fills
from .test_live_rig import wait_for

SPEED = 10.0


def _rig(station, shots_dir, writer=shot_writer_where_the_disk_fills) -> LiveRig:
    env = AdapterEnvironment(station, speed=SPEED)
    session = sim_session(env, rig=UniformRig(station))
    adapters = build_adapters(station, env, {"sim": sim_camera})
    live = LiveRig(station, adapters, FakeController(session.clock.now_us), writer,
                   RigSettings(shots_dir=shots_dir, flush_interval_s=0.05, min_free_bytes=0,
                               assumed_rate_ev_s=1.0),
                   clock_factory=lambda camera, station: SharedTimebase(), sync_check=clock_check)
    live.session = session
    return live


@pytest.fixture
def rig(station, tmp_path):
    live = _rig(station, tmp_path)
    live.start()
    wait_for(lambda: all(w.stats.packets > 3 for w in live.workers.values()), what="packets")
    yield live
    live.stop()


def _fire_once_the_ring_filled(rig) -> None:
    armed_at = rig.session.clock.now_us()
    wait_for(lambda: all((w.stats.last_t_master_us or 0) >= armed_at + 25_000
                         for w in rig.workers.values()), what="the pre-trigger window streamed")
    rig.fire("alice")


def _record(rig, post_trigger_ms=2000) -> str:
    shot_id = rig.arm(ShotWindow(post_trigger_ms=post_trigger_ms), "alice")
    _fire_once_the_ring_filled(rig)
    # Reached, not current: a shot whose disk fills can pass through in a moment.
    wait_for(lambda: any(t.to_state == ShotState.RECORDING for t in rig.machine.recent(shot_id)),
             what="recording")
    return shot_id


def test_a_healthy_rig_has_no_faults(rig):
    assert rig.faults() == []
    assert rig.status()["faults"] == []


def test_disk_full_is_a_standing_fault_and_the_shot_is_listed_failed(rig):
    (rig.settings.shots_dir / "disk-full").touch()  # once every camera has written
    shot_id = _record(rig, post_trigger_ms=20_000)
    wait_for(lambda: rig.shots_finalized == 1, what="fault summary")
    faults = rig.faults()
    assert any(f.startswith(f"shot {shot_id} failed") and "No space left" in f for f in faults)
    listed = rig.shots()[0]
    assert listed["shot_id"] == shot_id and listed["complete"] is False
    assert "No space left" in listed["reason"]
    with h5py.File(rig.settings.shots_dir / f"{shot_id}.h5", "r") as f:  # flags cleared
        held = listed["recovery"]["file"]["cameras"]
        assert len(f["cameras/middle/events"]) == held["middle"]["events"] > 0
    # Arming again checks the disk: the fault no longer stands.
    rig.arm(ShotWindow(), "alice")
    assert rig.faults() == []
    rig.disarm("alice")


def test_a_camera_lost_mid_shot_fails_the_shot_and_the_others_keep_their_data(rig):
    shot_id = _record(rig)
    rig.session.unplugged.add("right")
    wait_for(lambda: rig.shots_finalized == 1, what="shot end")
    assert any("camera 'right'" in f for f in rig.faults())
    summary = rig.shot_summary(shot_id)
    assert summary["complete"] is False and "camera 'right' lost" in summary["reason"]
    with ShotReader(rig.settings.shots_dir / f"{shot_id}.h5") as shot:
        for camera in ("left", "middle"):
            assert shot.events(camera)["t"][-1] > shot.fire_time_us + 1_999_000


def test_a_dead_recorder_process_is_a_fault_and_its_shot_file_is_recovered(rig):
    shot_id = _record(rig, post_trigger_ms=20_000)
    wait_for(lambda: rig.status()["recorder"]["cameras"]["middle"]["flushed_events"] > 0,
             what="a timed flush with events")
    os.kill(rig.recorder.process.pid, signal.SIGKILL)
    wait_for(lambda: rig.shots_finalized == 1, what="the shot's fault summary")
    assert "recorder process died (exit code -9)" in rig.faults()
    assert any(f.startswith(f"shot {shot_id} failed") for f in rig.faults())
    summary = rig.shot_summary(shot_id)
    assert summary["complete"] is False and "recorder process died" in summary["reason"]
    recovery = summary["recovery"]["file"]
    assert recovery["flags_cleared"] and recovery["cameras"]["middle"]["events"] > 0
    with h5py.File(rig.settings.shots_dir / f"{shot_id}.h5", "r") as f:  # plain h5py
        assert len(f["cameras/middle/events"]) == recovery["cameras"]["middle"]["events"]


def test_an_unwritable_summary_is_never_a_0_byte_partial_and_stays_listed(tmp_path, monkeypatch):
    store = ShotStore(tmp_path, ShotMachine())
    assert (tmp_path / RESERVE_NAME).stat().st_size > 0
    real_open = type(tmp_path).open
    failures = []

    def full_disk(self, mode="r", *args, **kwargs):
        f = real_open(self, mode, *args, **kwargs)
        if self.name.endswith(".json.partial") and len(failures) < 2:
            failures.append(self.name)
            f.close()  # created, then the write fails: the case that left 0-byte partials
            raise OSError(errno.ENOSPC, "No space left on device")
        return f

    monkeypatch.setattr(type(tmp_path), "open", full_disk)
    # The first ENOSPC frees the reserve and the write is retried; the second one stands.
    reason = store.write_summary({"shot_id": "s1", "fault": "disk full"})
    assert reason and "No space left" in reason and len(failures) == 2
    assert not list(tmp_path.glob("*.partial")) and not (tmp_path / "s1.json").exists()
    assert store.get("s1")["fault"] == "disk full" and store.list()[0]["shot_id"] == "s1"
    assert store.faults() == [reason]
    assert store.write_summary({"shot_id": "s1", "fault": "disk full"}) is None
    assert json.loads((tmp_path / "s1.json").read_text())["shot_id"] == "s1"
    assert store.faults() == [] and (tmp_path / RESERVE_NAME).exists()


def test_start_recovers_a_shot_without_summary(station, tmp_path):
    """A shot file left without a summary (here: one a MemoryWriter made, not HDF5) is
    listed after the next start, failed, with the reason; a stale 0-byte partial goes."""
    (tmp_path / "20260101T000000Z.h5").write_bytes(b"")
    (tmp_path / "20260101T000000Z.json.partial").write_bytes(b"")
    live = _rig(station, tmp_path)
    live.start()
    try:
        assert live.recovered == ["20260101T000000Z"]
        summary = live.shot_summary("20260101T000000Z")
        assert summary["complete"] is False and "cannot be recovered" in summary["reason"]
        assert "not an HDF5 file" in summary["reason"]
        assert summary["audit"][-1]["actor"] == "recovery"
        assert not list(tmp_path.glob("*.partial"))
    finally:
        live.stop()


@pytest.fixture
def small_disk(tmp_path):
    """A 24 MiB tmpfs: a real ENOSPC. Needs mount rights (root in a container with
    CAP_SYS_ADMIN); skipped elsewhere."""
    if shutil.which("mount") is None:
        pytest.skip("no mount command: cannot make a small tmpfs for a real full disk")
    mount = tmp_path / f"disk-{uuid.uuid4().hex[:6]}"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=24m", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs for a real full disk: {done.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_really_full_disk_fails_the_shot_visibly_and_keeps_the_summary(station, small_disk):
    shots = small_disk / "shots"
    live = _rig(station, shots, writer=shot_writer)
    live.start()
    try:
        wait_for(lambda: all(w.stats.packets > 3 for w in live.workers.values()), what="packets")
        shot_id = live.arm(ShotWindow(post_trigger_ms=60_000), "alice")
        # Arming checked the room; now the disk fills up to 3 MiB (the shot needs more).
        with (small_disk / "filler").open("wb") as filler:
            filler.write(bytes(shutil.disk_usage(small_disk).free - 3 * 1024 * 1024))
        _fire_once_the_ring_filled(live)
        wait_for(lambda: live.shots_finalized == 1, timeout_s=60, what="the shot to fail")
        faults = live.faults()
        assert any(f.startswith(f"shot {shot_id} failed") and "(errno 28)" in f
                   for f in faults), faults
        assert not list(shots.glob("*.partial"))
        summary = json.loads((shots / f"{shot_id}.json").read_text())  # the reserve's room
        assert summary["complete"] is False and "No space left" in summary["reason"]
        assert live.shots()[0]["shot_id"] == shot_id
        # The file was recovered at once: per camera what it holds, plain h5py opens it.
        held = summary["recovery"]["file"]["cameras"]
        assert sum(camera["events"] for camera in held.values()) > 0
    finally:
        live.stop()
    with h5py.File(shots / f"{shot_id}.h5", "r") as f:
        assert {name: len(f[f"cameras/{name}/events"]) for name in held} == \
            {name: camera["events"] for name, camera in held.items()}
