"""The daemon over real HTTP on loopback, the whole rig simulated (sim rig, pulse box on TCP).

One daemon serves the module; the tests run in order, the faults last (a camera
unplugged and the serial line gone stay so).
"""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import uvicorn

from fieldrig.commands.serve import compose_rig
from fieldrig.service.app import create_app
from fieldrig.service.auth import hash_token
from fieldrig.service.settings import ServiceSettings

from ._live_doubles import shot_writer_where_the_disk_fills

OPERATOR, VIEWER = "op-secret-1", "view-secret-2"
# A lighter blast than the default scene (no flash, no cloud, fewer events per pixel)
# so that the shot runs near real time on a loaded 2-core machine.
LIGHT_SIM = {"flash": False, "cloud": False, "front_events_per_pixel": 2.0, "hot_pixels": 5,
             "background_hz": 0.2}
WINDOW = {"pre_trigger_ms": 10, "post_trigger_ms": 32}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout_s=60.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def daemon(station, tmp_path_factory):
    root = tmp_path_factory.mktemp("daemon")
    tokens = root / "tokens.toml"
    tokens.write_text(f'[[token]]\nname = "bunker"\nrole = "operator"\nsha256 = "{hash_token(OPERATOR)}"\n'
                      f'[[token]]\nname = "laptop"\nrole = "viewer"\nsha256 = "{hash_token(VIEWER)}"\n')
    light = station.model_copy(update={"sim": LIGHT_SIM})
    # Half real time, no age bound on live packets and no thinning: these tests check
    # behaviour, and the live-vs-offline comparison needs an extractor that read every
    # event, even on a loaded CI machine (the bench measures latency, skips and thinning).
    settings = ServiceSettings(station=Path("unused.toml"), port=_free_port(), tokens_file=tokens,
                               shots_dir=root / "shots", speed=0.5, flush_interval_s=0.2,
                               live_max_age_s=60.0, live_max_keep_every=1)
    app = create_app(lambda s: compose_rig(light, s), settings)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=settings.port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{settings.port}"
    wait_for(lambda: server.started, what="uvicorn start")
    rig = app.state.rig
    with httpx.Client(base_url=base, timeout=30.0) as client:
        # Every camera streams and its clock is fitted before the tests arm.
        wait_for(lambda: client.get("/healthz").status_code == 200, what="healthy rig")
        wait_for(lambda: all(w.stats.clock_locked and w.stats.events for w in rig.workers.values()),
                 what="clocks locked")
        yield client, rig, base
    server.should_exit = True
    thread.join(15)


def auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_tokens_and_roles(daemon):
    client, _, _ = daemon
    missing = client.get("/api/v1/status")
    assert missing.status_code == 401 and missing.headers["www-authenticate"] == "Bearer"
    assert "missing bearer token" in missing.json()["detail"]
    wrong = client.get("/api/v1/status", headers=auth("nope"))
    assert wrong.status_code == 401 and wrong.json()["detail"] == "unknown bearer token"
    forbidden = client.post("/api/v1/arm", json=WINDOW, headers=auth(VIEWER))
    assert forbidden.status_code == 403
    assert "'operator' required" in forbidden.json()["detail"] and "laptop" in forbidden.json()["detail"]
    assert client.get("/api/v1/status", headers=auth(VIEWER)).status_code == 200
    assert client.get("/openapi.json").json()["paths"].keys() >= {
        "/api/v1/arm", "/api/v1/disarm", "/api/v1/sync-check", "/api/v1/status", "/api/v1/live",
        "/api/v1/shots", "/api/v1/shots/{shot_id}", "/api/v1/shots/{shot_id}/file"}


def test_health_metrics_and_page(daemon):
    client, _, _ = daemon
    health = client.get("/healthz").json()
    assert health["ok"] and health["state"] == "idle"
    metrics = client.get("/metrics").text
    assert 'fieldrig_camera_events_total{camera="middle"}' in metrics
    assert 'fieldrig_bus_dropped_events_total{consumer="recorder"} 0' in metrics
    assert "fieldrig_live_keep_every 1" in metrics  # the daemon's live extractor never thins
    assert "fieldrig_faults 0" in metrics
    assert "fieldrig live" in client.get("/").text


def test_sync_check_passes_on_the_simulated_rig(daemon):
    client, _, _ = daemon
    report = client.post("/api/v1/sync-check", headers=auth(OPERATOR)).json()
    assert report["ok"], report["detail"]
    assert report["method"] == "led"
    assert set(report["cameras"]) == {"left", "middle", "right"}


class LiveReader(threading.Thread):
    """Reads the SSE stream into a list of updates."""

    def __init__(self, base: str) -> None:
        super().__init__(daemon=True)
        self.base, self.updates, self.stop = base, [], threading.Event()

    def run(self) -> None:
        with httpx.Client(base_url=self.base, timeout=30) as client, \
                client.stream("GET", "/api/v1/live", headers=auth(VIEWER)) as reply:
            for line in reply.iter_lines():
                if line.startswith("data: "):
                    self.updates.append((time.monotonic(), json.loads(line[6:])))
                if self.stop.is_set():
                    return


def test_shot_end_to_end(daemon):
    client, rig, base = daemon
    reader = LiveReader(base)
    reader.start()
    armed = client.post("/api/v1/arm", json={**WINDOW, "label": "dry run"}, headers=auth(OPERATOR))
    assert armed.status_code == 200, armed.text
    shot_id = armed.json()["shot_id"]
    again = client.post("/api/v1/arm", json=WINDOW, headers=auth(OPERATOR))
    assert again.status_code == 409 and "disarm it first" in again.json()["detail"]
    time.sleep(0.1)
    assert client.post("/api/v1/fire", headers=auth(OPERATOR)).status_code == 200
    summary_reply = wait_for(
        lambda: (r := client.get(f"/api/v1/shots/{shot_id}", headers=auth(VIEWER))).status_code == 200
        and r, what="shot summary")
    reader.stop.set()
    summary = summary_reply.json()
    assert summary["ended_by"] == "window complete" and summary["fault"] is None
    # The summary is written while finalizing; the move to idle follows it.
    assert [a["to_state"] for a in summary["audit"]] == ["armed", "triggered", "recording",
                                                         "finalizing"]
    assert summary["audit"][0]["actor"] == "bunker"
    wait_for(lambda: rig.machine.state.value == "idle", what="idle after the shot")
    audit = (rig.settings.shots_dir / "audit.jsonl").read_text().splitlines()
    assert json.loads(audit[-1])["to_state"] == "idle" and json.loads(audit[-1])["shot_id"] == shot_id
    for camera in ("left", "middle", "right"):
        assert summary["cameras"][camera]["recorder_dropped"] == 0
        assert summary["cameras"][camera]["events"] > 10_000
    # Live estimates came over the stream while the shot ran.
    live = [u for _, u in reader.updates if u["estimates"] and u["estimates"]["shot_id"] == shot_id]
    assert live, "no live estimate arrived"
    radii = [c["radius_m"] for u in live for c in u["estimates"]["cameras"].values() if c["radius_m"]]
    assert radii and 2.0 < max(radii) < 14.0
    assert all(u["extractor"]["keep_every"] == 1 for _, u in reader.updates)
    assert summary["live"]["thinned_events"] == 0
    # The summary states live against offline at the same distances.
    comparison = {row["distance_m"]: row for row in summary["live_vs_offline"]}
    offline = {row["distance_m"]: row["velocity_mps"] for row in summary["offline"]["velocity_at"]}
    assert offline[4.0] == pytest.approx(398.8, rel=0.03)
    for distance in (4.0, 6.0, 8.0):  # observed: live 0.1-0.6 % above offline
        assert comparison[distance]["offline_mps"] == offline[distance]
        assert comparison[distance]["live_mps"] == pytest.approx(offline[distance], rel=0.01)
    # The file is complete, valid, and served.
    from fieldrig.recording import ShotReader

    reply = client.get(f"/api/v1/shots/{shot_id}/file", headers=auth(VIEWER))
    assert reply.status_code == 200 and reply.headers["content-type"] == "application/x-hdf5"
    path = rig.settings.shots_dir / f"{shot_id}.h5"
    assert len(reply.content) == path.stat().st_size
    with ShotReader(path) as shot:
        assert shot.complete and shot.fire_time_us == summary["fire_time_us"]
        t = shot.events("middle")["t"]
        assert np.all(np.diff(t) >= 0)
        assert t[0] >= summary["fire_time_us"] - 10_000 and t[-1] < summary["fire_time_us"] + 32_000
    listed = client.get("/api/v1/shots", headers=auth(VIEWER)).json()["shots"]
    assert listed[0]["shot_id"] == shot_id
    # The LED check ran while armed: in the summary, and in the file with its events,
    # where `fieldrig sync-check` reruns it (docs/sync.md).
    from fieldrig.cli import main
    from fieldrig.sync.stored import load_check

    assert summary["sync_check"]["ok"] and summary["sync_check"]["method"] == "led"
    from fieldrig.recording import ShotReader

    with ShotReader(path) as reader:
        stored = load_check(reader)
    assert stored is not None and stored.when.startswith("while armed")
    assert all(len(stored.events[c]) > 0 for c in ("left", "middle", "right"))
    assert main(["sync-check", str(path)]) == 0


def test_arm_refused_without_disk_room(daemon):
    client, rig, _ = daemon
    keep = rig.settings.min_free_bytes
    rig.settings.min_free_bytes = 1 << 60
    try:
        refused = client.post("/api/v1/arm", json=WINDOW, headers=auth(OPERATOR))
    finally:
        rig.settings.min_free_bytes = keep
    assert refused.status_code == 409
    assert any("MB free" in r for r in refused.json()["reasons"])


def test_stalled_live_client_does_not_stall_the_daemon(daemon):
    client, _, base = daemon
    stalled = socket.create_connection(("127.0.0.1", int(base.rsplit(":", 1)[1])))
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stalled.sendall(f"GET /api/v1/live HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {VIEWER}\r\n\r\n".encode())
    try:
        time.sleep(1.0)  # never read: its send buffer fills
        reader = LiveReader(base)
        reader.start()
        wait_for(lambda: len(reader.updates) >= 5, what="updates to a reading client")
        reader.stop.set()
        assert client.get("/api/v1/status", headers=auth(VIEWER)).status_code == 200
        armed = client.post("/api/v1/arm", json=WINDOW, headers=auth(OPERATOR))
        assert armed.status_code == 200, armed.text
        assert client.post("/api/v1/disarm", headers=auth(OPERATOR)).json()["disarmed"]
    finally:
        stalled.close()


def test_disk_full_mid_shot_ends_in_a_visible_fault_with_a_valid_file(daemon):
    client, rig, _ = daemon
    real_factory = rig.recorder.writer_factory
    # The writer runs in the recorder's process: it finds the disk full by a file's presence.
    rig.recorder.writer_factory = shot_writer_where_the_disk_fills
    (rig.settings.shots_dir / "disk-full").touch()
    try:
        window = {**WINDOW, "post_trigger_ms": 2000}  # the fault comes long before its end
        shot_id = client.post("/api/v1/arm", json=window, headers=auth(OPERATOR)).json()["shot_id"]
        time.sleep(0.05)
        client.post("/api/v1/fire", headers=auth(OPERATOR))
        summary = wait_for(lambda: rig.shot_summary(shot_id), what="fault summary")
    finally:
        rig.recorder.writer_factory = real_factory
        (rig.settings.shots_dir / "disk-full").unlink(missing_ok=True)
    assert summary["ended_by"] == "fault" and "No space left" in summary["fault"]
    status = client.get("/api/v1/status", headers=auth(VIEWER)).json()
    assert status["shot"]["state"] == "idle" and "No space left" in status["shot"]["last_fault"]
    health = client.get("/healthz")
    assert health.status_code == 503 and not health.json()["ok"]
    assert any(f.startswith(f"shot {shot_id} failed") and "No space left" in f
               for f in health.json()["faults"])
    assert health.json()["faults"] == status["faults"]
    listed = client.get("/api/v1/shots", headers=auth(VIEWER)).json()["shots"]
    assert listed[0]["shot_id"] == shot_id and listed[0]["complete"] is False
    assert "No space left" in listed[0]["reason"]
    assert not list(rig.settings.shots_dir.glob("*.partial"))
    from fieldrig.recording import ShotReader

    with ShotReader(rig.settings.shots_dir / f"{shot_id}.h5") as shot:
        assert all(shot.event_count(camera) > 0 for camera in rig.workers)


def test_serial_line_dropped_while_armed_disarms_until_acknowledged(daemon):
    client, rig, _ = daemon
    armed = client.post("/api/v1/arm", json=WINDOW, headers=auth(OPERATOR))
    assert armed.status_code == 200, armed.text
    rig.controller.sim_box.drop_line()  # the USB cable pulled and plugged back
    wait_for(lambda: rig.machine.state.value == "idle", what="disarm on line loss")
    status = client.get("/api/v1/status", headers=auth(VIEWER)).json()
    assert "pulse controller" in status["shot"]["last_fault"]
    assert status["controller"]["line_faults"] >= 1
    assert rig.machine.recent()[-1].actor == "system"
    # The box latches the fault: no arming until an operator acknowledges it.
    wait_for(lambda: client.get("/api/v1/status", headers=auth(VIEWER)).json()["controller"]["detail"]
             .count("error"), what="latched controller error")
    refused = client.post("/api/v1/arm", json=WINDOW, headers=auth(OPERATOR))
    assert refused.status_code == 409
    recovered = wait_for(lambda: (r := client.post("/api/v1/controller/recover",
                                                   headers=auth(OPERATOR))).status_code == 200 and r,
                         what="controller recovery")
    assert recovered.json()["connected"]
    armed = client.post("/api/v1/arm", json=WINDOW, headers=auth(OPERATOR))
    assert armed.status_code == 200, armed.text
    assert client.post("/api/v1/disarm", headers=auth(OPERATOR)).json()["disarmed"]


def test_camera_unplugged_mid_shot(daemon):
    client, rig, _ = daemon
    shot_id = client.post("/api/v1/arm", json={**WINDOW, "post_trigger_ms": 200},
                          headers=auth(OPERATOR)).json()["shot_id"]
    time.sleep(0.05)
    client.post("/api/v1/fire", headers=auth(OPERATOR))
    wait_for(lambda: rig.machine.state.value == "recording", what="recording")
    rig.environment.shared["sim"].unplugged.add("left")
    summary = wait_for(lambda: rig.shot_summary(shot_id), what="summary")
    assert summary["ended_by"] == "window complete"
    assert summary["cameras"]["left"]["state"] == "lost"
    assert summary["cameras"]["middle"]["events"] > summary["cameras"]["left"]["events"]
    health = client.get("/healthz")
    assert health.status_code == 503 and "left" in health.json()["detail"]
    refused = client.post("/api/v1/arm", json=WINDOW, headers=auth(OPERATOR))
    assert refused.status_code == 409 and "camera 'left' is lost" in refused.json()["detail"]




def test_the_http_loop_beats_for_the_watchdog(daemon):
    _, rig, _ = daemon
    probe = rig.watched["HTTP loop"]
    first = probe().marker
    wait_for(lambda: probe().marker != first, timeout_s=10, what="a heartbeat of the event loop")
