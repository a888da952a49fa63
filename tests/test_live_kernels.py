"""Live-path kernels against plain NumPy references."""

from __future__ import annotations

import numpy as np
import pytest

from fieldrig.clock import ClockModel
from fieldrig.live._kernels import local_to_master_inplace


def naive_to_master(t: np.ndarray, offset: float, drift: float, reference: float) -> np.ndarray:
    return t + np.rint(offset + drift * (t - reference)).astype(np.int64)


@pytest.mark.parametrize("offset,drift_ppm,reference", [(0.0, 0.0, 0.0), (1234.4, 0.0, 0.0),
                                                         (-5e6 + 0.5, 37.0, 1e6), (10.0, -80.0, 3e7)])
def test_local_to_master_matches_reference_and_clock_model(offset, drift_ppm, reference):
    rng = np.random.default_rng(1)
    t = np.sort(rng.integers(0, 60_000_000, 10_000)).astype(np.int64)
    expected = naive_to_master(t, offset, drift_ppm * 1e-6, reference)
    got = t.copy()
    local_to_master_inplace(got, offset, drift_ppm * 1e-6, reference)
    np.testing.assert_array_equal(got, expected)
    model = ClockModel(offset_us=offset, drift_ppm=drift_ppm, reference_us=reference)
    np.testing.assert_array_equal(got, model.to_master(t))


def test_local_to_master_on_a_field_of_a_structured_array():
    from fieldrig.events import EVENT_DTYPE

    events = np.zeros(100, EVENT_DTYPE)
    events["t"] = np.arange(100) * 7
    events["x"] = 5
    local_to_master_inplace(events["t"], 100.0, 0.0, 0.0)
    np.testing.assert_array_equal(events["t"], np.arange(100) * 7 + 100)
    assert (events["x"] == 5).all()


def test_time_cuts_match_searchsorted_on_a_strided_field():
    from fieldrig.events import EVENT_DTYPE
    from fieldrig.live._kernels import time_cuts

    rng = np.random.default_rng(4)
    events = np.zeros(5000, EVENT_DTYPE)
    events["t"] = np.sort(rng.integers(0, 3000, 5000))  # many equal times
    ends = np.array([-5, 0, 1, 999, 1000, 1500, 2999, 3000, 10_000], np.int64)
    np.testing.assert_array_equal(time_cuts(events["t"], ends), np.searchsorted(events["t"], ends))
    assert time_cuts(events["t"][:0], ends).tolist() == [0] * len(ends)


def naive_first_events(sector_lut: np.ndarray, x, y, t, t0: int, t_end: int, keep_every: int,
                       block: int, seen: set) -> tuple[list, int]:
    """Each in-sector pixel's first event in [t0, t_end) among the runs read; passed over."""
    taken, passed = [], 0
    read = np.zeros(t.size, bool)
    lo = int(np.searchsorted(t, t0))
    for start in range(lo, t.size, block * keep_every):
        read[start:start + block] = True
    inside = (t >= t0) & (t < t_end)
    passed = int((inside & ~read).sum())
    for i in np.flatnonzero(read & inside):
        if (x[i], y[i]) in seen:
            continue
        seen.add((x[i], y[i]))
        if sector_lut[y[i], x[i]] >= 0:
            taken.append((int(y[i]) * sector_lut.shape[1] + int(x[i]), int(t[i]),
                          int(sector_lut[y[i], x[i]])))
    return taken, passed


@pytest.mark.parametrize("keep_every,block", [(1, 64), (2, 7), (4, 64), (16, 3)])
def test_collect_first_events_matches_the_reference_across_calls(keep_every, block):
    from fieldrig.live._kernels import collect_first_events

    rng = np.random.default_rng(keep_every * 100 + block)
    height, width = 20, 150
    sector_lut = rng.integers(-1, 5, (height, width)).astype(np.int16)
    n = 6000
    x = rng.integers(0, width, n).astype(np.uint16)
    y = rng.integers(0, height, n).astype(np.uint16)
    t = np.sort(rng.integers(0, 10_000, n)).astype(np.int64)
    t0, t_end = 1500, 9000
    seen = np.zeros((height, -(-width // 64)), np.uint64)
    out_pixel = np.zeros(height * width + 1, np.int32)
    out_t = np.zeros(height * width + 1, np.int64)
    out_sector = np.zeros(height * width + 1, np.int16)
    count, expected, seen_ref, passed_total, passed_ref = 0, [], set(), 0, 0
    half = n // 2  # two packets: the second sees the pixels the first marked
    for part in (slice(0, half), slice(half, n)):
        count, passed = collect_first_events(seen, sector_lut, x[part], y[part], t[part], t0,
                                             t_end, keep_every, block, out_pixel, out_t,
                                             out_sector, count)
        taken, ref_passed = naive_first_events(sector_lut, x[part], y[part], t[part], t0, t_end,
                                               keep_every, block, seen_ref)
        expected += taken
        passed_total += passed
        passed_ref += ref_passed
    got = list(zip(out_pixel[:count].tolist(), out_t[:count].tolist(), out_sector[:count].tolist(),
                   strict=True))
    assert got == expected and len(got) > 100
    assert passed_total == passed_ref
    assert (passed_total > 0) == (keep_every > 1)


def naive_census(sector_lut: np.ndarray, x, y, t, t0: int, t_end: int) -> list[tuple]:
    """(pixel, first time, sector) of every in-sector pixel with an event in [t0, t_end)."""
    inside = (t >= t0) & (t < t_end) & (sector_lut[y, x] >= 0)
    pixel = y[inside].astype(np.int64) * sector_lut.shape[1] + x[inside]
    first = {}
    for p, ti in zip(pixel.tolist(), t[inside].tolist(), strict=True):
        first[p] = min(ti, first.get(p, ti))
    return sorted((p, ti, int(sector_lut.flat[p])) for p, ti in first.items())


@pytest.mark.parametrize("slices,order", [(1, "time"), (7, "time"), (7, "reversed"),
                                          (13, "shuffled")])
def test_revisiting_thinned_slices_gives_the_census_of_reading_everything(slices, order):
    from fieldrig.live._kernels import collect_first_events, revisit_first_events

    rng = np.random.default_rng(7 + slices)
    height, width = 6, 70  # crowded: a pixel's events often one microsecond apart
    sector_lut = rng.integers(-1, 5, (height, width)).astype(np.int16)
    n = 8000
    x = rng.integers(0, width, n).astype(np.uint16)
    y = rng.integers(0, height, n).astype(np.uint16)
    t = np.sort(rng.integers(0, 1500, n)).astype(np.int64)  # many equal times
    t0, t_end, size = 200, 1300, height * width + 1
    seen = np.zeros((height, -(-width // 64)), np.uint64)
    out = np.zeros(size, np.int32), np.zeros(size, np.int64), np.zeros(size, np.int16)
    n_thin, _ = collect_first_events(seen, sector_lut, x, y, t, t0, t_end, 8, 3, *out, 0)
    assert 0 < n_thin < len(naive_census(sector_lut, x, y, t, t0, t_end))
    index = np.full(height * width, -1, np.int64)
    index[out[0][:n_thin]] = np.arange(n_thin)
    settled = np.zeros_like(seen)
    by_time = np.argsort(out[1][:n_thin], kind="stable")
    cuts = np.linspace(0, n, slices + 1).astype(np.int64)
    spans = np.stack([cuts[:-1], cuts[1:]], axis=1)
    if order == "reversed":
        spans = spans[::-1].copy()
    elif order == "shuffled":
        rng.shuffle(spans)
    n_after = revisit_first_events(settled, index, seen, sector_lut, by_time, x, y, t, spans,
                                   t0, t_end, *out, n_thin)
    got = sorted(zip(*(a[:n_after].tolist() for a in out), strict=True))
    assert got == naive_census(sector_lut, x, y, t, t0, t_end)
    assert (index[out[0][:n_after]] == np.arange(n_after)).all()


def naive_binned_track(t: np.ndarray, r: np.ndarray, bin_us: float) -> tuple[np.ndarray, np.ndarray]:
    bins = ((t - t[0]) // bin_us).astype(np.int64)
    starts = np.flatnonzero(np.concatenate(([True], bins[1:] != bins[:-1])))
    counts = np.diff(np.append(starts, t.size))
    by_radius = np.lexsort((r, bins))  # within each bin (bins never decrease), by radius
    return np.add.reduceat(t, starts) / counts, r[by_radius[starts + (counts - 1) // 2]]


@pytest.mark.parametrize("n,span_us", [(1, 10.0), (2, 10.0), (7, 3000.0), (5000, 20_000.0),
                                       (5000, 400.0)])
def test_binned_track_matches_the_reference(n, span_us):
    from fieldrig.live._kernels import binned_track

    rng = np.random.default_rng(n)
    t = np.sort(rng.uniform(1e6, 1e6 + span_us, n))
    t[n // 2:n // 2 + 3] = t[n // 2]  # equal times, and a bin edge met exactly
    r = rng.normal(5.0, 1.0, n)
    got_t, got_r = binned_track(t, r, 250.0)
    want_t, want_r = naive_binned_track(t, r, 250.0)
    np.testing.assert_allclose(got_t, want_t, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(got_r, want_r)


@pytest.mark.parametrize("step", [1, -1])
def test_count_pixel_events_matches_the_reference_and_skips_out_of_frame(step):
    from fieldrig.events import EVENT_DTYPE
    from fieldrig.live._kernels import count_pixel_events

    rng = np.random.default_rng(7)
    events = np.zeros(20_000, EVENT_DTYPE)
    events["x"] = rng.integers(0, 70, events.size)  # some beyond the 64 x 48 frame
    events["y"] = rng.integers(0, 52, events.size)
    counts = np.full((48, 64), 5, np.int32)
    count_pixel_events(counts, events["x"], events["y"], np.int32(step))  # strided fields
    want = np.full((48, 64), 5, np.int32)
    inside = (events["x"] < 64) & (events["y"] < 48)
    np.add.at(want, (events["y"][inside], events["x"][inside]), step)
    np.testing.assert_array_equal(counts, want)
