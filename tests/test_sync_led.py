"""The LED marker (Eq. 10-11), the sync check and `fieldrig sync-check`."""

import json

import numpy as np
import pytest

from fieldrig.clock import ClockModel
from fieldrig.events import EVENT_DTYPE
from fieldrig.station import Station
from fieldrig.sync import fit_clock_report, sync_check
from fieldrig.sync.led import count_matrices, find_led_marker, fit_period, flicker_edges


def led_events(u: float, v: float, period_us: float, t0: float, duration_us: float, rng,
               delay_us: float = 0.0, width: int = 1280, height: int = 720,
               noise_hz: float = 2e5) -> np.ndarray:
    """A flickering LED imaged as a round blob at (u, v) plus uniform noise, sorted by time."""
    periods = int(duration_us // period_us)
    parts = []
    for polarity, phase in ((1, 0.0), (0, period_us / 2)):
        n = (periods, 60)
        t = t0 + np.arange(periods)[:, None] * period_us + phase + delay_us + 20 + rng.exponential(10, n)
        e = np.zeros(t.size, EVENT_DTYPE)
        e["t"], e["p"] = np.rint(t.ravel()), polarity
        e["x"], e["y"] = np.rint(u + rng.normal(0, 1.0, t.size)), np.rint(v + rng.normal(0, 1.0, t.size))
        parts.append(e)
    n = int(noise_hz * duration_us / 1e6)
    noise = np.zeros(n, EVENT_DTYPE)
    noise["t"] = rng.uniform(t0, t0 + duration_us, n)
    noise["x"], noise["y"] = rng.integers(0, width, n), rng.integers(0, height, n)
    noise["p"] = rng.integers(0, 2, n)
    events = np.concatenate([*parts, noise])
    return events[np.argsort(events["t"], kind="stable")]


def naive_marker(events, width, height, q, period_us):
    """Eq. 10-11 with explicit loops, over the whole flicker periods from the first event."""
    t0 = events["t"][0]
    events = events[events["t"] < t0 + (events["t"][-1] - t0) // period_us * period_us]
    d_on, d_off = np.zeros((height, width)), np.zeros((height, width))
    for e in events:
        (d_on if e["p"] == 1 else d_off)[e["y"], e["x"]] += 1
    d = d_on + d_off
    y0, x0 = np.unravel_index(np.argmax(d), d.shape)
    sx = sy = s = 0.0
    for j in range(y0 - q, y0 + q + 1):
        for i in range(x0 - q, x0 + q + 1):
            w = min(d_on[j, i], d_off[j, i])
            sx, sy, s = sx + i * w, sy + j * w, s + w
    return sx / s, sy / s


def test_marker_matches_the_plain_equations_and_truth():
    rng = np.random.default_rng(3)
    events = led_events(400.37, 211.81, 1000.0, 5_000, 20_000, rng, width=640, height=360,
                        noise_hz=5e4)
    marker = find_led_marker(events, 640, 360, 1000.0)
    x, y = naive_marker(events, 640, 360, 3, 1000)
    assert marker.x == pytest.approx(x, abs=1e-9) and marker.y == pytest.approx(y, abs=1e-9)
    assert abs(marker.x - 400.37) < 0.1 and abs(marker.y - 211.81) < 0.1


def test_count_matrices_split_polarity():
    events = np.zeros(4, EVENT_DTYPE)
    events["x"], events["y"], events["p"] = [1, 1, 2, 1], [0, 0, 1, 0], [1, 0, 1, 1]
    d_on, d_off = count_matrices(events, 3, 2)
    assert d_on[0, 1] == 2 and d_off[0, 1] == 1 and d_on[1, 2] == 1 and d_on.sum() == 3


def test_flicker_period_within_0p1_percent_and_edges_numbered():
    rng = np.random.default_rng(4)
    period = 1000.0 * (1 + 4e-4)  # the LED runs 0.04 % slow against this clock
    events = led_events(100, 100, period, 0, 100_000, rng, noise_hz=0)
    edges = flicker_edges(events, 1, 0.0, 1000.0)
    measured, error = fit_period(edges)
    assert abs(measured - period) / period < 1e-4 and error < 0.05
    assert edges.k[0] == 0 and np.all(np.diff(edges.k) == 1)


@pytest.mark.parametrize("injected", [0.0, 5.0, 10.0, 20.0, -10.0])
def test_offset_reported_within_1us_and_10us_fails(station: Station, injected: float):
    rng = np.random.default_rng(int(abs(injected)) + 10)
    events = {}
    for cam in station.camera:
        u, v, _ = cam.project(np.asarray(station.led.position_m))
        delay = injected if cam.name == "right" else 0.0
        events[cam.name] = led_events(float(u), float(v), 1000.0, 1_000_000, 200_000, rng, delay)
    report = sync_check(station, events, {c.name: ClockModel() for c in station.camera})
    right = report.cameras["right"]
    assert abs(right.offset_us - injected) <= 1.0 and right.uncertainty_us < 0.5
    assert abs(report.cameras["left"].offset_us) <= 1.0
    assert report.cameras["middle"].status == "PASS"
    assert right.status == ("FAIL" if abs(injected) >= 10 else "PASS")
    assert report.passed == (abs(injected) < 10)
    if right.status == "FAIL":
        assert "right" in report.table() and "threshold" in right.reason


def test_missing_clock_or_led_fails_with_reason(station: Station):
    rng = np.random.default_rng(5)
    events = {}
    for cam in station.camera:
        u, v, _ = cam.project(np.asarray(station.led.position_m))
        events[cam.name] = led_events(float(u), float(v), 1000.0, 0, 50_000, rng)
    events["left"] = events["left"][:0]
    report = sync_check(station, events, {"middle": ClockModel(), "left": ClockModel()})
    assert "no events" in report.cameras["left"].reason
    assert report.cameras["right"].reason == "no clock model for this camera"
    assert report.status == "FAIL"


@pytest.fixture(scope="module")
def residual_rigs(station: Station):
    """Two simulated rigs with a residual trigger delay on slaves: 5/20 us and 10 us."""
    from fieldrig.sim import SimConfig
    from fieldrig.sim.rig import SimRig

    out = []
    for residual in ({"left": 5.0, "right": 20.0}, {"left": 10.0}):
        rig = SimRig(station, SimConfig(seed=2, faults={"trigger_residual_us": residual}))
        windows = {name: rig.window(name, 0, 1_300_000) for name in station.cameras}
        out.append((rig, residual, windows))
    return out


def fitted_led_window(station: Station, windows, t0_us: int, t1_us: int):
    """The clock fit of simulated windows' edges, and their events in [t0, t1) moved by it."""
    fit = fit_clock_report(station, {name: w[1] for name, w in windows.items()})
    assert fit.ok, fit.failures
    events = {}
    for name, (local, _) in windows.items():
        on_master = local.copy()
        on_master["t"] = fit.models[name].to_master(local["t"])
        events[name] = on_master[(on_master["t"] >= t0_us) & (on_master["t"] < t1_us)]
    return fit, events


def test_simulated_residual_offsets_reported_and_failed(station: Station, residual_rigs):
    for _rig, residual, windows in residual_rigs:
        fit, events = fitted_led_window(station, windows, 1_000_000, 1_200_000)
        report = sync_check(station, events, fit.models, clock_fit=fit)
        for name in ("left", "right"):
            row = report.cameras[name]
            injected = residual.get(name, 0.0)
            # A late trigger input makes the fitted clock, and so the events, early.
            assert abs(row.offset_us + injected) <= 1.0, (name, row)
            assert row.status == ("FAIL" if injected >= 10 else "PASS"), (name, row)
            assert abs(row.flicker_period_error_pct) < 0.1
        for name in station.cameras:
            row = report.cameras[name]
            # The acceptance target: the marker within 0.1 px of the projected LED.
            assert np.abs(np.subtract(row.led_px, row.expected_px)).max() < 0.1, name


def test_sync_check_command_on_a_shot_with_a_disconnected_trigger(station: Station, tmp_path):
    from fieldrig.cli import main
    from fieldrig.recording import ShotWriter
    from fieldrig.sim import SimConfig
    from fieldrig.sim.rig import SimRig

    rig = SimRig(station, SimConfig(seed=4, faults={"disconnected_trigger": ["left"],
                                                     "missed_pulses": {"right": 0.05}}))
    windows = {name: rig.window(name, 0, 250_000) for name in station.cameras}
    fit = fit_clock_report(station, {name: w[1] for name, w in windows.items()})
    path = tmp_path / "shot.h5"
    with ShotWriter(path, station, "sync-test", clocks=fit.models) as writer:
        for name, (local, triggers) in windows.items():
            events = local.copy()
            if name in fit.models:
                events["t"] = fit.models[name].to_master(local["t"])
            writer.append(name, events, triggers)
    out = tmp_path / "sync.json"
    assert main(["sync-check", str(path), "--json", str(out)]) == 1
    report = json.loads(out.read_text())
    assert report["status"] == "FAIL"
    assert report["cameras"]["left"]["status"] == "FAIL"
    assert "no trigger edges" in report["cameras"]["left"]["reason"]
    assert report["cameras"]["right"]["status"] == "PASS"  # 5 % missed pulses still sync
    assert abs(report["cameras"]["right"]["offset_us"]) < 1.0
    assert report["clock_fit"]["cameras"]["right"]["missing_pulses"] > 0
