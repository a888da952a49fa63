"""fieldrig's .raw decoders and encoder against code we did not write: evt3, faery, expelliarmus."""

from __future__ import annotations

import numpy as np
import pytest

from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE
from fieldrig.formats import read_header, read_raw, write_evt3

from .conftest import shared_sample

evt3 = pytest.importorskip("evt3")
faery = pytest.importorskip("faery")
expelliarmus = pytest.importorskip("expelliarmus")

WRAP_US = 1 << 24


def events_from_evt3(path) -> np.ndarray:
    decoded = evt3.decode_file(str(path))
    out = np.empty(len(decoded.x), EVENT_DTYPE)
    out["x"], out["y"] = decoded.x, decoded.y
    out["p"], out["t"] = decoded.polarity, decoded.timestamp
    return out


def events_from_faery(path) -> np.ndarray:
    decoded = faery.events_stream_from_file(path).to_array()
    out = np.empty(len(decoded), EVENT_DTYPE)
    out["x"], out["y"] = decoded["x"], decoded["y"]
    out["p"], out["t"] = decoded["on"], decoded["t"]
    return out


def events_from_expelliarmus(path) -> np.ndarray:
    decoded = expelliarmus.Wizard(encoding="evt2").read(path)
    out = np.empty(len(decoded), EVENT_DTYPE)
    for name in ("x", "y", "p", "t"):
        out[name] = decoded[name]
    return out


def faery_file(path, events: np.ndarray, version: str, dimensions=(1280, 720)):
    array = np.empty(len(events), faery.EVENTS_DTYPE)
    array["t"], array["x"], array["y"] = events["t"], events["x"], events["y"]
    array["on"] = events["p"].astype(bool)
    stream = faery.events_stream_from_array(array, dimensions=dimensions)
    stream.to_file(path, version=version, zero_t0=False)
    return path


def random_events(n: int, span_us: int, seed: int, width=1280, height=720) -> np.ndarray:
    rng = np.random.default_rng(seed)
    events = np.empty(n, EVENT_DTYPE)
    events["t"] = np.sort(rng.integers(0, span_us, n))
    events["x"] = rng.integers(0, width, n)
    events["y"] = rng.integers(0, height, n)
    events["p"] = rng.integers(0, 2, n)
    return events


def shock_front_events(n_steps: int, seed: int) -> np.ndarray:
    """A ring growing over time: at each timestamp, many pixels of a few rows fire at once."""
    rng = np.random.default_rng(seed)
    chunks = []
    for step in range(n_steps):
        t = 20 * step + int(rng.integers(0, 5))
        for row in rng.choice(720, 6, replace=False):
            start = int(rng.integers(0, 1100))
            xs = np.unique(start + rng.integers(0, 180, 90))
            chunk = np.empty(xs.size, EVENT_DTYPE)
            chunk["t"], chunk["y"], chunk["x"], chunk["p"] = t, row, xs, step % 2
            chunks.append(chunk)
    return np.concatenate(chunks)


def test_real_evt3_sample_decodes_as_evt3_package():
    path = shared_sample("evt3_sample.raw")
    recording = read_raw(path)
    assert recording.header.format == "EVT3"
    assert (recording.header.width, recording.header.height) == (1280, 720)
    assert len(recording.events) == 219_596
    np.testing.assert_array_equal(recording.events, events_from_evt3(path))


def test_real_evt3_sample_keeps_the_11us_backward_time_low_that_faery_clamps():
    path = shared_sample("evt3_sample.raw")
    ours = read_raw(path).events
    theirs = events_from_faery(path)
    moved = ours["t"] != theirs["t"]
    assert moved.sum() == 1_455
    assert np.all(theirs["t"][moved] > ours["t"][moved])
    assert np.max(theirs["t"][moved] - ours["t"][moved]) <= 11
    assert np.all(np.diff(ours["t"]) >= -11)


def test_real_evt2_sample_decodes_as_faery_and_expelliarmus():
    path = shared_sample("evt2_sample.raw")
    recording = read_raw(path)
    assert recording.header.format == "EVT2"
    assert (recording.header.width, recording.header.height) == (640, 480)
    assert len(recording.events) == 539_481
    np.testing.assert_array_equal(recording.events, events_from_faery(path))
    np.testing.assert_array_equal(recording.events, events_from_expelliarmus(path))


@pytest.mark.parametrize("version", ["evt3", "evt2"])
def test_faery_files_spanning_two_wraps_decode_identically(tmp_path, version):
    events = random_events(30_000, 2 * WRAP_US + 5_000_000, seed=3)
    path = faery_file(tmp_path / f"faery.{version}.raw", events, version)
    assert read_header(path).format == version.upper()
    decoded = read_raw(path).events
    assert decoded["t"][-1] > 2 * WRAP_US
    np.testing.assert_array_equal(decoded, events)


def test_faery_evt3_file_of_shock_front_data_decodes_identically(tmp_path):
    events = shock_front_events(300, seed=4)
    path = faery_file(tmp_path / "front.raw", events, "evt3")
    np.testing.assert_array_equal(read_raw(path).events, events)


@pytest.mark.parametrize("kind", ["shock_front", "random"])
def test_fieldrig_evt3_files_decode_identically_in_faery_and_evt3(tmp_path, kind):
    if kind == "shock_front":
        events = shock_front_events(300, seed=5)
    else:
        events = random_events(30_000, 2 * WRAP_US + 3_000_000, seed=6)
    path = tmp_path / f"{kind}.raw"
    write_evt3(path, events, width=1280, height=720)
    if kind == "shock_front":  # mostly vectors: well under the 2 bytes of one ADDR_X per event
        assert (path.stat().st_size - read_header(path).data_offset) / len(events) < 0.8
    np.testing.assert_array_equal(read_raw(path).events, events)
    np.testing.assert_array_equal(events_from_evt3(path), events)
    np.testing.assert_array_equal(events_from_faery(path), events)


def test_fieldrig_evt3_triggers_decode_in_evt3(tmp_path):
    events = random_events(2_000, 3_000_000, seed=7)
    triggers = np.zeros(4, TRIGGER_DTYPE)
    triggers["t"] = [0, 10, 1_500_000, 2_999_999]
    triggers["p"] = [1, 0, 1, 0]
    triggers["id"] = [0, 0, 5, 5]
    path = tmp_path / "triggers.raw"
    write_evt3(path, events, triggers, width=1280, height=720)
    recording = read_raw(path)
    np.testing.assert_array_equal(recording.triggers, triggers)
    cd, edges = evt3.decode_file_with_triggers(str(path))
    assert len(cd.x) == len(events)
    np.testing.assert_array_equal(np.asarray(edges.timestamp), triggers["t"])
    np.testing.assert_array_equal(np.asarray(edges.id), triggers["id"])
    np.testing.assert_array_equal(np.asarray(edges.value), triggers["p"])


def test_long_gaps_and_wraps_round_trip_through_evt3_and_faery(tmp_path):
    events = random_events(400, 1_000_000, seed=8)
    events["t"][100:] += 40_000_000  # a silent gap across two wraps
    events["t"][300:] += 600_000_000  # ten silent minutes
    path = tmp_path / "gaps.raw"
    write_evt3(path, events, width=1280, height=720)
    np.testing.assert_array_equal(read_raw(path).events, events)
    np.testing.assert_array_equal(events_from_evt3(path), events)
    np.testing.assert_array_equal(events_from_faery(path), events)
