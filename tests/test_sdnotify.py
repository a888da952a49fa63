"""sd_notify over a test-owned NOTIFY_SOCKET, and the watchdog pings stopping on a stalled part."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import threading
import time

import pytest

from fieldrig.drivers.sim import sim_camera, sim_session
from fieldrig.live.acquisition import SharedTimebase
from fieldrig.live.adapters import AdapterEnvironment, build_adapters
from fieldrig.live.bus import PacketBus
from fieldrig.live.rig import LiveRig, RigSettings, clock_check
from fieldrig.live.shot import ShotWindow
from fieldrig.live.stall import Progress, StallDetector
from fieldrig.sdnotify import Notifier, WatchdogPinger

from ._live_doubles import FakeController, UniformRig


class Clock:
    """A monotonic clock the test steps."""

    def __init__(self) -> None:
        self.now = 1000.0
        self._lock = threading.Lock()

    def __call__(self) -> float:
        with self._lock:
            return self.now

    def step(self, seconds: float) -> None:
        with self._lock:
            self.now += seconds


@pytest.fixture
def notify_socket(tmp_path):
    """A datagram socket bound in tmp_path, as systemd's notify socket."""
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(10.0)
    yield path, sock
    sock.close()


def drain(sock: socket.socket) -> list[str]:
    """Every datagram waiting now."""
    messages = []
    sock.setblocking(False)
    try:
        while True:
            messages.append(sock.recv(4096).decode())
    except BlockingIOError:
        pass
    finally:
        sock.settimeout(10.0)
    return messages


def test_notifier_sends_key_value_lines_to_a_path_socket(notify_socket):
    path, sock = notify_socket
    notifier = Notifier(str(path))
    assert notifier.ready(status="up")
    assert sock.recv(4096) == b"READY=1\nSTATUS=up"
    assert notifier.notify(watchdog=1)
    assert sock.recv(4096) == b"WATCHDOG=1"
    assert notifier.stopping()
    assert sock.recv(4096) == b"STOPPING=1"
    notifier.close()


def test_notifier_reaches_an_abstract_socket():
    name = f"fieldrig-test-{os.getpid()}-{time.monotonic_ns()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(b"\0" + name.encode())
        sock.settimeout(10.0)
        assert Notifier("@" + name).ready()
        assert sock.recv(4096) == b"READY=1"


def test_notifier_is_inert_without_a_socket_and_says_so_once_when_it_is_gone(tmp_path, caplog):
    assert not Notifier(None).ready()
    gone = Notifier(str(tmp_path / "nobody-listens"))
    assert not gone.ready() and not gone.notify(watchdog=1)
    assert len([r for r in caplog.records if "cannot notify" in r.message]) == 1


def test_from_environment_takes_the_variables_out_of_the_environment(notify_socket):
    path, _ = notify_socket
    env = {"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "20000000", "WATCHDOG_PID": str(os.getpid())}
    notifier = Notifier.from_environment(env)
    assert notifier.address == str(path) and notifier.watchdog_interval_s == 20.0
    assert env == {}  # children (the offline analysis process) must not notify as the daemon
    other = Notifier.from_environment({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "20000000",
                                       "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.enabled and other.watchdog_interval_s is None


def test_pinger_pings_at_most_every_quarter_timeout(notify_socket):
    path, sock = notify_socket
    clock = Clock()
    pinger = WatchdogPinger(Notifier(str(path), watchdog_usec=4_000_000), clock)
    for _ in range(10):  # ten supervision passes within a quarter of the timeout: one ping
        pinger.ping()
        clock.step(0.05)
    clock.step(1.0)
    pinger.ping()
    assert drain(sock) == ["WATCHDOG=1", "WATCHDOG=1"] and pinger.pings == 2
    silent = WatchdogPinger(Notifier(str(path)), clock)  # no WatchdogSec: never pings
    silent.ping()
    assert drain(sock) == []


def test_stall_detector_counts_only_time_a_part_should_have_moved():
    clock = Clock()
    detector = StallDetector(10.0, clock)
    assert detector.update({"a": Progress(True, 1, "move")}) == {}
    clock.step(9.0)
    assert detector.update({"a": Progress(True, 1, "move")}) == {}
    clock.step(1.0)
    assert detector.update({"a": Progress(True, 1, "move")}) == {"a": "a stalled: did not move for 10 s"}
    assert detector.update({"a": Progress(True, 2, "move")}) == {}  # it moved
    clock.step(30.0)
    assert detector.update({"a": Progress(False, 2, "move")}) == {}  # nothing to do is no stall
    clock.step(5.0)
    assert detector.update({"a": Progress(True, 2, "move")}) == {}  # idle time does not count


# --- the rig's supervision --------------------------------------------------------------

class GatedData:
    """A camera's data source whose reads hang while the gate is shut (a hung driver)."""

    def __init__(self, data) -> None:
        self.data = data
        self.gate = threading.Event()
        self.gate.set()

    def read(self, timeout_s: float):
        self.gate.wait()
        return self.data.read(timeout_s)


class GatedExtractor:
    """A live consumer that takes packets only while its gate is open (a hung extractor)."""

    def __init__(self, station, machine, bus: PacketBus, settings: RigSettings) -> None:
        self.subscription = bus.subscribe("live", 1_000_000)
        self.gate = threading.Event()
        self.gate.set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        from fieldrig.live.bus import BusClosed

        while not self._stop.is_set():
            self.gate.wait()
            try:
                self.subscription.get(0.01)
            except BusClosed:
                return

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.gate.set()
        self.subscription.close()
        self._thread.join(5.0)

    def stats(self) -> dict:
        return {}

    def shot_summary(self, shot_id: str, timeout_s: float = 30.0) -> None:
        return None


@pytest.fixture
def watched_rig(station, tmp_path, notify_socket):
    """A rig on the sim adapter whose watchdog pings the test's socket, on a stepped clock."""
    path, sock = notify_socket
    clock = Clock()
    env = AdapterEnvironment(station, speed=10.0)
    session = sim_session(env, rig=UniformRig(station))
    adapters = build_adapters(station, env, {"sim": sim_camera})
    adapters["left"].data = GatedData(adapters["left"].data)
    pinger = WatchdogPinger(Notifier(str(path), watchdog_usec=4_000_000), clock)
    rig = LiveRig(station, adapters, FakeController(session.clock.now_us),
                  settings=RigSettings(shots_dir=tmp_path / "shots", min_free_bytes=0, assumed_rate_ev_s=1.0,
                              recorder_queue_events=200_000),
                  clock_factory=lambda camera, station: SharedTimebase(), sync_check=clock_check,
                  extractor_factory=GatedExtractor, watchdog=pinger.ping, clock=clock)
    rig.start()
    try:
        yield rig, clock, sock
    finally:
        adapters["left"].data.gate.set()
        with contextlib.suppress(ProcessLookupError):
            os.kill(rig.recorder.process.pid, signal.SIGCONT)
        rig.stop()


def step_until(clock: Clock, predicate, what: str, step_s: float = 1.0, timeout_s: float = 20.0) -> None:
    """Step the rig's clock once per real 20 ms until ``predicate()`` holds (the supervisor
    samples on its own schedule; the outcome does not depend on how fast it runs)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        clock.step(step_s)
        time.sleep(0.02)


def stall_and_recover(rig, clock, sock, part: str, stall, resume) -> None:
    step_until(clock, lambda: "WATCHDOG=1" in drain(sock), "a first watchdog ping")
    stall()
    step_until(clock, lambda: part in rig.stalled, f"{part} found stalled")
    assert any(line.startswith(f"{part} stalled") for line in rig.faults())
    drain(sock)  # pings sent before the stall was found
    seen = rig.stalled[part]
    step_until(clock, lambda: rig.stalled.get(part, seen) != seen, "more supervision passes")
    assert drain(sock) == []  # stalled: no ping, however long
    resume()
    step_until(clock, lambda: "WATCHDOG=1" in drain(sock), "pings again after the part resumed")
    assert part not in rig.stalled


def test_a_hung_camera_stops_the_watchdog_pings_and_healthz_names_it(watched_rig):
    from fastapi import Response

    from fieldrig.service.routers.health import healthz

    rig, clock, sock = watched_rig
    gate = rig.workers["left"].adapter.data.gate

    def resume() -> None:
        response = Response()
        health = healthz(rig, response)
        assert response.status_code == 503 and "camera 'left' stalled" in health.detail
        gate.set()

    stall_and_recover(rig, clock, sock, "camera 'left'", gate.clear, resume)


def test_a_hung_live_extractor_stops_the_watchdog_pings(watched_rig):
    rig, clock, sock = watched_rig
    gate = rig.extractor.gate
    stall_and_recover(rig, clock, sock, "live extractor", gate.clear, gate.set)


def test_a_hung_recorder_process_stops_the_watchdog_pings(watched_rig):
    rig, clock, sock = watched_rig
    pid = rig.recorder.process.pid

    def hang_the_recorder_in_a_shot() -> None:  # stopped, as a process stuck in a write
        rig.arm(ShotWindow(pre_trigger_ms=10, post_trigger_ms=60_000), "tester")
        os.kill(pid, signal.SIGSTOP)
        rig.fire("tester")

    stall_and_recover(rig, clock, sock, "recorder", hang_the_recorder_in_a_shot,
                      lambda: os.kill(pid, signal.SIGCONT))


def test_a_blocked_http_loop_stops_the_watchdog_pings(watched_rig):
    rig, clock, sock = watched_rig
    beats = {"n": 0, "blocked": False}

    def loop_progress() -> Progress:  # as the daemon's heartbeat task: moves unless blocked
        if not beats["blocked"]:
            beats["n"] += 1
        return Progress(True, beats["n"], "beat")

    rig.watched["HTTP loop"] = loop_progress
    stall_and_recover(rig, clock, sock, "HTTP loop", lambda: beats.update(blocked=True),
                      lambda: beats.update(blocked=False))
