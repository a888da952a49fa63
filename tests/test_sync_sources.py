"""Clock sources end to end (docs/sync.md): simulated three-camera shots with each clock
source, written to EVT3 and analysed through `fieldrig analyze --raw`, against the truth.

One scene (seed 5) serves the coded, plain and flash cases: the cameras' free-running
clocks and events are the same, only what reaches trigger-in differs
(``SimRig.triggers`` of a rig with that ``clock_source``). The cable case is its own
shot (every camera on the master clock).
"""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from fieldrig import physics
from fieldrig.cli import main
from fieldrig.formats import write_evt3

from .conftest import DEFAULT_STATION

SEED = 5
DURATION_MS = 24.0
"""The front passes 8 m 16.9 ms after detonation; the local fit there needs a bit beyond."""
PRE_TRIGGER_MS = 2.0
FIRE_US = 1_000_000
PLAIN_EPOCH_US = FIRE_US - 500
"""The plain train starts 1.5 ms into the recording: its first pulse is pulse 0."""


def _config(**sim):
    from fieldrig.sim import SimConfig

    return SimConfig(seed=SEED, **sim)


@pytest.fixture(scope="module")
def free_running(station):
    """The scene with free-running slave clocks (events, local clocks)."""
    from fieldrig.sim import simulate_shot

    return simulate_shot(station, _config(), duration_ms=DURATION_MS, pre_trigger_ms=PRE_TRIGGER_MS)


@pytest.fixture(scope="module")
def cable_shot(station):
    from fieldrig.sim import simulate_shot

    return simulate_shot(station, _config(clock_source="cable"), duration_ms=DURATION_MS,
                         pre_trigger_ms=PRE_TRIGGER_MS)


def _triggers(station, shot, **sim):
    from fieldrig.sim.rig import SimRig

    rig = SimRig(station, _config(**sim))
    assert rig.clocks == shot.truth.clocks  # the same clocks, so the same events
    return {name: rig.triggers(name, shot.t0_us, shot.t1_us) for name in station.cameras}


def _station_file(tmp_path, sync: dict[str, str]) -> str:
    text = DEFAULT_STATION.read_text()
    data = tomllib.loads(text)
    lines = []
    for line in text.splitlines():
        lines.append(line)
        if line.startswith("name = ") and line.split('"')[1] in sync and "camera" in "".join(lines[-3:]):
            lines.append(f'sync = "{sync[line.split(chr(34))[1]]}"')
    path = tmp_path / "station.toml"
    path.write_text("\n".join(lines) + "\n")
    assert {c["name"] for c in tomllib.loads(path.read_text())["camera"] if "sync" in c} == set(sync)
    assert data["camera"]
    return str(path)


def _analyze_raw(tmp_path, station, shot, triggers, sync=None, extra=()):
    raw = []
    for cam in station.camera:
        path = tmp_path / f"{cam.name}.raw"
        write_evt3(path, shot.events[cam.name], triggers[cam.name], width=cam.width, height=cam.height)
        raw += ["--raw", f"{cam.name}={path}"]
    out = tmp_path / "out.json"
    code = main(["analyze", "--station", _station_file(tmp_path, sync or {}), *raw,
                 "--json", str(out), *extra])
    return code, (json.loads(out.read_text()) if out.exists() else None)


def _offset_error_us(clock_json, truth_clock, t_local: np.ndarray) -> np.ndarray:
    """Placed minus true master time of local times ``t_local`` (continuous models)."""
    from fieldrig.clock import ClockModel

    placed = ClockModel(offset_us=clock_json["offset_us"], drift_ppm=clock_json["drift_ppm"],
                        reference_us=clock_json["reference_us"])
    def master(model):
        return t_local + model.offset_us + model.drift_ppm * 1e-6 * (t_local - model.reference_us)
    return master(placed) - master(truth_clock)


def _check(result, shot, sources: dict[str, str], tolerance_us: float | None):
    charge = shot.truth.charge_kg
    print("velocity error %:", [round(100 * (r["velocity_mps"] / float(physics.empirical_velocity(
        r["distance_m"], charge)) - 1), 3) for r in result["velocity_at"]],
        "charge error %:", [round(100 * (r["charge_kg"] / charge - 1), 2)
                            for r in result["charge_equivalent"]])
    for row in result["velocity_at"]:
        expected = float(physics.empirical_velocity(row["distance_m"], charge))
        assert row["velocity_mps"] == pytest.approx(expected, rel=0.01), row["distance_m"]
        assert row["combined_cameras"] == ["left", "middle", "right"]
    for row in result["charge_equivalent"]:
        assert row["charge_kg"] == pytest.approx(charge, rel=0.10), row["distance_m"]
    assert result["motion_field"] is not None and result["motion_field"]["times"]
    fire = shot.truth.detonation_time_us
    for name, source in sources.items():
        clock = result["cameras"][name]["clock"]
        assert (clock["source"], clock["status"]) == (source, "ok"), clock
        truth = shot.truth.clocks[name]
        # Across the shot: from the recording's start to its end, in local time.
        t_local = truth.to_local(np.array([shot.t0_us, fire, shot.t1_us], float))
        error = np.abs(_offset_error_us(clock, truth, t_local))
        bound = tolerance_us if tolerance_us is not None else clock["uncertainty_us"]
        print(f"{name}: {source} offset error <= {error.max():.3f} us "
              f"(uncertainty {clock['uncertainty_us']})")
        assert error.max() <= bound, (name, error, clock)


def test_coded_train(tmp_path, station, free_running):
    triggers = _triggers(station, free_running, clock_source="coded")
    code, result = _analyze_raw(tmp_path, station, free_running, triggers)
    assert code == 0
    _check(result, free_running, {"left": "pulse", "right": "pulse", "middle": "identity"}, 1.0)


def test_plain_train_with_a_common_start(tmp_path, station, free_running):
    triggers = _triggers(station, free_running, clock_source="plain", pulse_epoch_us=PLAIN_EPOCH_US)
    code, result = _analyze_raw(tmp_path, station, free_running, triggers)
    assert code == 0
    _check(result, free_running, {"left": "plain", "right": "plain"}, 1.0)
    # auto says what it passed over
    assert "pulse:" in result["cameras"]["left"]["clock"]["reason"]


def test_no_link_at_all_falls_back_on_the_flash(tmp_path, station, free_running):
    triggers = _triggers(station, free_running, clock_source="none")
    code, result = _analyze_raw(tmp_path, station, free_running, triggers)
    assert code == 0
    _check(result, free_running, {"left": "flash", "right": "flash"}, None)
    for name in ("left", "right"):
        assert 0 < result["cameras"][name]["clock"]["uncertainty_us"] < 10


def test_cable_without_edges(tmp_path, station, cable_shot):
    triggers = _triggers(station, cable_shot, clock_source="cable")
    assert all(len(t) == 0 for t in triggers.values())
    code, result = _analyze_raw(tmp_path, station, cable_shot, triggers,
                                sync={"left": "cable", "right": "cable"})
    assert code == 0
    _check(result, cable_shot, {"left": "cable", "right": "cable"}, 1.0)
    reason = result["cameras"]["left"]["clock"]["reason"]
    assert "no trigger edges on this camera" in reason
    assert "not verified by the LED: only 0 LED periods" in reason


def test_a_cut_trigger_line_leaves_that_view_per_view_only(tmp_path, station, free_running, capsys):
    triggers = _triggers(station, free_running, faults={"disconnected_trigger": ["right"]})
    sync = {"left": "pulse", "right": "pulse"}
    code, result = _analyze_raw(tmp_path, station, free_running, triggers, sync=sync,
                                extra=["--no-motion-field"])
    assert code == 0
    assert "warning: camera 'right'" in capsys.readouterr().out
    right = result["cameras"]["right"]["clock"]
    assert right["status"] == "unplaced" and "no trigger edges" in right["reason"]
    assert result["cameras"]["left"]["clock"]["status"] == "ok"
    charge = free_running.truth.charge_kg
    for row in result["velocity_at"]:
        expected = float(physics.empirical_velocity(row["distance_m"], charge))
        assert row["combined_cameras"] == ["left", "middle"]
        assert row["velocity_mps"] == pytest.approx(expected, rel=0.01)
        # still measured per view, on its own clock
        assert row["per_camera"]["right"] == pytest.approx(expected, rel=0.02)
    # --strict-sync keeps the refusal
    assert _analyze_raw(tmp_path, station, free_running, triggers, sync=sync,
                        extra=["--strict-sync"])[0] == 1


def test_plain_train_already_running_is_reported_not_guessed(station, free_running):
    from fieldrig.station import parse_station
    from fieldrig.sync.sources import Recording, place_clocks

    data = station.to_toml_dict()
    for cam in data["camera"]:
        cam["sync"] = "plain"
    plain = parse_station(data)
    triggers = _triggers(station, free_running, clock_source="plain")  # epoch 0: runs since long
    placements = place_clocks(plain, {n: Recording(free_running.events[n], triggers[n])
                                      for n in station.cameras})
    for name in ("left", "right"):
        assert placements[name].status == "unplaced"
        assert "already running when the recording started" in placements[name].reason


def _plain_station(station):
    from fieldrig.station import parse_station

    data = station.to_toml_dict()
    for cam in data["camera"]:
        cam["sync"] = "plain"
    return parse_station(data)


def _recordings(shot, triggers, start_local: dict[str, float] | None = None):
    """The shot's recordings, each starting at ``start_local`` (local us) when given."""
    from fieldrig.sync.sources import Recording

    out = {}
    for name, events in shot.events.items():
        if start_local is not None:
            events = events[events["t"] >= start_local[name]]
        out[name] = Recording(events, triggers[name])
    return out


@pytest.mark.parametrize("marker", [False, True])
def test_a_marker_pulse_numbers_a_train_the_recording_did_not_see_start(station, free_running, marker):
    from fieldrig.sync.sources import place_clocks

    triggers = _triggers(station, free_running, clock_source="plain", pulse_epoch_us=PLAIN_EPOCH_US,
                         plain_marker=marker)
    # Every recording starts 100 us before its first pulse: too short a lead-in to tell.
    first = {name: float(t["t"][0]) - 100 for name, t in triggers.items()}
    placements = place_clocks(_plain_station(station), _recordings(free_running, triggers, first))
    for name in ("left", "right"):
        if marker:
            assert placements[name].ok and placements[name].source == "plain", placements[name]
        else:
            assert not placements[name].ok
            assert "already running when the recording started" in placements[name].reason


def test_a_pulse_missed_at_the_start_is_caught_by_the_flash(station, free_running):
    from fieldrig.sync.sources import place_clocks

    triggers = _triggers(station, free_running, clock_source="plain", pulse_epoch_us=PLAIN_EPOCH_US)
    triggers["right"] = triggers["right"][2:]  # its first pulse, both edges, lost
    placements = place_clocks(station, _recordings(free_running, triggers))  # sync = auto
    right = placements["right"]
    assert right.ok and right.source == "flash", right
    assert "disagrees with the firelight onsets by -1000" in right.reason
    assert placements["left"].source == "plain"


@pytest.mark.parametrize("loose_us", [0, 30])
def test_the_led_verifies_cable_locked_cameras(station, loose_us):
    """No edges, a recording with LED before the flash: the LED check places or unplaces."""
    from fieldrig.sim.rig import SimRig
    from fieldrig.station import parse_station
    from fieldrig.sync.sources import Recording, place_clocks, verify_cable_by_led

    data = station.to_toml_dict()
    for cam in data["camera"]:
        cam["sync"] = "cable"
    cable = parse_station(data)
    rig = SimRig(cable, _config(clock_source="cable"))
    windows = {name: rig.window(name, 0, 60_000) for name in cable.cameras}
    events = {name: w[0] for name, w in windows.items()}
    events["right"]["t"] += loose_us  # a camera whose cable does not lock it
    placements = place_clocks(cable, {n: Recording(e, windows[n][1]) for n, e in events.items()})
    assert all(placements[n].ok for n in ("left", "right"))
    verified = verify_cable_by_led(cable, placements, events)
    left, right = verified["left"], verified["right"]
    assert left.ok and "verified by the LED over 59 periods" in left.reason  # first event to last
    assert 0 < left.uncertainty_us < 1.0
    if loose_us:
        assert not right.ok and "FAILs" in right.reason and "+30." in right.reason
    else:
        assert right.ok
