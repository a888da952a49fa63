"""Replay adapter: .raw and shot files come back packet by packet, exactly, in order."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fieldrig.drivers.replay import replay_camera
from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE
from fieldrig.live.adapters import AdapterEnvironment, CameraError, settings_of

SPEED = 200.0


def synthetic(n=20_000, span_us=200_000, seed=3):
    rng = np.random.default_rng(seed)
    events = np.zeros(n, EVENT_DTYPE)
    events["t"] = np.sort(rng.integers(10, span_us, n))
    events["x"] = rng.integers(0, 1280, n)
    events["y"] = rng.integers(0, 720, n)
    events["p"] = rng.integers(0, 2, n)
    rises = np.arange(1000, span_us, 1000)
    triggers = np.zeros(2 * len(rises), TRIGGER_DTYPE)
    triggers["t"] = np.stack([rises, rises + 100], 1).ravel()
    triggers["p"] = np.tile([1, 0], len(rises))
    return events, triggers


def play(station, options):
    camera = station.camera[0].model_copy(update={"driver": "replay", "options": options})
    adapter = replay_camera(camera, AdapterEnvironment(station, speed=SPEED))
    adapter.acquire.open()
    adapter.acquire.configure(settings_of(camera))
    adapter.acquire.start()
    packets = []
    while True:
        try:
            packet = adapter.data.read(1.0)
        except EOFError:
            break
        if packet is not None:
            packets.append(packet)
    return adapter, packets


def check_stream(packets, events, triggers):
    got = np.concatenate([p.events for p in packets])
    got_triggers = np.concatenate([p.triggers for p in packets])
    np.testing.assert_array_equal(got, events)
    np.testing.assert_array_equal(got_triggers["t"], triggers["t"])
    for a, b in itertools.pairwise(packets):
        assert a.t_end == b.t_start  # contiguous spans: time advances even without events
    for p in packets:
        assert np.all((p.events["t"] >= p.t_start) & (p.events["t"] < p.t_end))


def test_replays_an_evt3_raw_file_exactly(station, tmp_path):
    from fieldrig.formats import write_evt3

    events, triggers = synthetic()
    path = tmp_path / "cam.raw"
    write_evt3(path, events, triggers, width=1280, height=720)
    adapter, packets = play(station, {"file": str(path), "device": {"packet_us": 2000}})
    assert adapter.sync.mode == "pulse" or station.camera[0].role == "master"
    check_stream(packets, events, triggers)
    assert len(packets) >= 200_000 // (2000 * 20)  # catch-up packets hold at most 20 spans


def test_replays_a_shot_file_on_the_master_timeline(station, tmp_path):
    from fieldrig.recording import ShotWriter

    events, triggers = synthetic(seed=4)
    path = tmp_path / "shot.h5"
    with ShotWriter(path, station, "s1") as writer:
        writer.append("middle", events, triggers)
    name = station.camera[0].name
    adapter, packets = play(station, {"file": str(path), "device": {"camera": "middle"}})
    assert adapter.sync.mode == "master"
    assert all(p.camera == name for p in packets)
    check_stream(packets, events, triggers)


@pytest.mark.parametrize("options,message", [
    ({}, "options.file is required"),
    ({"file": "/nonexistent/x.raw"}, "no such file"),
    ({"file": __file__}, "not a .raw or shot"),
    ({"file": __file__, "device": {"bogus": 1}}, "unknown device option"),
    ({"file": __file__, "biases": {"diff_on": 3}}, "cannot change a recording"),
])
def test_configuration_errors_name_the_camera(station, options, message):
    camera = station.camera[0].model_copy(update={"driver": "replay", "options": options})
    adapter = replay_camera(camera, AdapterEnvironment(station))
    with pytest.raises(CameraError, match=message) as error:
        adapter.acquire.configure(settings_of(camera))
    assert repr(camera.name) in str(error.value)
