"""Clock sync from the coded pulse train: kernel vs reference, synthetic edges, the simulator."""

import numpy as np
import pytest

from fieldrig.clock import ClockModel
from fieldrig.events import TRIGGER_DTYPE
from fieldrig.pulsebox.train import CODE_PERIOD, PulseTrain
from fieldrig.station import Station
from fieldrig.sync import ClockTracker, SyncError, fit_clock_report, fit_clocks
from fieldrig.sync._kernels import assign_slots
from fieldrig.sync.pulses import EVT3_WRAP_US, number_pulses

TRAIN = PulseTrain(1000, 100)
TRUTHS = {"middle": ClockModel(),
          "left": ClockModel(offset_us=-1.8e6, drift_ppm=50.0, reference_us=0.0),
          "right": ClockModel(offset_us=3.4e6, drift_ppm=-50.0, reference_us=0.0)}


def make_edges(truth: ClockModel, first: int, count: int, rng, jitter_us: float = 0.5,
               origin_us: float = 2_000_000.0) -> np.ndarray:
    """Edges of pulses ``first..`` as a camera with clock ``truth`` stamps them (local us)."""
    rise = origin_us + (np.arange(first, first + count)) * TRAIN.period_us
    fall = rise + TRAIN.widths(first, count)
    master = np.stack([rise, fall], axis=1).ravel()
    out = np.zeros(2 * count, TRIGGER_DTYPE)
    out["t"] = np.rint(truth.to_local(master) + rng.normal(0, jitter_us, 2 * count))
    out["p"][0::2] = 1
    return out


def max_error_us(model: ClockModel, truth: ClockModel, t_local: np.ndarray) -> float:
    return float(np.abs(model.to_master(t_local) - truth.to_master(t_local)).max())


def naive_assign_slots(t, period, tolerance, max_gap, restart_after):
    """The grid walk written plainly, one edge at a time."""
    slot, segment = [-1] * len(t), [-1] * len(t)
    if not len(t):
        return slot, segment
    seg, seg_t0, last_t, last_slot, p, rejected = 0, t[0], t[0], 0, period, 0
    slot[0] = segment[0] = 0
    for i in range(1, len(t)):
        k = (t[i] - last_t) / p
        kr = np.floor(k + 0.5)
        if kr > max_gap or rejected >= restart_after:
            seg, seg_t0, last_t, last_slot, p, rejected = seg + 1, t[i], t[i], 0, period, 0
            slot[i], segment[i] = 0, seg
        elif kr < 1 or abs(k - kr) > tolerance:
            rejected += 1
        else:
            rejected, last_slot, last_t = 0, last_slot + int(kr), t[i]
            slot[i], segment[i] = last_slot, seg
            if last_slot >= 16:
                p = (last_t - seg_t0) / last_slot
    return slot, segment


def test_slot_kernel_matches_reference():
    rng = np.random.default_rng(4)
    t = np.cumsum(rng.choice([1000, 1000, 1000, 2000, 430, 250_000], 3000)).astype(np.int64)
    t += rng.integers(-3, 4, len(t))
    t.sort()
    slot, segment = assign_slots(t, 1000.0, 0.1, 200, 3)
    ref_slot, ref_segment = naive_assign_slots(t, 1000.0, 0.1, 200, 3)
    assert slot.tolist() == ref_slot and segment.tolist() == ref_segment
    assert (slot == -1).any() and segment.max() > 0  # the sample exercises rejects and gaps


@pytest.fixture(scope="module")
def clean_edges():
    rng = np.random.default_rng(7)
    return {name: make_edges(truth, 5000, 60_000, rng) for name, truth in TRUTHS.items()}


def test_offsets_of_seconds_and_50_ppm_fit_within_a_microsecond(station: Station, clean_edges):
    models = fit_clocks(station, clean_edges)
    assert models["middle"].method == "identity"
    for name in ("left", "right"):
        t = clean_edges[name]["t"]
        assert models[name].method == "pulse" and models[name].edges_used == 60_000
        assert abs(models[name].drift_ppm - TRUTHS[name].drift_ppm) < 0.01
        assert max_error_us(models[name], TRUTHS[name], t) <= 1.0
        assert models[name].residual_rms_us < 1.0


def test_missing_and_extra_edges_and_glitches_cost_only_their_pulses(station: Station, clean_edges):
    rng = np.random.default_rng(8)
    edges = dict(clean_edges)
    edges["left"] = np.delete(clean_edges["left"], np.r_[1000:1400, 30001])  # 200 pulses, one stray fall
    glitch = np.zeros(60, TRIGGER_DTYPE)
    start = rng.uniform(edges["right"]["t"][0], edges["right"]["t"][-1], 30).astype(np.int64)
    glitch["t"] = np.stack([start, start + rng.integers(1, 250, 30)], axis=1).ravel()
    glitch["p"][0::2] = 1
    edges["right"] = np.sort(np.concatenate([clean_edges["right"], glitch]), order="t")
    fit = fit_clock_report(station, edges)
    assert fit.ok, fit.failures
    left, right = fit.cameras["left"], fit.cameras["right"]
    assert left.missing_pulses >= 200 and left.pulses_matched >= 59_790
    assert right.rejected_edges >= 30 and right.pulses_matched >= 59_900
    for name in ("left", "right"):
        assert max_error_us(fit.models[name], TRUTHS[name], edges[name]["t"]) <= 1.0


def test_unwrapped_evt3_time_and_code_wrap_are_handled(station: Station):
    rng = np.random.default_rng(9)
    first = CODE_PERIOD - 3000  # the code's 2^20 - 1 cycle wraps inside the recording
    edges = {name: make_edges(truth, first, 20_000, rng) for name, truth in TRUTHS.items()}
    wrapped = edges["left"].copy()
    wrapped["t"] %= EVT3_WRAP_US  # as a decoder that did not unwrap 24-bit time
    assert (np.diff(wrapped["t"]) < 0).any()
    pulses = number_pulses(wrapped, TRAIN)
    assert pulses.wrap_corrections >= 1 and len(pulses.number) == 20_000
    assert np.all(np.diff(pulses.number) == 1) and pulses.number[0] % CODE_PERIOD == first
    models = fit_clocks(station, {**edges, "left": wrapped})
    expected = edges["left"]["t"]
    shift = expected[0] - wrapped["t"][0]  # the unwrapped timeline starts where the file does
    fitted = models["left"].to_master(expected - shift)
    assert np.abs(fitted - TRUTHS["left"].to_master(expected)).max() <= 1.0


def test_failures_name_the_camera_and_the_reason(station: Station, clean_edges):
    edges = {**clean_edges, "left": np.zeros(0, TRIGGER_DTYPE),
             "right": clean_edges["right"][:30]}
    fit = fit_clock_report(station, edges)
    assert not fit.ok and fit.cameras["middle"].ok
    assert "no trigger edges" in fit.failures["left"]
    assert "numbered" in fit.failures["right"]
    with pytest.raises(SyncError, match=r"camera 'left': no trigger edges.*camera 'right'"):
        fit_clocks(station, edges)
    later = make_edges(TRUTHS["right"], 500_000, 2000, np.random.default_rng(1))
    fit = fit_clock_report(station, {**clean_edges, "right": later})
    assert "in common with the master" in fit.failures["right"]


def test_cable_locked_camera_is_verified_on_the_train(station: Station, clean_edges):
    cams = [c.model_copy(update={"sync": "cable"}) if c.name == "left" else c for c in station.camera]
    cabled = station.model_copy(update={"camera": cams})
    locked = dict(clean_edges, left=make_edges(ClockModel(), 5000, 60_000, np.random.default_rng(2)))
    fit = fit_clock_report(cabled, locked)
    assert fit.ok and fit.models["left"].method == "cable"
    assert fit.models["left"].offset_us == 0 and fit.cameras["left"].residual_rms_us < 1.0
    loose = dict(locked, left=make_edges(ClockModel(offset_us=7.0), 5000, 60_000,
                                         np.random.default_rng(3)))
    fit = fit_clock_report(cabled, loose)
    assert "sync cable not locking" in fit.failures["left"] and "by 7.0 us" in fit.failures["left"]


@pytest.mark.parametrize("window_us", [50_000, 2_000_000])  # compacts / grows its buffer
def test_edge_window_keeps_what_concatenating_and_trimming_keeps(window_us):
    from fieldrig.sync.tracker import _EdgeWindow

    rng = np.random.default_rng(5)
    window = _EdgeWindow(window_us)
    reference = np.empty(0, TRIGGER_DTYPE)
    t = 0
    for _ in range(3000):  # packets of 0-7 edges; the buffer grows and compacts
        n = int(rng.integers(0, 8))
        edges = np.zeros(n, TRIGGER_DTYPE)
        edges["t"] = t + np.cumsum(rng.integers(1, 300, n))
        edges["p"] = rng.integers(0, 2, n)
        t = int(edges["t"][-1]) if n else t + 100
        if n:
            window.append(edges)
            reference = np.concatenate([reference, edges])
            reference = reference[reference["t"] >= reference["t"].max() - window_us]
        np.testing.assert_array_equal(window.edges(), reference)


def test_tracker_follows_packets_and_converts_events(station: Station, clean_edges):
    tracker = ClockTracker(station, window_s=10.0, refit_pulses=2000)
    assert tracker.model("left") is None
    for start in range(0, 40_000, 1000):  # 1 s packets, split mid-pulse on purpose
        for name, edges in clean_edges.items():
            tracker.feed(name, edges[2 * start + 1: 2 * start + 2001])
    model = tracker.model("left")
    assert model is not None and model.method == "pulse"
    recent = clean_edges["left"]["t"][70_000:80_000]
    assert max_error_us(model, TRUTHS["left"], recent) <= 1.0
    events = np.zeros(3, dtype=[("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
    events["t"] = recent[:3]
    converted = tracker.to_master("left", events)
    assert np.abs(converted["t"] - TRUTHS["left"].to_master(recent[:3])).max() <= 1
    # A camera whose trigger cable comes out keeps its last model and reports the failure.
    for name in ("middle", "right"):
        tracker.feed(name, clean_edges[name][80_001:90_001])
    tracker.feed("left", np.zeros(0, TRIGGER_DTYPE))
    report = tracker.report()
    assert report.cameras["left"].model is not None


def quarter_resolution(station: Station) -> Station:
    """The same views at half the focal length and size: the sensor model costs a quarter."""
    cams = [c.model_copy(update={"width": c.width // 2, "height": c.height // 2,
                                 "focal_px": c.focal_px / 2,
                                 "principal_px": [v / 2 for v in c.principal_px]})
            for c in station.camera]
    return station.model_copy(update={"camera": cams})


@pytest.fixture(scope="module")
def sim_edges_60s(station: Station):
    """60 s of the simulated rig's trigger edges (events switched off: edges are cheap)."""
    from fieldrig.sim import SimConfig
    from fieldrig.sim.rig import SimRig

    station = quarter_resolution(station)

    config = SimConfig(seed=5, background_hz=0, hot_pixels=0, led=False, flash=False, cloud=False,
                       clocks={"left": {"offset_us": -1_900_000.0, "drift_ppm": 50.0},
                               "right": {"offset_us": -250_000.0, "drift_ppm": -50.0}},
                       faults={"missed_pulses": {"right": 0.01}})
    rig = SimRig(station, config)
    triggers = {name: rig.window(name, 0, 60_000_000)[1] for name in station.cameras}
    return rig, triggers


def test_simulated_rig_60s_residual_under_2us_rms(station: Station, sim_edges_60s):
    rig, triggers = sim_edges_60s
    fit = fit_clock_report(rig.station, triggers)
    assert fit.ok, fit.failures
    for name in ("left", "right"):
        local = np.linspace(triggers[name]["t"][0], triggers[name]["t"][-1], 5000)
        error = fit.models[name].to_master(local) - rig.clocks[name].to_master(local)
        assert np.sqrt(np.mean(error**2)) <= 2.0 and np.abs(error).max() <= 2.0
        assert fit.cameras[name].residual_rms_us <= 2.0
    assert fit.cameras["right"].missing_pulses > 300  # 1 % of 60 000 pulses missed, still fitted
