"""Shot state machine, audit log and pre-trigger ring."""

from __future__ import annotations

import json
from datetime import UTC, datetime

import numpy as np
import pytest

from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE, Packet
from fieldrig.live.ring import PreTriggerRing
from fieldrig.live.shot import ShotMachine, ShotState, ShotWindow, TransitionRefused, shot_id_for


def test_lifecycle_is_audited_with_actor_and_reason(tmp_path):
    machine = ShotMachine(tmp_path / "audit.jsonl")
    machine.begin("s1", ShotWindow(label="dry run"), "alice", "armed")
    machine.fire_time_us = 123
    for to, actor in [(ShotState.TRIGGERED, "controller"), (ShotState.RECORDING, "recorder"),
                      (ShotState.FINALIZING, "recorder"), (ShotState.IDLE, "recorder")]:
        machine.transition(to, actor, "step")
    lines = [json.loads(line) for line in (tmp_path / "audit.jsonl").read_text().splitlines()]
    assert [(x["from_state"], x["to_state"], x["actor"]) for x in lines] == [
        ("idle", "armed", "alice"), ("armed", "triggered", "controller"),
        ("triggered", "recording", "recorder"), ("recording", "finalizing", "recorder"),
        ("finalizing", "idle", "recorder")]
    assert all(x["shot_id"] == "s1" for x in lines)
    assert machine.state == ShotState.IDLE and machine.shot_id is None
    assert len(machine.recent("s1")) == 5


def test_refuses_transitions_that_skip_states():
    machine = ShotMachine()
    with pytest.raises(TransitionRefused, match="idle to recording"):
        machine.transition(ShotState.RECORDING, "x", "y")
    machine.begin("s", ShotWindow(), "a", "r")
    with pytest.raises(TransitionRefused, match="disarm it first"):
        machine.begin("t", ShotWindow(), "a", "r")
    with pytest.raises(TransitionRefused, match="not recording"):
        machine.transition(ShotState.IDLE, "a", "r", expect={ShotState.RECORDING})
    machine.transition(ShotState.IDLE, "bob", "disarm")  # disarm from any state
    assert machine.state == ShotState.IDLE


def test_shot_ids_sort_by_time_and_are_safe_file_names():
    now = datetime(2026, 3, 4, 5, 6, 7, tzinfo=UTC)
    assert shot_id_for("Test 3 / 600 g", now) == "20260304T050607Z-Test-3-600-g"
    assert shot_id_for("", now) == "20260304T050607Z"
    assert shot_id_for("../../etc", now) == "20260304T050607Z-etc"


def _packet(camera, t0, t1):
    events = np.zeros(t1 - t0, EVENT_DTYPE)
    events["t"] = np.arange(t0, t1)
    return Packet(camera, events, np.zeros(0, TRIGGER_DTYPE), t0, t1)


def test_ring_keeps_the_newest_span_per_camera():
    ring = PreTriggerRing(span_us=3000)
    for k in range(10):
        ring.push(_packet("a", 1000 * k, 1000 * (k + 1)))
        ring.push(_packet("b", 1000 * k + 500, 1000 * (k + 1) + 500))
    since = ring.since(0)
    # Packets ending before newest - span are gone; enough is kept to cover the span.
    assert [p.t_start for p in since["a"]] == [7000, 8000, 9000]
    assert ring.oldest_us() == {"a": 7000, "b": 7500}
    assert ring.events == 6 * 1000
    assert [p.t_start for p in ring.since(8500)["a"]] == [8000, 9000]
    ring.clear()
    assert ring.events == 0 and ring.since(0) == {}
