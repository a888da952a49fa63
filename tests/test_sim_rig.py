"""SimRig: windows, determinism, clocks and pulse edges, flash, LED, faults, config layering."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fieldrig import physics
from fieldrig.clock import ClockModel
from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE
from fieldrig.pulsebox.train import PulseTrain
from fieldrig.sim import SimConfig, SimError, SimRig, resolve_config
from fieldrig.station import Station, parse_station

FIRE = 1_000_000
QUIET = dict(flash=False, cloud=False, background_hz=0.0, hot_pixels=0, led=False)


def small_station(station: Station, scale: float = 0.25, **changes) -> Station:
    """The default scene seen by quarter-resolution cameras (same view, 1/16 the pixels)."""
    data = station.to_toml_dict()
    for cam in data["camera"]:
        cam["width"] = round(cam["width"] * scale)
        cam["height"] = round(cam["height"] * scale)
        cam["focal_px"] *= scale
        cam["principal_px"] = [c * scale for c in cam["principal_px"]]
        cam.update(changes.get(cam["name"], {}))
    return parse_station(data, "small station")


@pytest.fixture(scope="module")
def small(station) -> Station:
    return small_station(station)


@pytest.fixture(scope="module")
def rig(small) -> SimRig:
    return SimRig(small, SimConfig(seed=3, detonation_time_us=FIRE))


def test_windows_concatenate_to_the_whole(small, rig):
    t0, t1 = FIRE - 3000, FIRE + 25_000
    cuts = [t0, FIRE - 1700, FIRE - 1, FIRE, FIRE + 1, FIRE + 137, FIRE + 999, FIRE + 1000,
            FIRE + 7777, FIRE + 20_000, t1]
    for camera in small.cameras:
        whole_events, whole_triggers = rig.window(camera, t0, t1)
        parts = [rig.window(camera, a, b) for a, b in itertools.pairwise(cuts)]
        assert np.array_equal(np.concatenate([p[0] for p in parts]), whole_events)
        assert np.array_equal(np.concatenate([p[1] for p in parts]), whole_triggers)
        assert len(whole_events) > 100_000 and len(whole_triggers) == 2 * 28


def test_events_are_sorted_typed_and_inside_the_sensor(small, rig):
    for name, cam in small.cameras.items():
        events, triggers = rig.window(name, FIRE - 2000, FIRE + 20_000)
        assert events.dtype == EVENT_DTYPE and triggers.dtype == TRIGGER_DTYPE
        assert (np.diff(events["t"]) >= 0).all() and (np.diff(triggers["t"]) > 0).all()
        assert events["x"].max() < cam.width and events["y"].max() < cam.height
        assert set(np.unique(events["p"])) == {0, 1}


def test_deterministic_per_seed(small, rig):
    again = SimRig(small, SimConfig(seed=3, detonation_time_us=FIRE))
    other = SimRig(small, SimConfig(seed=4, detonation_time_us=FIRE))
    window = ("left", FIRE - 500, FIRE + 5000)
    assert np.array_equal(rig.window(*window)[0], again.window(*window)[0])
    assert not np.array_equal(rig.window(*window)[0], other.window(*window)[0])
    assert rig.clocks == again.clocks and rig.clocks["left"] != other.clocks["left"]


def test_seed_argument_overrides_config(small):
    assert SimRig(small, SimConfig(seed=3), seed=9).config.seed == 9


def test_nothing_of_the_blast_before_detonation(small):
    rig = SimRig(small, SimConfig(seed=3, detonation_time_us=None))
    assert rig.truth.detonation_time_us is None
    quiet = rig.window("middle", FIRE - 1000, FIRE + 20_000)[0]
    assert len(quiet) < 2000  # background, hot pixels and LED only
    rig.detonate(FIRE)
    before = rig.window("middle", FIRE - 1000, FIRE)[0]
    after = rig.window("middle", FIRE, FIRE + 20_000)[0]
    assert np.array_equal(before, quiet[quiet["t"] < FIRE])
    assert len(after) > 50 * len(before)


def test_clocks_map_master_to_local(small):
    config = SimConfig(seed=3, detonation_time_us=FIRE,
                       clocks={"left": {"offset_us": -1_234_567.0, "drift_ppm": 42.0}})
    rig = SimRig(small, config)
    left, right = rig.clocks["left"], rig.clocks["right"]
    assert (left.offset_us, left.drift_ppm) == (-1_234_567.0, 42.0)
    assert -2e6 <= right.offset_us < 0 and abs(right.drift_ppm) <= 50 and right.drift_ppm != 0
    assert rig.clocks["middle"] == ClockModel(method="truth")
    train = PulseTrain(small.controller.pulse_period_us, small.controller.pulse_width_us)
    t0, t1 = FIRE - 5000, FIRE + 5000
    first, count = train.pulses_between(t0, t1)
    rise = train.rising_edges(first, count)
    fall = rise + train.widths(first, count)
    for name, clock in rig.clocks.items():
        events, triggers = rig.window(name, t0, t1)
        local = np.rint(clock.to_local(np.stack([rise, fall], 1).ravel())).astype(np.int64)
        assert np.array_equal(triggers["t"], local)
        assert np.array_equal(triggers["p"], np.tile([1, 0], count))
        assert (triggers["id"] == small.cameras[name].trigger_channel).all()
        # Events: the sensor's master times through the same clock
        master = rig.sensor(name).events(t0, t1, FIRE, rig.led_epoch_us)["t"]
        assert np.array_equal(events["t"], np.rint(clock.to_local(master)).astype(np.int64))
        assert np.abs(clock.to_master(events["t"]) - master).max() <= 1


def test_cable_camera_shares_the_master_clock(station):
    cabled = small_station(station, right={"sync": "cable", "trigger_channel": 2})
    rig = SimRig(cabled, SimConfig(seed=3, detonation_time_us=FIRE))
    assert rig.clocks["right"] == ClockModel(method="truth")
    _, right = rig.window("right", FIRE, FIRE + 3000)
    _, middle = rig.window("middle", FIRE, FIRE + 3000)
    assert np.array_equal(right["t"], middle["t"]) and (right["id"] == 2).all()


def test_flash_fires_most_pixels_on_then_off(small):
    rig = SimRig(small, SimConfig(seed=3, detonation_time_us=FIRE, **{**QUIET, "flash": True}))
    cam = small.cameras["middle"]
    events, _ = rig.window("middle", FIRE - 1000, FIRE + 1000)
    assert events["t"].min() >= FIRE  # nothing precedes the detonation
    flash = events[events["t"] < FIRE + 600]
    on, off = flash[flash["p"] == 1], flash[flash["p"] == 0]
    fired = np.zeros((cam.height, cam.width), bool)
    fired[on["y"], on["x"]] = True
    assert fired.mean() > 0.5
    assert np.median(on["t"]) + 100 < np.median(off["t"]) < FIRE + 500
    # The front near B starts too, but the flash is nearly all of the first 600 us
    assert len(flash) > 0.9 * len(events[events["t"] < FIRE + 1000])


def test_led_blinks_at_its_pixel_and_rate(small):
    rig = SimRig(small, SimConfig(seed=3, detonation_time_us=None, latency_jitter_us=1.0,
                                  **{**QUIET, "led": True}))
    cam = small.cameras["middle"]
    u, v, _ = cam.project(np.asarray(small.led.position_m))
    events, _ = rig.window("middle", 0, 20_000)
    # A Gaussian spot (sigma = blob / sqrt 2) cut at 3 sigma past the centre pixel
    assert np.hypot(events["x"] - u, events["y"] - v).max() <= 3 * rig.config.led_blob_px
    centroid = np.array([events["x"].mean(), events["y"].mean()])
    assert np.abs(centroid - [u, v]).max() < 0.1
    period = 1e6 / small.led.flicker_hz
    phase = (events["t"] - rig.led_epoch_us + period / 4) % period - period / 4
    on, off = phase[events["p"] == 1], phase[events["p"] == 0]
    latency = rig.config.led_latency_us
    # ON right after the rising edge, OFF after the falling one (10 us spread, floored)
    assert np.abs(on.mean() - latency - 4.5) < 1
    assert np.abs(off.mean() - period / 2 - latency - 4.5) < 1
    # One ON burst per period: 20 bursts in 20 ms, each the blob's count
    bursts = np.unique(events["t"][events["p"] == 1] // int(period))
    assert len(bursts) == 20
    expected = 20 * rig.sensor("middle")._led_means.sum()
    assert abs((events["p"] == 1).sum() - expected) < 4 * np.sqrt(expected)


def test_fault_injection(small):
    faults = {"disconnected_trigger": ["left"], "missed_pulses": {"right": 0.3},
              "trigger_residual_us": {"middle": 7.0}}
    rig = SimRig(small, SimConfig(seed=3, faults=faults, **QUIET))
    clean = SimRig(small, SimConfig(seed=3, **QUIET))
    window = (FIRE, FIRE + 200_000)
    assert len(rig.window("left", *window)[1]) == 0
    right = rig.window("right", *window)[1]
    assert 0.2 < 1 - len(right) / 400 < 0.4 and len(right) % 2 == 0
    assert np.isin(right["t"], clean.window("right", *window)[1]["t"]).all()
    shifted = rig.window("middle", *window)[1]["t"] - clean.window("middle", *window)[1]["t"]
    assert (shifted == 7).all()
    assert rig.truth.trigger_residual_us == {"middle": 7.0}


def test_short_windows_give_the_trigger_edges_of_one_long_window(small):
    """Short windows slice cached blocks of edges: across block ends, with missed pulses,
    a residual and a drifting slave clock, they must give what one window gives."""
    faults = {"missed_pulses": {"right": 0.3}, "trigger_residual_us": {"middle": 7.0}}
    rig = SimRig(small, SimConfig(seed=3, faults=faults, **QUIET))
    t0, t1 = 150_000, 420_000  # crosses the 200 and 300 ms block ends (100 ms blocks)
    steps = [*range(t0, t1, 1000)]
    for camera in small.cameras:
        whole = rig.window(camera, t0, t1)[1]
        short = np.concatenate([rig.window(camera, a, a + 1000)[1] for a in steps])
        np.testing.assert_array_equal(short, whole)
        odd = [t0, 199_999, 200_000, 200_001, 299_500, 300_500, t1]
        parts = np.concatenate([rig.window(camera, a, b)[1] for a, b in itertools.pairwise(odd)])
        np.testing.assert_array_equal(parts, whole)
        assert len(whole) > 100


def test_unknown_cameras_in_config_are_named(small):
    with pytest.raises(SimError, match=r"sim.faults: unknown camera\(s\) \['nope'\]"):
        SimRig(small, SimConfig(faults={"disconnected_trigger": ["nope"]}))
    with pytest.raises(SimError, match="no camera 'nope'"):
        SimRig(small, SimConfig()).window("nope", 0, 10)


def test_sim_table_and_overrides(station):
    data = station.to_toml_dict()
    data["sim"] = {"seed": 5, "flash": False, "clocks": {"left": {"drift_ppm": 3.0}}}
    table = parse_station(data, "s.toml").sim
    config = resolve_config(table, {"seed": 8, "charge_kg": None})
    assert (config.seed, config.flash, config.clocks["left"].drift_ppm) == (8, False, 3.0)
    assert config.charge_kg is None
    assert SimRig(station, config).front.charge_kg == 0.6  # from the station
    assert SimRig(station, config.model_copy(update={"charge_kg": 1.0})).front.charge_kg == 1.0


def test_unknown_sim_key_is_a_clear_error():
    with pytest.raises(SimError, match=r"^s.toml \[sim\]: sim.flahs: unknown key$"):
        resolve_config({"flahs": False}, source="s.toml [sim]")
    with pytest.raises(SimError, match=r"sim.clocks.left.offset: unknown key"):
        resolve_config({"clocks": {"left": {"offset": 1}}})
    with pytest.raises(SimError, match=r"sim.on_fraction"):
        resolve_config({}, {"on_fraction": 2})


def test_truth_describes_the_rig(small, rig):
    truth = rig.truth
    assert truth.detonation_time_us == FIRE and truth.charge_kg == 0.6
    assert truth.clocks == rig.clocks and truth.pulse_period_us == 1000
    assert truth.led_flicker_hz == 1000.0 and truth.led_position_m == [2.5, 0.5, 0.8]
    assert truth.radius(FIRE - 10) == 0.0
    # NOTES.md: from R = 1 m, R = 4 m after 5.8438 ms
    at_1m = FIRE + physics.arrival_time(1.0, 0.6) * 1e6
    assert truth.radius(at_1m + 5843.8) == pytest.approx(4.0, abs=0.001)
    assert type(truth).from_hdf5_dict(truth.to_hdf5_dict()) == truth


def test_every_burst_event_is_emitted_once_at_its_pixel(small):
    """Flash and front: each pixel emits exactly its drawn ON and OFF counts."""
    rig = SimRig(small, SimConfig(seed=3, detonation_time_us=FIRE, **{**QUIET, "flash": True}))
    cam = small.cameras["left"]
    sensor = rig.sensor("left")
    events, _ = rig.window("left", FIRE - 100, FIRE + 200_000)
    # Only pixels that fire are kept, each once
    flash = sensor._flash
    assert (flash.n_on + flash.n_off > 0).all()
    assert len(np.unique(flash.y.astype(np.int64) * cam.width + flash.x)) == len(flash.x)
    for p in (0, 1):
        got = np.zeros((cam.height, cam.width), np.int64)
        np.add.at(got, (events["y"][events["p"] == p], events["x"][events["p"] == p]), 1)
        expected = np.zeros_like(got)
        for bursts in (sensor._flash, sensor._front):
            np.add.at(expected, (bursts.y, bursts.x), bursts.n_on if p else bursts.n_off)
        assert np.array_equal(got, expected)


def test_config_validation_from_a_table_is_a_sim_error():
    """What the live driver calls on station.sim: a named error, not a pydantic dump."""
    with pytest.raises(SimError, match=r"^station \[sim\]: sim.seed: "):
        SimConfig.model_validate({"seed": -1})


def test_empty_and_backward_windows(rig):
    events, triggers = rig.window("left", FIRE + 5, FIRE + 5)
    assert len(events) == 0 and len(triggers) == 0 and events.dtype == EVENT_DTYPE
    with pytest.raises(SimError, match="ends before it starts"):
        rig.window("left", FIRE, FIRE - 1)
