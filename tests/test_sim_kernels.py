"""The simulator's numba kernels against plain, obvious NumPy references."""

from __future__ import annotations

import numpy as np
import pytest

from fieldrig.sim import _kernels

M64 = (1 << 64) - 1
GOLDEN = 0x9E3779B97F4A7C15


def mix_ref(z: int) -> int:
    z &= M64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
    return z ^ (z >> 31)


def unit_ref(key: int, counter: int) -> float:
    return ((mix_ref(key + counter * GOLDEN) >> 11) + 1.0) * 2.0**-53


def normal_ref(key: int, counter: int) -> float:
    a, b = unit_ref(key, counter), unit_ref(key, counter + 1)
    return float(np.clip(np.sqrt(-2 * np.log(a)) * np.cos(2 * np.pi * b), -4.0, 4.0))


def poisson_ref(mean: float, key: int) -> int:
    if mean <= 0:
        return 0
    u, k, p = unit_ref(key, 0), 0, np.exp(-mean)
    cdf = p
    while u > cdf:
        k += 1
        p *= mean / k
        cdf += p
    return k


def keys_ref(base: int, rows: list[int], n_cols: int) -> np.ndarray:
    out = []
    for r in rows:
        row_key = mix_ref(base ^ mix_ref(r & M64))
        out += [mix_ref(row_key ^ mix_ref(c + GOLDEN)) for c in range(n_cols)]
    return np.array(out, np.uint64)


def burst_ref(x, y, on_start, on_width, n_on, off_start, off_width, n_off, jitter, keys,
              t_min, t0, t1):
    rows = []
    for i in range(len(x)):
        key = int(keys[i])
        for j in range(n_on[i] + n_off[i]):
            u = unit_ref(key, 3 * j)
            dt = jitter * normal_ref(key, 3 * j + 1)
            if j < n_on[i]:
                t, p = on_start[i] + u * on_width[i] + dt, 1
            else:
                t, p = off_start[i] + u * off_width[i] + dt, 0
            t = int(np.floor(max(t, t_min)))
            if t0 <= t < t1:
                rows.append((x[i], y[i], p, t))
    return rows


def poisson_pixels_ref(x, y, start, rate, keys, slot, t0, t1):
    rows = []
    for i in range(len(x)):
        for s in range(int(np.floor(t0 / slot)), int(np.floor((t1 - 1) / slot)) + 1):
            a, b = max(float(s * slot), start[i]), float((s + 1) * slot)
            if b <= a:
                continue
            key = mix_ref(int(keys[i]) ^ mix_ref(s & M64))
            for j in range(poisson_ref(rate[i] * (b - a), key)):
                t = int(np.floor(a + unit_ref(key, 2 * j + 1) * (b - a)))
                if t0 <= t < t1:
                    rows.append((x[i], y[i], 1 if unit_ref(key, 2 * j + 2) <= 0.5 else 0, t))
    return rows


def as_rows(out) -> list[tuple[int, int, int, int]]:
    return [tuple(int(v) for v in row) for row in zip(*out, strict=True)]


def test_stream_keys_match_reference():
    base = 0xDEADBEEF12345678
    rows = np.array([0, 1, 7, -3], np.int64)
    got = _kernels.stream_keys(np.uint64(base), rows, 5)
    assert np.array_equal(got, keys_ref(base, [int(r) for r in rows], 5))
    assert len(np.unique(got)) == len(got)


@pytest.fixture(scope="module")
def bursts():
    rng = np.random.default_rng(4)
    n = 60
    on_start = rng.uniform(0, 2000, n)
    return dict(
        x=rng.integers(0, 1280, n).astype(np.uint16), y=rng.integers(0, 720, n).astype(np.uint16),
        on_start=on_start, on_width=rng.uniform(0, 200, n), n_on=rng.integers(0, 6, n).astype(np.int32),
        off_start=on_start + rng.uniform(0, 300, n), off_width=rng.uniform(0, 200, n),
        n_off=rng.integers(0, 6, n).astype(np.int32),
        keys=_kernels.stream_keys(np.uint64(99), np.zeros(1, np.int64), n))


@pytest.mark.parametrize(("t0", "t1", "t_min"), [(-100, 5000, 0.0), (700, 1300, -np.inf), (0, 1, 0.0)])
def test_burst_events_match_reference(bursts, t0, t1, t_min):
    b = bursts
    args = (b["x"], b["y"], b["on_start"], b["on_width"], b["n_on"], b["off_start"],
            b["off_width"], b["n_off"], 12.0, b["keys"])
    got = as_rows(_kernels.burst_events(*args, float(t_min), np.int64(t0), np.int64(t1)))
    assert got == [tuple(int(v) for v in r) for r in burst_ref(*args, t_min, t0, t1)]


def test_burst_jitter_is_clipped_normal(bursts):
    one = {k: v[:1] for k, v in bursts.items()}
    n = 20_000
    *_, t = _kernels.burst_events(
        one["x"], one["y"], np.array([1e5]), np.array([0.0]), np.array([n], np.int32),
        np.array([0.0]), np.array([0.0]), np.array([0], np.int32), 10.0, one["keys"],
        -np.inf, np.int64(0), np.int64(10**6))
    dt = t - 1e5 + 0.5  # floor removes half a microsecond on average
    assert abs(dt.mean()) < 0.3 and abs(dt.std() - 10.0) < 0.3 and np.abs(dt).max() <= 41


def test_poisson_events_match_reference():
    rng = np.random.default_rng(5)
    n = 30
    x = rng.integers(0, 100, n).astype(np.uint16)
    y = rng.integers(0, 100, n).astype(np.uint16)
    start = np.where(rng.random(n) < 0.3, -np.inf, rng.uniform(-500, 3000, n))
    rate = rng.uniform(0, 0.004, n)
    keys = _kernels.stream_keys(np.uint64(7), np.zeros(1, np.int64), n)
    for t0, t1 in [(-1000, 4000), (1234, 2345)]:
        got = as_rows(_kernels.poisson_events(x, y, start, rate,
                                              _kernels.full_slot_p0(rate, np.int64(1000)), keys,
                                              np.int64(1000), np.int64(t0), np.int64(t1)))
        assert got == [tuple(int(v) for v in r)
                       for r in poisson_pixels_ref(x, y, start, rate, keys, 1000, t0, t1)]


def test_poisson_events_above_255_per_slot_match_reference():
    """Counts saturate in the kernel's first pass; such slots are drawn again."""
    x = np.arange(4, dtype=np.uint16)
    start = np.array([-np.inf, 200.0, 1500.0, -np.inf])
    rate = np.array([0.3, 0.3, 0.001, 0.0])
    keys = _kernels.stream_keys(np.uint64(9), np.zeros(1, np.int64), 4)
    for t0, t1 in [(0, 2000), (500, 1700)]:
        got = as_rows(_kernels.poisson_events(x, x, start, rate,
                                              _kernels.full_slot_p0(rate, np.int64(1000)), keys,
                                              np.int64(1000), np.int64(t0), np.int64(t1)))
        assert len(got) > 300
        assert got == [tuple(int(v) for v in r)
                       for r in poisson_pixels_ref(x, x, start, rate, keys, 1000, t0, t1)]


def test_poisson_counts_have_the_right_mean():
    n = 4000
    keys = _kernels.stream_keys(np.uint64(11), np.zeros(1, np.int64), n)
    x = np.zeros(n, np.uint16)
    rate = np.full(n, 0.002)
    *_, t = _kernels.poisson_events(x, x, np.full(n, -np.inf), rate,
                                    _kernels.full_slot_p0(rate, np.int64(1000)), keys,
                                    np.int64(1000), np.int64(0), np.int64(1000))
    assert abs(len(t) / n - 2.0) < 0.1  # mean 2 per pixel, standard error 0.022


def test_counting_sort_scatter_is_a_stable_sort_of_the_concatenation():
    from fieldrig.events import EVENT_DTYPE

    rng = np.random.default_rng(8)
    t0, t1 = 100, 160
    parts = []
    for n in (700, 0, 1300):
        parts.append((rng.integers(0, 1280, n).astype(np.uint16),
                      rng.integers(0, 720, n).astype(np.uint16),
                      rng.integers(0, 2, n).astype(np.int16),
                      rng.integers(t0, t1, n).astype(np.int64)))
    counts = np.zeros(t1 - t0 + 1, np.int64)
    for part in parts:
        _kernels.count_times(part[3], np.int64(0), np.int64(t0), counts)
    next_slot = np.cumsum(counts)
    out = np.empty(2000, EVENT_DTYPE)
    for part in parts:
        _kernels.scatter_sorted(*part, np.int64(0), np.int64(t0), next_slot, out["x"], out["y"], out["p"], out["t"])
    order = np.argsort(np.concatenate([p[3] for p in parts]), kind="stable")
    for k, name in enumerate(EVENT_DTYPE.names):
        assert np.array_equal(out[name], np.concatenate([p[k] for p in parts])[order])


def test_counting_sort_shifts_each_part():
    from fieldrig.events import EVENT_DTYPE

    t0, shift = 5_000, np.int64(4_900)
    relative = (np.zeros(3, np.uint16), np.ones(3, np.uint16), np.ones(3, np.int8),
                np.array([100, 100, 150], np.int32))
    absolute = (np.full(2, 7, np.uint16), np.full(2, 8, np.uint16), np.zeros(2, np.int16),
                np.array([5_000, 5_049], np.int64))
    counts = np.zeros(101, np.int64)
    for part, s in ((relative, shift), (absolute, np.int64(0))):
        _kernels.count_times(part[3], s, np.int64(t0), counts)
    next_slot = np.cumsum(counts)
    out = np.empty(5, EVENT_DTYPE)
    for part, s in ((relative, shift), (absolute, np.int64(0))):
        _kernels.scatter_sorted(*part, s, np.int64(t0), next_slot, out["x"], out["y"], out["p"],
                                out["t"])
    assert out["t"].tolist() == [5_000, 5_000, 5_000, 5_049, 5_050]
    assert out["x"].tolist() == [0, 0, 7, 7, 0] and out["p"].tolist() == [1, 1, 0, 0, 1]


@pytest.mark.parametrize("offset_us, drift_ppm, reference_us",
                         [(0.0, 0.0, 0.0), (-1_234_567.5, 37.3, 0.0), (-0.5, -49.9, 123_456.0)])
def test_master_to_local_is_clock_model_to_local_rounded(offset_us, drift_ppm, reference_us):
    from fieldrig.clock import ClockModel

    clock = ClockModel(offset_us=offset_us, drift_ppm=drift_ppm, reference_us=reference_us)
    rng = np.random.default_rng(4)
    t = np.concatenate([rng.integers(0, 10**10, 100_000), np.arange(-3, 3)]).astype(np.int64)
    k = drift_ppm * 1e-6
    got = t.copy()
    _kernels.master_to_local(got, offset_us, k * reference_us, 1.0 + k)
    assert np.array_equal(got, np.rint(clock.to_local(t)).astype(np.int64))


def test_local_stamps_are_master_to_local_of_each_microsecond():
    t0, n, k = 98_765_432, 3000, -41.7e-6
    offset, reference = -1_500_000.25, 5_000.0
    got = _kernels.local_stamps(np.int64(t0), n, offset, k * reference, 1.0 + k)
    want = np.arange(t0, t0 + n, dtype=np.int64)
    _kernels.master_to_local(want, offset, k * reference, 1.0 + k)
    assert np.array_equal(got, want)


def test_merge_sorted_is_a_stable_sort_of_the_two_runs():
    from fieldrig.events import EVENT_DTYPE

    rng = np.random.default_rng(12)
    t0, shift = 2_000, np.int64(1_900)
    a = (rng.integers(0, 1280, 500).astype(np.uint16), rng.integers(0, 720, 500).astype(np.uint16),
         rng.integers(0, 2, 500).astype(np.int8), np.sort(rng.integers(100, 150, 500)).astype(np.int32))
    b = np.zeros(80, EVENT_DTYPE)
    b["x"], b["t"] = 9, np.sort(rng.integers(t0, t0 + 50, 80))
    stamps = np.arange(t0, t0 + 50, dtype=np.int64) * 10
    out = np.empty(580, EVENT_DTYPE)
    _kernels.merge_sorted(*a, shift, b["x"], b["y"], b["p"], b["t"], np.int64(t0), stamps,
                          out["x"], out["y"], out["p"], out["t"])
    t = np.concatenate([a[3] + shift, b["t"]])
    order = np.argsort(t, kind="stable")
    assert np.array_equal(out["t"], t[order] * 10)
    assert np.array_equal(out["x"], np.concatenate([a[0], b["x"]])[order])
    assert np.array_equal(out["p"], np.concatenate([a[2], b["p"]])[order])


def test_led_events_match_reference():
    """Edge e at epoch + e half-period (+ latency): ON bursts at even edges, OFF at odd."""
    px = np.array([10, 11, 12], np.uint16)
    py = np.array([20, 20, 21], np.uint16)
    means = np.array([0.7, 3.0, 1.5])
    base, epoch, half, latency, width, jitter = 0xABCDEF, 250.0, 500.0, 5.0, 10.0, 8.0
    for e0, e1, t0, t1 in [(-3, 2, -1500, 800), (4, 9, 2400, 4100)]:
        edges = np.arange(e0, e1, dtype=np.int64)
        keys = _kernels.stream_keys(np.uint64(base), edges, 3)
        counts = np.array([poisson_ref(means[i % 3], mix_ref(int(k) ^ int(_kernels.COUNT_SALT)))
                           for i, k in enumerate(keys)])
        rising = np.repeat(edges % 2 == 0, 3)
        start = np.repeat(epoch + edges * half + latency, 3)
        want = burst_ref(np.tile(px, len(edges)), np.tile(py, len(edges)), start,
                         np.full(len(start), width), np.where(rising, counts, 0), start,
                         np.full(len(start), width), np.where(rising, 0, counts), jitter, keys,
                         -np.inf, t0, t1)
        got = as_rows(_kernels.led_events(px, py, means, np.uint64(base), epoch, half, latency,
                                          width, jitter, np.int64(e0), np.int64(e1),
                                          np.int64(t0), np.int64(t1)))
        assert len(got) > 5
        assert got == [tuple(int(v) for v in r) for r in want]


@pytest.mark.parametrize("rate_hz", [0.5, 2000.0])
def test_background_events_are_uniform_poisson_and_cut_exactly(rate_hz):
    width, height, slot = 64, 48, 1000
    n_pixels = width * height
    key = np.uint64(12345)

    def window(t0, t1):
        return _kernels.background_events(key, n_pixels, width, rate_hz * 1e-6, np.int64(slot),
                                          np.int64(t0), np.int64(t1))

    whole = window(-3_000, 200_000)
    parts = [window(a, b) for a, b in [(-3_000, -2_500), (-2_500, 999), (999, 1_000),
                                       (1_000, 77_777), (77_777, 200_000)]]
    for column, *cut in zip(whole, *parts, strict=True):
        # Same events, in the same order within each slot (windows sort by time after).
        np.testing.assert_array_equal(np.sort(column), np.sort(np.concatenate(cut)))
    x, y, p, t = whole
    assert t.min() >= -3_000 and t.max() < 200_000
    expected = rate_hz * 1e-6 * 203_000 * n_pixels
    assert abs(len(t) - expected) < 5 * np.sqrt(expected) + 1
    assert x.max() < width and y.max() < height
    if rate_hz > 1:  # enough events for the shape of their distribution
        per_pixel = np.bincount(y.astype(np.int64) * width + x, minlength=n_pixels)
        chi2 = ((per_pixel - per_pixel.mean()) ** 2 / per_pixel.mean()).sum()
        assert chi2 < n_pixels + 5 * np.sqrt(2 * n_pixels)  # uniform over pixels
        per_us = np.bincount(t % slot, minlength=slot)
        chi2 = ((per_us - per_us.mean()) ** 2 / per_us.mean()).sum()
        assert chi2 < slot + 5 * np.sqrt(2 * slot)  # uniform within a slot
        assert abs(p.mean() - 0.5) < 0.01
