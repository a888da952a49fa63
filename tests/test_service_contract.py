"""The daemon's HTTP contract against hostile and empty bodies, its OpenAPI and /metrics.

A daemon of its own (the simulated rig on loopback, as in test_service_http): the
schemathesis run at the end arms, fires and disarms at random.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from prometheus_client.parser import text_string_to_metric_families

from fieldrig.service.errors import Refusal

from . import test_service_http
from .test_service_http import OPERATOR, WINDOW, auth, wait_for

daemon = test_service_http.daemon  # the same fixture: a daemon for this module

SCHEMATHESIS = Path(sys.executable).with_name("st")
HOSTILE_BODIES = [
    b"NaN", b"Infinity", b"-Infinity", b"1e309", b"[]", b'"x"', b"{",
    b'{"pre_trigger_ms": NaN}', b'{"post_trigger_ms": Infinity}', b'{"timeout_s": -Infinity}',
    b'{"pre_trigger_ms": 1e309}', b'{"label": "\\ud800"}', b'{"label": "a\\u0000b"}',
    b'{"label": "\\udfff\\ud800", "pre_trigger_ms": NaN}', b'{"label": 5}', b'{"label": true}',
    b'{"pre_trigger_ms": true}', b'{"pre_trigger_ms": "5"}', b'{"unknown": 1}',
    b'{"label": "' + b"x" * 100_000 + b'"}', b"[" * 100_000 + b"]" * 100_000, b"\xff\xfe\x00",
    b'{"post_trigger_ms": 99999999999999999999999999999999999999}',
]


def _operation(schema: dict, method: str, path: str) -> dict:
    return schema["paths"][path][method]


def _metrics(client) -> dict[str, list]:
    reply = client.get("/metrics")
    assert reply.status_code == 200
    return {family.name: family.samples for family in text_string_to_metric_families(reply.text)}


@pytest.mark.parametrize("body", HOSTILE_BODIES, ids=lambda b: b[:40].decode("latin-1"))
def test_no_body_makes_a_server_error(daemon, body):
    client, _, _ = daemon
    reply = client.post("/api/v1/arm", content=body, headers={**auth(OPERATOR),
                                                              "Content-Type": "application/json"})
    documented = _operation(client.get("/openapi.json").json(), "post", "/api/v1/arm")["responses"]
    assert reply.status_code in (400, 422), reply.text[:300]
    assert str(reply.status_code) in documented
    assert "detail" in reply.json()


def test_every_status_the_api_answers_is_documented(daemon):
    client, _, _ = daemon
    schema = client.get("/openapi.json").json()
    for path, operations in schema["paths"].items():
        for method, operation in operations.items():
            codes = set(operation["responses"])
            if operation.get("security"):
                assert {"401", "403"} <= codes, (method, path)
            if "parameters" in operation or "requestBody" in operation:
                assert "422" in codes, (method, path)
    assert {"400", "409", "422"} <= set(_operation(schema, "post", "/api/v1/arm")["responses"])
    for path in ("/api/v1/fire", "/api/v1/controller/recover"):
        assert "409" in _operation(schema, "post", path)["responses"]
    for path in ("/api/v1/shots/{shot_id}", "/api/v1/shots/{shot_id}/file"):
        assert "404" in _operation(schema, "get", path)["responses"]
    assert "503" in _operation(schema, "get", "/healthz")["responses"]
    refusal = schema["components"]["schemas"]["Refusal"]
    assert set(refusal["required"]) == {"detail", "reasons"}


def test_arm_without_a_body_takes_the_documented_defaults_and_a_409_is_a_refusal(daemon):
    client, _, _ = daemon
    schema = client.get("/openapi.json").json()
    documented = {name: field["default"] for name, field
                  in schema["components"]["schemas"]["ArmRequest"]["properties"].items()}
    armed = client.post("/api/v1/arm", headers=auth(OPERATOR))
    assert armed.status_code == 200, armed.text
    try:
        assert armed.json()["window"] == documented
        again = client.post("/api/v1/arm", json=WINDOW, headers=auth(OPERATOR))
        assert again.status_code == 409
        refusal = Refusal.model_validate(again.json())
        assert set(again.json()) == {"detail", "reasons"}
        assert refusal.reasons and refusal.detail == "; ".join(refusal.reasons)
    finally:
        assert client.post("/api/v1/disarm", headers=auth(OPERATOR)).json()["disarmed"]


def test_metrics_parse_before_and_after_a_shot(daemon):
    client, rig, _ = daemon
    assert rig.shots_finalized == 0
    before = _metrics(client)
    assert before["fieldrig_shots_finalized"][0].value == 0
    assert before["fieldrig_live_latency_p99_seconds"] == []  # no shot measured yet
    assert {s.labels["camera"] for s in before["fieldrig_camera_events"]} == {"left", "middle", "right"}
    shot_id = client.post("/api/v1/arm", json=WINDOW, headers=auth(OPERATOR)).json()["shot_id"]
    assert client.post("/api/v1/fire", headers=auth(OPERATOR)).status_code == 200
    wait_for(lambda: rig.shot_summary(shot_id), what="shot summary")
    wait_for(lambda: rig.machine.state.value == "idle", what="idle after the shot")
    after = _metrics(client)
    assert after["fieldrig_shots_finalized"][0].value == 1
    [latency] = after["fieldrig_live_latency_p99_seconds"]
    assert latency.value > 0
    assert [s.value for s in after["fieldrig_shot_state"] if s.labels["state"] == "idle"] == [1]


def test_schemathesis_finds_nothing(daemon, tmp_path):
    """Every check of schemathesis, over every operation but the endless live stream
    (test_service_http reads it), with a bounded number of examples per operation."""
    _, _, base = daemon
    command = [str(SCHEMATHESIS), "run", f"{base}/openapi.json", "--checks", "all",
               "-H", f"Authorization: Bearer {OPERATOR}", "--exclude-path", "/api/v1/live",
               "--max-examples", "25", "--workers", "1", "--seed", "1", "--request-timeout", "30",
               "--no-color"]
    run = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:]


def test_the_docs_give_the_port_the_daemon_listens_on():
    from fieldrig.service.settings import ServiceSettings

    port = ServiceSettings.model_fields["port"].default
    root = Path(__file__).resolve().parents[1]
    assert f"127.0.0.1:{port} unless configured" in (root / "README.md").read_text()
    assert f"[--port {port}]" in (root / "docs" / "daemon.md").read_text()
