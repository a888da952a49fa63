"""kill -9 in the middle of a shot: the file stays readable, holding what was flushed."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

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


def test_shot_file_survives_kill_9(tmp_path):
    station, tokens = light_station_and_token(tmp_path)
    port = _free_port()
    env = {**os.environ, "FIELDRIG_FLUSH_INTERVAL_S": "0.2"}
    daemon = subprocess.Popen(
        [sys.executable, "-m", "fieldrig", "serve", "--station", str(station), "--tokens", str(tokens),
         "--port", str(port), "--shots-dir", str(tmp_path / "shots")],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    headers = {"Authorization": "Bearer k"}
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as client:
            deadline = time.monotonic() + 90
            while True:
                try:
                    armed = client.post("/api/v1/arm", json={"post_trigger_ms": 30_000}, headers=headers)
                    if armed.status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                assert time.monotonic() < deadline, "daemon never armed"
                time.sleep(0.5)
            shot_id = armed.json()["shot_id"]
            client.post("/api/v1/fire", headers=headers)
            path = tmp_path / "shots" / f"{shot_id}.h5"
            # Read it while it is written (SWMR) until every camera's data shows.
            while not _every_camera_flushed(path):
                assert time.monotonic() < deadline + 60, "no flushed data from every camera"
                time.sleep(0.5)
    finally:
        daemon.send_signal(signal.SIGKILL)
        daemon.wait(10)
    from fieldrig.recording import ShotReader

    with ShotReader(tmp_path / "shots" / f"{shot_id}.h5") as shot:
        assert not shot.complete
        for camera in ("left", "middle", "right"):
            assert shot.event_count(camera) > 0
            t = shot.events(camera)["t"]
            assert (t[1:] >= t[:-1]).all()
