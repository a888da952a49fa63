"""The daemon under a service manager's eyes: READY and WATCHDOG on a test-owned NOTIFY_SOCKET,
and SIGTERM in the middle of a shot closing the file within the unit's TimeoutStopSec."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time

import httpx

from .conftest import REPO
from .test_service_crash import _free_port, light_station_and_token


def _unit_seconds(key: str) -> float:
    unit = (REPO / "systemd/fieldrig.service").read_text()
    return float(re.search(rf"^{key}=(\d+)$", unit, re.MULTILINE).group(1))


def _wait_for_message(sock: socket.socket, wanted: str, deadline: float, seen: list[str]) -> None:
    while True:
        sock.settimeout(max(0.1, deadline - time.monotonic()))
        with contextlib.suppress(TimeoutError):
            seen.extend(sock.recv(4096).decode().splitlines())
        if wanted in seen:
            return
        assert time.monotonic() < deadline, f"no {wanted} from the daemon (got {seen})"


def test_sigterm_during_a_shot_closes_the_file_in_time_and_notify_says_each_step(tmp_path):
    station, tokens = light_station_and_token(tmp_path)
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify"))
    port = _free_port()
    env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "2000000",
           "FIELDRIG_FLUSH_INTERVAL_S": "0.2"}
    env.pop("WATCHDOG_PID", None)
    log_path = tmp_path / "daemon.log"
    with log_path.open("w") as log_file:  # a file: an undrained pipe would block the daemon
        daemon = subprocess.Popen(
            [sys.executable, "-m", "fieldrig", "serve", "--station", str(station), "--tokens",
             str(tokens), "--port", str(port), "--shots-dir", str(tmp_path / "shots")],
            env=env, stdout=subprocess.DEVNULL, stderr=log_file)
    headers = {"Authorization": "Bearer k"}
    seen: list[str] = []
    try:
        deadline = time.monotonic() + 120
        _wait_for_message(notify, "READY=1", deadline, seen)
        _wait_for_message(notify, "WATCHDOG=1", deadline, seen)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as client:
            assert client.get("/healthz").status_code in (200, 503)  # READY: the port listens
            while (armed := client.post("/api/v1/arm", json={"post_trigger_ms": 30_000},
                                        headers=headers)).status_code != 200:
                assert time.monotonic() < deadline, f"daemon never armed: {armed.text}"
                time.sleep(0.2)
            shot_id = armed.json()["shot_id"]
            client.post("/api/v1/fire", headers=headers).raise_for_status()
            # In the middle of the shot's 30 s window: recording, and flushed at least once.
            while (state := client.get("/api/v1/status", headers=headers).json())["shot"]["state"] \
                    != "recording" or state["recorder"]["flushes"] < 2:
                assert time.monotonic() < deadline, f"the shot never recorded: {state['shot']}"
                time.sleep(0.1)
        stop_started = time.monotonic()
        daemon.send_signal(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            daemon.wait(_unit_seconds("TimeoutStopSec"))
        stopped_in = time.monotonic() - stop_started
    except AssertionError as error:  # what the daemon said is what explains it
        raise AssertionError(f"{error}\nthe daemon's log ends:\n{log_path.read_text()[-4000:]}") from None
    finally:
        killed = daemon.poll() is None
        if killed:  # as systemd would after TimeoutStopSec
            daemon.kill()
            daemon.wait(10)
    log = log_path.read_text()
    assert not killed, f"not stopped within TimeoutStopSec; the daemon's log ends:\n{log[-4000:]}"
    _wait_for_message(notify, "STOPPING=1", time.monotonic() + 5, seen)
    notify.close()
    assert daemon.returncode in (0, -signal.SIGTERM), log[-3000:]
    assert stopped_in < _unit_seconds("TimeoutStopSec")
    import h5py
    import hdf5plugin  # noqa: F401  (the events are Bitshuffle+LZ4)

    with h5py.File(tmp_path / "shots" / f"{shot_id}.h5", "r") as f:
        assert f.attrs["complete"]
        for camera in ("left", "middle", "right"):
            t = f[f"cameras/{camera}/events"]["t"]
            assert len(t) > 0 and (t[1:] >= t[:-1]).all()
