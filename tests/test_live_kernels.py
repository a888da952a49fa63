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


def naive_accumulate(hist, x, y, t, cell_lut, t0, t_bin, keep_every=1, block=64):
    """Each pixel's first event from t0 on within the time bins, by a plain loop; thinned,
    only the first ``block`` of every ``keep_every * block`` events, each counted pixel
    weighing ``keep_every``. Returns the histogram, the pixels counted or marked, the count
    and the events of the window passed over."""
    out = hist.astype(np.int64).copy()
    seen = set()
    added = passed_over = 0
    first = int(np.searchsorted(t, t0))
    t_end = t0 + hist.shape[0] * t_bin
    for i in range(first, len(t)):
        xi, yi, ti = int(x[i]), int(y[i]), int(t[i])
        if ti >= t_end:
            break
        if (i - first) % (keep_every * block) >= block:
            passed_over += 1
            continue
        if (yi, xi) in seen:
            continue
        seen.add((yi, xi))  # outside every sector too: its later events cost one bit test
        if cell_lut[yi, xi] < 0:
            continue
        out[(ti - t0) // t_bin, cell_lut[yi, xi]] += keep_every
        added += 1
    return out, seen, added, passed_over


def column_summaries(hist, n_d):
    """Per time column and sector: the largest count and the outermost non-empty bin (-1)."""
    blocks = hist.reshape(hist.shape[0], -1, n_d)
    nonzero = blocks > 0
    outer = np.where(nonzero.any(-1), n_d - 1 - np.argmax(nonzero[..., ::-1], -1), -1)
    return blocks.max(-1), outer


def summaries_for(hist, n_d):
    """Empty peak and outer arrays for ``hist``, as the extractor allocates them."""
    return (np.zeros((hist.shape[0], hist.shape[1] // n_d), np.uint16),
            np.full((hist.shape[0], hist.shape[1] // n_d), -1, np.int32))


def seen_bits(height, width):
    """The kernel's per-shot map of pixels already taken: a bit per pixel."""
    return np.zeros((height, -(-width // 64)), np.uint64)


def pixels_of(bits):
    """The (y, x) pixels set in a :func:`seen_bits` map."""
    ys, words = np.nonzero(bits)
    return {(int(y), int(w * 64 + b)) for y, w in zip(ys, words, strict=True) for b in range(64)
            if int(bits[y, w]) >> b & 1}


def cell_table(cell_lut):
    """The kernel's form of a cell table: uint16, the maximum for 'none'."""
    return np.where(cell_lut < 0, np.iinfo(np.uint16).max, cell_lut).astype(np.uint16)


def test_time_cuts_match_searchsorted_on_a_strided_field():
    from fieldrig.events import EVENT_DTYPE
    from fieldrig.live._kernels import time_cuts

    rng = np.random.default_rng(4)
    events = np.zeros(5000, EVENT_DTYPE)
    events["t"] = np.sort(rng.integers(0, 3000, 5000))  # many equal times
    ends = np.array([-5, 0, 1, 999, 1000, 1500, 2999, 3000, 10_000], np.int64)
    np.testing.assert_array_equal(time_cuts(events["t"], ends), np.searchsorted(events["t"], ends))
    assert time_cuts(events["t"][:0], ends).tolist() == [0] * len(ends)


@pytest.mark.parametrize("keep_every,block", [(1, 64), (2, 7), (4, 64), (16, 3)])
def test_accumulate_dt_takes_each_pixels_first_event_as_the_reference(keep_every, block):
    from fieldrig.live._kernels import accumulate_dt

    rng = np.random.default_rng(2)
    width, height, cells, n_t = 64, 48, 30, 50
    cell_lut = rng.integers(-1, cells, (height, width)).astype(np.int32)
    n = 20_000
    x = rng.integers(0, width, n).astype(np.uint16)
    y = rng.integers(0, height, n).astype(np.uint16)
    t = np.sort(rng.integers(900, 12_000, n)).astype(np.int64)
    hist = np.zeros((n_t, cells), np.uint16)
    table = cell_table(cell_lut)
    # One packet, read in two parts: the second sees the pixels the first marked.
    half = n // 2
    expected, seen_expected, count, passed_expected = naive_accumulate(
        hist, x[:half], y[:half], t[:half], cell_lut, 1000, 200, keep_every, block)
    seen_expected2 = set(seen_expected)
    peak, outer = summaries_for(hist, 10)  # 30 cells: 3 sectors of 10 distance bins
    seen = seen_bits(height, width)
    weight = np.zeros(n_t, np.uint16)
    added, passed_over = accumulate_dt(hist, peak, outer, weight, seen, table, x[:half], y[:half],
                                       t[:half],
                                       np.int64(1000), np.int64(200), np.int64(n_t), np.int64(10),
                                       np.int64(keep_every), np.int64(block))
    np.testing.assert_array_equal(hist, expected)
    assert (added, passed_over) == (count, passed_expected)
    second, seen_second, count2, passed2 = naive_accumulate(
        np.zeros_like(hist), x[half:], y[half:], t[half:], np.where(
            np.isin(np.arange(width * height).reshape(height, width),
                    [yy * width + xx for yy, xx in seen_expected2]), -1, cell_lut),
        1000, 200, keep_every, block)
    added, passed_over = accumulate_dt(hist, peak, outer, weight, seen, table, x[half:], y[half:],
                                       t[half:],
                                       np.int64(1000), np.int64(200), np.int64(n_t), np.int64(10),
                                       np.int64(keep_every), np.int64(block))
    np.testing.assert_array_equal(hist, expected + second)
    for got, want in zip((peak, outer), column_summaries(hist, 10), strict=True):
        np.testing.assert_array_equal(got, want)
    assert (added, passed_over) == (count2, passed2)
    assert pixels_of(seen) == seen_expected2 | seen_second
    np.testing.assert_array_equal(weight, np.where(hist.any(axis=1), keep_every, 0))
    np.testing.assert_array_equal(table, cell_table(cell_lut))  # the cell table is only read
    if keep_every > 1:
        assert passed_over > 0


def test_accumulate_dt_events_outside_the_bins_do_not_mark_their_pixel():
    from fieldrig.live._kernels import accumulate_dt

    none = np.iinfo(np.uint16).max
    cells = np.array([[0, 1], [none, 1]], np.uint16)
    hist = np.zeros((3, 2), np.uint16)
    # (x, y) = (0, 0): before t0, then bin 1; (1, 0): bin 2, twice; (0, 1): outside every
    # sector; (1, 1): past the last bin only.
    x = np.array([0, 0, 1, 1, 0, 1], np.uint16)
    y = np.array([0, 0, 0, 0, 1, 1], np.uint16)
    t = np.array([50, 350, 560, 570, 580, 900], np.int64)
    peak, outer = summaries_for(hist, 1)
    seen = seen_bits(2, 2)
    added, passed_over = accumulate_dt(hist, peak, outer, np.zeros(3, np.uint16), seen, cells, x,
                                       y, t, np.int64(100),
                                       np.int64(200), np.int64(3), np.int64(1), np.int64(1),
                                       np.int64(64))
    assert (added, passed_over) == (2, 0)
    np.testing.assert_array_equal(hist, [[0, 0], [1, 0], [0, 1]])
    assert pixels_of(seen) == {(0, 0), (0, 1), (1, 0)}  # (1, 1) only past the window


def test_accumulate_dt_counts_no_thinning_past_the_window():
    from fieldrig.live._kernels import accumulate_dt

    cells = np.zeros((1, 100), np.uint16)  # every pixel in cell 0
    x = np.arange(100, dtype=np.uint16)
    y = np.zeros(100, np.uint16)
    t = np.arange(100, dtype=np.int64)  # bins of 10 us from 0: 4 bins end the window at 40
    hist = np.zeros((4, 1), np.uint16)
    peak, outer = summaries_for(hist, 1)
    added, passed_over = accumulate_dt(hist, peak, outer, np.zeros(4, np.uint16),
                                       seen_bits(1, 100), cells, x, y, t,
                                       np.int64(0),
                                       np.int64(10), np.int64(4), np.int64(1), np.int64(4),
                                       np.int64(3))
    # Read 0-2, 12-14, 24-26, 36-38; passed over 3-11, 15-23, 27-35 and 39.
    assert (added, passed_over) == (12, 28)
    assert hist[:, 0].tolist() == [12, 12, 12, 12]


def naive_leading_edge(hist, n_t, min_count, fraction, weight=None, min_samples=2):
    """Per column the outermost bin reaching the threshold; ``weight`` per column (thinned)."""
    out = np.full(n_t, -1)
    for kt in range(n_t):
        column = hist[kt]
        w = 0 if weight is None else weight[kt]
        above = np.flatnonzero(column >= max(min_count, min_samples * w, fraction * column.max()))
        if above.size:
            out[kt] = above.max()
    return out


def naive_accept(edges, radius_of_bin, exit_bin, behind, min_radius, window):
    """The sector front's rule, point by point as the extractor first had it."""
    import statistics

    bins, floor, left, taken = [], -1, False, []
    for i, kd in enumerate(edges):
        if kd < 0 or kd < floor - behind or radius_of_bin[kd] < min_radius:
            continue
        if kd >= exit_bin:
            left = True
            break
        taken.append(i)
        bins.append(kd)
        floor = max(floor, int(statistics.median(bins[-window:])))
    return taken, floor, left


def naive_line(t, r):
    """Radius on the least-squares line at the newest point, and the line's speed (m/s)."""
    slope, intercept = np.polyfit(np.asarray(t), np.asarray(r), 1)
    return slope * t[-1] + intercept, slope * 1e6


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_advance_fronts_matches_the_column_by_column_rules_across_calls(seed):
    from fieldrig.live._kernels import advance_fronts

    rng = np.random.default_rng(seed)
    n_sectors, n_d, n_t = 3, 200, 300
    radius_of_bin = np.stack([np.linspace(0.5, 15.0, n_d) * (1 + 0.1 * s) for s in range(n_sectors)])
    exit_bin = np.array([110, 140, 120], np.int64)
    # Per sector a front moving out with its band, gaps, a products cloud behind it and noise.
    hist = rng.poisson(0.05, (n_t, n_sectors * n_d)).astype(np.uint16)
    for s in range(n_sectors):
        front = (20 + np.arange(n_t) * (0.4 + 0.1 * s) + rng.normal(0, 2, n_t)).astype(int)
        for kt in np.flatnonzero(rng.random(n_t) > 0.15):
            lo = s * n_d + min(front[kt], n_d - 4)
            hist[kt, lo:lo + 4] += 12
            hist[kt, s * n_d + 5: s * n_d + 5 + rng.integers(1, 30)] += 6  # the cloud
    # Some columns read thinned: a pixel weighs 4 there, a bin must hold 2 of them.
    weight = rng.choice(np.array([0, 1, 1, 4], np.uint16), n_t)
    peak, outer = column_summaries(hist, n_d)
    ring, ring_peak, ring_outer = hist.copy(), peak.astype(np.uint16), outer.astype(np.int32)
    ring_weight = weight.copy()
    params = dict(min_count=4, fraction=0.2, behind=4, window=5, min_radius=2.0, recent=10,
                  min_points=8, max_speed=3000.0)
    start_us, t_bin = 1_000_000.0, 200.0

    state = dict(bins=np.zeros((n_sectors, n_t), np.int64), t=np.zeros((n_sectors, n_t)),
                 r=np.zeros((n_sectors, n_t)), count=np.zeros(n_sectors, np.int64),
                 floor_bin=np.full(n_sectors, -1, np.int64), left=np.zeros(n_sectors, np.bool_),
                 last_column=np.full(n_sectors, -1, np.int64), estimate=np.zeros((n_sectors, 4)),
                 has_estimate=np.zeros(n_sectors, np.bool_))
    expected_estimate = [None] * n_sectors
    start = 0
    for stop in [*np.sort(rng.choice(np.arange(1, n_t), 40, replace=False)).tolist(), n_t]:
        before = state["count"].copy()
        advance_fronts(ring, ring_peak, ring_outer, ring_weight, start, stop - start, n_d,
                       radius_of_bin, exit_bin, start_us, t_bin,
                       params["min_count"], 2, params["fraction"], params["behind"], params["window"],
                       params["min_radius"], params["recent"], params["min_points"],
                       params["max_speed"], *state.values())
        # A sector that grew to 8 points or more: the line through its newest 10, if plausible.
        for s in np.flatnonzero((state["count"] > before) & (state["count"] >= 8)):
            n = state["count"][s]
            r_now, v_now = naive_line(state["t"][s, max(0, n - 10):n], state["r"][s, max(0, n - 10):n])
            if 0 < v_now < params["max_speed"]:
                expected_estimate[s] = [r_now, v_now, state["t"][s, n - 1], n]
        for s in range(n_sectors):
            assert state["has_estimate"][s] == (expected_estimate[s] is not None)
            if expected_estimate[s] is not None:
                np.testing.assert_allclose(state["estimate"][s], expected_estimate[s], rtol=1e-9)
        start = stop

    for s in range(n_sectors):
        block = hist[:, s * n_d:(s + 1) * n_d]
        edges = naive_leading_edge(block, n_t, params["min_count"], params["fraction"], weight)
        taken, floor, left = naive_accept(edges.tolist(), radius_of_bin[s], exit_bin[s],
                                          params["behind"], params["min_radius"], params["window"])
        n = state["count"][s]
        assert n == len(taken) > 30
        np.testing.assert_array_equal(state["bins"][s, :n], edges[taken])
        np.testing.assert_allclose(state["t"][s, :n], start_us + (np.array(taken) + 0.5) * t_bin)
        np.testing.assert_array_equal(state["r"][s, :n], radius_of_bin[s][edges[taken]])
        assert (state["floor_bin"][s], state["left"][s], state["last_column"][s]) == \
            (floor, left, taken[-1])
        assert state["has_estimate"][s]
    assert state["left"].all()  # every front reached its sector's end of view
    assert not ring.any() and not ring_peak.any() and (ring_outer == -1).all()  # rows cleared
    assert not ring_weight.any()


@pytest.mark.parametrize("ring_columns", [8, 13])
def test_a_ring_of_columns_grows_the_same_fronts_as_the_whole_histogram(ring_columns):
    """Accumulate, then advance up to the columns the packet has passed, packet by packet:
    rows are reused once their column is taken."""
    from fieldrig.live._kernels import accumulate_dt, advance_fronts

    rng = np.random.default_rng(5)
    n_d, width, height, n_t, t_bin = 40, 80, 60, 120, 100
    # Two sectors (left and right half), distance = |x - 40|: a front moving out from the middle.
    xs = np.broadcast_to(np.arange(width), (height, width))
    distance = np.abs(xs - width // 2)
    cells = np.where(distance < n_d, (xs >= width // 2) * n_d + distance, 65535).astype(np.uint16)
    px = rng.integers(0, width, 60_000)
    py = rng.integers(0, height, 60_000)
    arrival = np.abs(px - width // 2) * 250.0 + rng.normal(0, 60, px.size)  # 0.4 px per 100 us
    order = np.argsort(arrival)
    t = np.maximum(arrival[order], 0).astype(np.int64)
    x, y = px[order].astype(np.uint16), py[order].astype(np.uint16)
    radius_of_bin = np.stack([np.linspace(2.5, 12.0, n_d)] * 2)
    exit_bin = np.array([35, 35], np.int64)

    def run(ring):
        hist = np.zeros((ring, 2 * n_d), np.uint16)
        peak, outer = summaries_for(hist, n_d)
        seen = seen_bits(height, width)
        weight = np.zeros(ring, np.uint16)
        fronts = (np.zeros((2, n_t), np.int64), np.zeros((2, n_t)), np.zeros((2, n_t)),
                  np.zeros(2, np.int64), np.full(2, -1, np.int64), np.zeros(2, np.bool_),
                  np.full(2, -1, np.int64), np.zeros((2, 4)), np.zeros(2, np.bool_))
        done = 0
        for packet_end in range(500, n_t * t_bin + 1, 500):
            lo, hi = np.searchsorted(t, [packet_end - 500, packet_end])
            accumulate_dt(hist, peak, outer, weight, seen, cells, x[lo:hi], y[lo:hi], t[lo:hi],
                          np.int64(0),
                          np.int64(t_bin), np.int64(n_t), np.int64(n_d), np.int64(1), np.int64(64))
            complete = packet_end // t_bin
            advance_fronts(hist, peak, outer, weight, done, complete - done, n_d, radius_of_bin,
                           exit_bin, 0.0, float(t_bin), 4, 2, 0.2, 4, 5, 0.0, 10, 8, 3000.0, *fronts)
            done = complete
        return fronts

    for got, want in zip(run(ring_columns), run(n_t), strict=True):
        np.testing.assert_array_equal(got, want)
    assert run(n_t)[3].min() > 20  # both sectors tracked a front
