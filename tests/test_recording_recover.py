"""Recovery of a shot file whose writer was killed with SIGKILL (a real ShotWriter in a
subprocess, killed once it reports a condition, never after a sleep)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from fieldrig.bench.record import synthetic_events
from fieldrig.recording import RecordingError, ShotReader, recover

from .conftest import DEFAULT_STATION

PACKET = 40_000
EVENTS = synthetic_events(480_000, "front", seed=21, t_start=5_000_000)

_WRITER = """
import sys
import numpy as np
from fieldrig.bench.record import synthetic_events
from fieldrig.events import TRIGGER_DTYPE
from fieldrig.recording import ShotWriter
from fieldrig.station import load_station
path, station_path = sys.argv[1:3]
events = synthetic_events(480_000, "front", seed=21, t_start=5_000_000)
PACKET = 40_000

def edges(k):
    e = np.zeros(2, TRIGGER_DTYPE)
    e["t"] = events["t"][k * PACKET] + np.array([0, 500])
    e["p"] = [1, 0]
    return e

writer = ShotWriter(path, load_station(station_path), "killed", label="drill", chunk_events=8192)
writer.set_fire_time(int(events["t"][100_000]))
"""


def _writer(script: str, path) -> subprocess.Popen:
    code = _WRITER + textwrap.dedent(script)
    return subprocess.Popen([sys.executable, "-c", code, str(path), str(DEFAULT_STATION)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _plain_h5py(path, with_plugin: bool) -> dict:
    """Open the file in a fresh interpreter with plain h5py, hdf5plugin imported or not."""
    code = textwrap.dedent(f"""
        import json, sys, h5py
        {"import hdf5plugin" if with_plugin else ""}
        out = {{}}
        try:
            with h5py.File(sys.argv[1], "r") as f:
                middle = f["cameras/middle"]
                out["triggers"] = len(middle["triggers"][()])
                out["index"] = len(middle["index"][()])
                out["written"] = int(middle["state"][0]["written"])
                out["events"] = len(middle["events"][()]) if {with_plugin} else None
        except Exception as error:
            out["error"] = str(error)
        print(json.dumps(out))
    """)
    env = {k: v for k, v in os.environ.items() if k != "HDF5_PLUGIN_PATH"}
    done = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                          text=True, timeout=60, env=env)
    return json.loads(done.stdout)


@pytest.fixture(scope="module")
def killed_shot(tmp_path_factory):
    """Four flushed packets per camera, then unflushed appends; SIGKILL mid-append."""
    path = tmp_path_factory.mktemp("killed") / "killed.h5"
    writer = _writer("""
        for k in range(4):
            for camera in ("left", "middle"):
                writer.append(camera, events[k * PACKET:(k + 1) * PACKET], edges(k))
            writer.flush()
        print(4 * PACKET, flush=True)
        sys.stdin.readline()
        for k in range(4, 12):  # never flushed; the kill lands in one of these appends
            if k == 5:
                print("appending", flush=True)
            writer.append("middle", events[k * PACKET:(k + 1) * PACKET], edges(k))
        sys.stdin.readline()
    """, path)
    try:
        flushed = int(writer.stdout.readline())
        writer.stdin.write("\n")
        writer.stdin.flush()
        assert writer.stdout.readline().strip() == "appending"
        writer.send_signal(signal.SIGKILL)
        assert writer.wait(timeout=30) == -signal.SIGKILL
    finally:
        writer.kill()
        writer.wait()
    return path, flushed


def test_killed_writer_s_file_is_refused_by_plain_h5py_then_recovered(killed_shot, tmp_path):
    original, flushed = killed_shot
    path = tmp_path / "shot.h5"
    path.write_bytes(original.read_bytes())
    assert "already open for write" in _plain_h5py(path, with_plugin=False)["error"]

    outcome = recover(path)

    assert outcome.flags_cleared and not outcome.complete
    assert "stopped without closing" in outcome.reason
    assert outcome.shot_id == "killed" and outcome.label == "drill"
    assert outcome.fire_time_us == int(EVENTS["t"][100_000])
    for with_plugin in (False, True):
        seen = _plain_h5py(path, with_plugin)
        assert "error" not in seen, seen
        assert seen["triggers"] >= 8 and seen["written"] >= flushed
    assert _plain_h5py(path, with_plugin=True)["events"] >= flushed
    with h5py.File(path, "r") as f:  # this process: hdf5plugin is imported by fieldrig
        left = f["cameras/left/events"][()]
    np.testing.assert_array_equal(left, EVENTS[:flushed])
    middle = outcome.cameras["middle"]
    assert middle.events >= flushed and middle.index_consistent and not middle.damage
    # Everything flushed is there: all events before the last flushed one's time.
    assert middle.complete_until_us >= int(EVENTS["t"][flushed - 1])
    assert middle.triggers >= 8 and middle.triggers_until_us >= int(EVENTS["t"][3 * PACKET]) + 500
    assert outcome.cameras["right"].events == 0
    with ShotReader(path) as reader:
        np.testing.assert_array_equal(reader.events("middle")[:flushed], EVENTS[:flushed])
        assert reader.verify() == []
    again = recover(path)  # idempotent: nothing left to clear
    assert not again.flags_cleared and again.cameras == outcome.cameras


def test_recover_refuses_a_file_a_live_writer_holds(tmp_path):
    path = tmp_path / "live.h5"
    writer = _writer("""
        writer.append("middle", events[:PACKET])
        writer.flush()
        print("flushed", flush=True)
        sys.stdin.readline()
        writer.close()
    """, path)
    try:
        assert writer.stdout.readline().strip() == "flushed"
        with pytest.raises(RecordingError, match="a running process is writing this shot"):
            recover(path)
        writer.stdin.write("\n")
        writer.stdin.flush()
        assert writer.wait(timeout=60) == 0
    finally:
        writer.kill()
        writer.wait()
    assert recover(path).complete  # closed: nothing to recover


def test_recover_command_writes_summary_and_audit_line(killed_shot, tmp_path):
    original, flushed = killed_shot
    path = tmp_path / "20261218T000000Z-drill.h5"
    path.write_bytes(original.read_bytes())
    (tmp_path / "audit.jsonl").write_text(json.dumps({
        "at": "2026-12-18T00:00:00.000+00:00", "shot_id": path.stem, "from_state": "triggered",
        "to_state": "recording", "actor": "recorder", "reason": "pre-trigger window written"}) + "\n")
    done = subprocess.run([sys.executable, "-m", "fieldrig", "recover", str(path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "write flags cleared" in done.stdout and "camera middle" in done.stdout
    summary = json.loads(path.with_suffix(".json").read_text())
    assert summary["complete"] is False and "stopped without closing" in summary["reason"]
    assert summary["cameras"]["left"]["events"] == flushed
    last = json.loads((tmp_path / "audit.jsonl").read_text().splitlines()[-1])
    assert last["shot_id"] == path.stem and last["actor"] == "fieldrig recover"
    assert last["from_state"] == "recording" and last["to_state"] == "idle"
    assert [a["to_state"] for a in summary["audit"]] == ["recording", "idle"]


def test_recover_names_a_truncated_file(killed_shot, tmp_path):
    original, _ = killed_shot
    path = tmp_path / "cut.h5"
    path.write_bytes(original.read_bytes()[:20_000])
    with pytest.raises(RecordingError, match=r"cut.h5: truncated: 20,000 bytes"):
        recover(path)
