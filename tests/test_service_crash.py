"""kill -9 in the middle of a shot: the file stays readable, holding what was flushed, and
the restarted daemon recovers it: listed, with a summary that says it is incomplete."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from fieldrig.service.auth import hash_token

from .conftest import DEFAULT_STATION

LIGHT_SIM = """
flash = false
cloud = false
front_events_per_pixel = 2.0
hot_pixels = 5
background_hz = 0.2
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _every_camera_flushed(path) -> bool:
    from fieldrig.errors import FieldrigError
    from fieldrig.recording import ShotReader

    if not path.exists():
        return False
    try:
        with ShotReader(path) as shot:
            return all(shot.event_count(c) > 0 for c in ("left", "middle", "right"))
    except (OSError, FieldrigError):  # the file is being created
        return False


def _wait_gone(pid: int, timeout_s: float = 60.0) -> None:
    """Until process ``pid`` has exited (gone, or a zombie nobody reaps)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return
        if state == "Z":
            return
        assert time.monotonic() < deadline, f"process {pid} still running"
        time.sleep(0.1)


def _until_ok(request, deadline: float, what: str) -> httpx.Response:
    """``request()`` again until it answers 200 (the daemon is starting meanwhile)."""
    while True:
        try:
            reply = request()
            if reply.status_code == 200:
                return reply
        except httpx.TransportError:
            pass
        assert time.monotonic() < deadline, what
        time.sleep(0.5)


def _daemon(station, tokens, port, shots) -> subprocess.Popen:
    env = {**os.environ, "FIELDRIG_FLUSH_INTERVAL_S": "0.2"}
    return subprocess.Popen(
        [sys.executable, "-m", "fieldrig", "serve", "--station", str(station), "--tokens", str(tokens),
         "--port", str(port), "--shots-dir", str(shots)],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def light_station_and_token(tmp_path) -> tuple[Path, Path]:
    """The default station with a lighter blast (as in test_service_http), and a tokens file
    holding the operator token "k"."""
    station = tmp_path / "station.toml"
    text = DEFAULT_STATION.read_text()
    if "\n[sim]\n" not in text:  # added to the default scene's [sim] table
        text += "\n[sim]\n"
    head, sim = text.split("\n[sim]\n")
    station.write_text(f"{head}\n[sim]\n{sim}{LIGHT_SIM}")
    tokens = tmp_path / "tokens.toml"
    tokens.write_text(f'[[token]]\nname = "t"\nrole = "operator"\nsha256 = "{hash_token("k")}"\n')
    return station, tokens


def test_shot_file_survives_kill_9_and_is_recovered_at_restart(tmp_path):
    station, tokens = light_station_and_token(tmp_path)
    port = _free_port()
    shots = tmp_path / "shots"
    daemon = _daemon(station, tokens, port, shots)
    headers = {"Authorization": "Bearer k"}
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as client:
            deadline = time.monotonic() + 90
            # The longest window: however slowly this machine gets there, the kill comes
            # while the shot records.
            armed = _until_ok(lambda: client.post("/api/v1/arm", json={"post_trigger_ms": 60_000},
                                                  headers=headers), deadline, "daemon never armed")
            shot_id = armed.json()["shot_id"]
            fired_at = time.monotonic()
            assert client.post("/api/v1/fire", headers=headers).status_code == 200
            path = shots / f"{shot_id}.h5"
            # Read it while it is written (SWMR) until every camera's data shows.
            while not _every_camera_flushed(path):
                assert time.monotonic() < deadline + 60, "no flushed data from every camera"
                time.sleep(0.5)
            status = client.get("/api/v1/status", headers=headers).json()
            assert status["shot"]["state"] == "recording", \
                f"{status['shot']} {time.monotonic() - fired_at:.1f} s after the fire"
            recorder_pid = status["recorder"]["pid"]
    finally:
        daemon.send_signal(signal.SIGKILL)
        daemon.wait(10)
    # The recorder process outlives the daemon: it writes what the rings still hold, flushes
    # and exits, leaving the file open for write. Read before it is done, the file was
    # still growing (and recovery found more events than were counted here).
    _wait_gone(recorder_pid)
    import h5py

    from fieldrig.recording import ShotReader

    with ShotReader(path) as shot:
        assert not shot.complete
        counts = {}
        for camera in ("left", "middle", "right"):
            counts[camera] = shot.event_count(camera)
            assert counts[camera] > 0
            t = shot.events(camera)["t"]
            assert (t[1:] >= t[:-1]).all()
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")

    # Restarted on the same shots directory, the daemon recovers and lists the shot.
    port = _free_port()
    daemon = _daemon(station, tokens, port, shots)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as client:
            listed = _until_ok(lambda: client.get("/api/v1/shots", headers=headers),
                               time.monotonic() + 90, "restarted daemon never answered")
            assert [s["shot_id"] for s in listed.json()["shots"]] == [shot_id]
            summary = client.get(f"/api/v1/shots/{shot_id}", headers=headers)
            assert summary.status_code == 200
    finally:
        daemon.terminate()
        daemon.wait(30)
    summary = summary.json()
    assert summary["complete"] is False and "stopped without closing" in summary["reason"]
    assert summary["ended_by"] == "recovered"
    for camera in ("left", "middle", "right"):
        assert summary["cameras"][camera]["events"] == counts[camera]
        assert summary["cameras"][camera]["index_consistent"]
    with h5py.File(path, "r") as f:  # plain h5py, no SWMR: the write flags are cleared
        assert len(f["cameras/middle/events"]) == counts["middle"]
    audit = [json.loads(line) for line in (shots / "audit.jsonl").read_text().splitlines()]
    mine = [a for a in audit if a["shot_id"] == shot_id]
    assert [a["to_state"] for a in mine][:3] == ["armed", "triggered", "recording"]
    assert mine[-1]["actor"] == "recovery" and mine[-1]["to_state"] == "idle"
    assert [a["to_state"] for a in summary["audit"]] == [a["to_state"] for a in mine]
