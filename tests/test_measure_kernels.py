"""Every measurement kernel against its plain NumPy reference in tests/naive.py."""

import numpy as np
import pytest

from fieldrig.events import EVENT_DTYPE
from fieldrig.measure import (
    _extract_kernels,
    _fit_kernels,
    _polar_kernels,
    _stats_kernels,
    _uncertainty_kernels,
)
from fieldrig.measure.polar import limb_radius

from . import naive


@pytest.fixture(scope="module")
def events():
    rng = np.random.default_rng(7)
    ev = np.empty(5000, EVENT_DTYPE)
    ev["x"] = rng.integers(0, 70, ev.size)  # some beyond a 64-wide frame
    ev["y"] = rng.integers(0, 40, ev.size)
    ev["p"] = rng.integers(0, 2, ev.size)
    ev["t"] = np.sort(rng.integers(-500, 20_000, ev.size))
    return ev


def test_pixel_counts(events):
    args = (events["x"], events["y"], events["t"], 1000, 15_000, 64, 36)
    np.testing.assert_array_equal(_extract_kernels.pixel_counts(*args), naive.pixel_counts(*args))


def test_rate_histogram(events):
    args = (events["t"], 100, 37, 400)
    np.testing.assert_array_equal(_extract_kernels.rate_histogram(*args), naive.rate_histogram(*args))


@pytest.mark.parametrize("first_k", [0, 1, 2])
def test_sector_split(events, first_k):
    rng = np.random.default_rng(3)
    sectors = rng.integers(-1, 5, (36, 64)).astype(np.int16)
    args = (events["x"], events["y"], events["t"], sectors, 0, 18_000, 5)
    offsets, index = _extract_kernels.sector_split(*args, 0)
    ref_offsets, ref_index = naive.sector_split(*args)
    np.testing.assert_array_equal(offsets, ref_offsets)
    np.testing.assert_array_equal(index, ref_index)
    if first_k:
        _, index_k = _extract_kernels.sector_split(*args, first_k)
        kept = set(index_k.tolist())
        seen: dict[tuple[int, int], int] = {}
        for i in index:  # sector order; within a pixel, time order
            key = (int(events["x"][i]), int(events["y"][i]))
            seen[key] = seen.get(key, 0) + 1
            assert (i in kept) == (seen[key] <= first_k)


def test_box_density_is_eq8_window_sum():
    rng = np.random.default_rng(5)
    n_d, n_t = 50, 80
    i = rng.integers(-3, n_d + 3, 400)  # some outside the histogram: not counted
    j = rng.integers(-3, n_t + 3, 400)
    band = rng.random(400) < 0.8  # most along a band, as in an ROI
    i[band] = (0.5 * j[band] + rng.integers(0, 6, int(band.sum()))).astype(np.int64)
    hist = naive.dt_histogram(i.astype(float), j, 0.0, 1.0, n_d, 0, 1, n_t)
    for rd, rt in [(0, 0), (2, 2), (3, 1)]:
        np.testing.assert_array_equal(_extract_kernels.box_density(i, j, n_d, n_t, rd, rt),
                                      naive.box_density(i, j, hist, rd, rt))


@pytest.mark.parametrize("direction", [-1, 1])
def test_slope_walk_is_algorithm_1(direction):
    rng = np.random.default_rng(6)
    t = np.sort(rng.uniform(0, 10_000, 800))
    d = 50 + 0.02 * t - 4e-7 * t**2 + rng.normal(0, 0.7, t.size)
    stray = rng.random(t.size) < 0.05
    d[stray] += rng.uniform(-30, 30, int(stray.sum()))
    mid = t.size // 2
    start, stop = (mid - 1, -1) if direction < 0 else (mid + 1, t.size)
    reference = (d[mid + 100], t[mid + 100]) if direction < 0 else (d[mid - 100], t[mid - 100])
    benchmark = (d[mid], t[mid])
    k = (benchmark[0] - reference[0]) / (benchmark[1] - reference[1])
    keep = np.zeros(t.size, bool)
    _extract_kernels.slope_walk(d, t, start, stop, direction, reference[0], reference[1],
                        benchmark[0], benchmark[1], k, 0.2 * abs(k), 10.0, keep)
    expected = naive.slope_walk(d, t, start, stop, direction, reference, benchmark, k,
                                0.2 * abs(k), 10.0)
    assert set(np.flatnonzero(keep).tolist()) == expected
    assert 100 < len(expected) < t.size // 2 + 1


def test_limb_radius_kernel_and_vectorised_equal_eq_12_14():
    rng = np.random.default_rng(8)
    for _ in range(50):
        xa, ya, xb, yb = rng.uniform(0, 1280, 4)
        args = (xa, ya, xb, yb, 632.0, 355.0, 856.0, 21.5)
        expected = naive.limb_radius_vectors(*args)
        assert _polar_kernels.limb_radius(*args) == pytest.approx(expected, rel=1e-12, abs=1e-12)
        assert float(limb_radius(*args)) == pytest.approx(expected, rel=1e-9, abs=1e-9)


def test_radius_bounds_are_the_corners_of_the_error_box():
    rng = np.random.default_rng(9)
    xa = rng.uniform(300, 900, 6)
    ya = rng.uniform(100, 500, 6)
    args = (600.0, 500.0, 632.0, 355.0, 856.0, 22.0, 20.0, 5.0, 2.0, 1.0, 0.001)
    lo, hi = _uncertainty_kernels.radius_bounds(xa, ya, *args)
    ref_lo, ref_hi = naive.radius_bounds(xa, ya, *args)
    np.testing.assert_allclose(lo, ref_lo, rtol=1e-12)
    np.testing.assert_allclose(hi, ref_hi, rtol=1e-12)
    nominal = limb_radius(xa, ya, 600.0, 500.0, 632.0, 355.0, 856.0, 22.0)
    assert np.all(lo < nominal) and np.all(nominal < hi)


def test_polar_tables_match_numpy():
    from fieldrig.station import load_station

    from .conftest import DEFAULT_STATION

    station = load_station(DEFAULT_STATION)
    cam = station.cameras["left"]
    xb, yb = 600.5, 480.25
    xo, yo = cam.principal_px
    ys, xs = np.mgrid[0:cam.height, 0:cam.width].astype(float)
    alpha_rad = np.arctan2(ys - yb, xs - xb)
    alpha = alpha_rad.copy()
    geometry = (np.ascontiguousarray(cam.R.T), cam.position, station.blast.center, 0.0)
    d, radius, visible = _polar_kernels.polar_tables(alpha, xb, yb, xo, yo, cam.focal_px, 22.0,
                                               *geometry)
    np.testing.assert_allclose(d, np.hypot(xs - xb, ys - yb))
    np.testing.assert_array_equal(d, np.sqrt((xs - xb) ** 2 + (ys - yb) ** 2))
    np.testing.assert_allclose(alpha, np.degrees(np.arctan2(ys - yb, xs - xb)) % 360, atol=1e-9)
    np.testing.assert_allclose(radius, limb_radius(xs, ys, xb, yb, xo, yo, cam.focal_px, 22.0),
                               rtol=1e-9)
    rays = cam.ray(xs, ys)
    tangent_z = cam.position[2] + rays[..., 2] * (rays @ (station.blast.center - cam.position))
    np.testing.assert_array_equal(visible, tangent_z > 0.0)
    sector = _polar_kernels.sector_table(alpha_rad, xb, yb, xo, yo, cam.focal_px, *geometry, 5.0, 36,
                                   4.0)
    np.testing.assert_array_equal(alpha_rad, np.arctan2(ys - yb, xs - xb))  # left as it was
    np.testing.assert_array_equal(sector, naive.sector_table(alpha, d, visible, 5.0, 36, 4.0))
    centre = 5.0 + 10.0 * sector[sector >= 0]
    off = np.abs((alpha[sector >= 0] - centre + 180) % 360 - 180)
    assert off.max() <= 2.0 + 1e-9
    outside = (sector < 0) & visible & (d >= 1)
    off_all = np.abs((alpha[outside] - 5.0 + 5.0) % 10.0 - 5.0)
    assert off_all.min() > 2.0 - 1e-9


def test_robust_polyfit_rejects_outliers_and_reaches_the_quantile():
    rng = np.random.default_rng(10)
    x = np.linspace(-1, 1, 4000)
    truth = 5 + 2 * x - 0.3 * x**2 + 0.05 * x**3
    y = truth + rng.normal(0, 0.01, x.size)
    y[::50] += 3.0  # outliers
    mask = np.ones(x.size, bool)
    coefficients, inlier, _ = _fit_kernels.robust_polyfit(x, y, mask, 3, 3.0, 8, 0.5, 0)
    fitted = np.polynomial.polynomial.polyval(x, coefficients)
    assert np.abs(fitted - truth).max() < 2e-3  # a fifth of the noise; outliers would be 0.06
    assert not inlier[::50].any() and inlier.sum() > 0.97 * (x.size - x.size // 50)
    reference = np.polynomial.polynomial.polyfit(x[inlier], y[inlier], 3)
    np.testing.assert_allclose(coefficients, reference, atol=1e-10)
    coefficients, inlier, _ = _fit_kernels.robust_polyfit(x, y, mask, 3, 3.0, 8, 0.9, 30)
    above = y[inlier] > np.polynomial.polynomial.polyval(x[inlier], coefficients)
    assert above.mean() == pytest.approx(0.1, abs=0.01)


def test_sorted_rate_histogram(events):
    for args in [(100, 37, 400), (-700, 20, 1500), (25_000, 10, 5)]:
        np.testing.assert_array_equal(_extract_kernels.sorted_rate_histogram(events["t"], *args),
                                      naive.rate_histogram(events["t"], *args))


def _census(x, y, t, sectors, first, first_k, dtype=np.uint16, hot_events=40):
    state = np.empty(sectors.size, dtype)
    return _extract_kernels.pixel_census(x, y, t, sectors, state, first, first_k, hot_events)


@pytest.mark.parametrize("first_k", [0, 1, 3, 300, 2000])
@pytest.mark.parametrize("dtype", [np.uint16, np.uint32])
def test_pixel_census_counts_every_event_and_keeps_first_events(events, first_k, dtype):
    rng = np.random.default_rng(5)
    sectors = rng.integers(-1, 5, (36, 64)).astype(np.int16)
    x, y, t = events["x"], events["y"], events["t"]
    # one pixel past the state's saturating count, its events before and after ``first``
    x, y, t = (np.concatenate([a[:1700], np.full(1500, v, a.dtype), a[1700:],
                               np.full(1500, v, a.dtype)]) for a, v in ((x, 3), (y, 2), (t, 0)))
    t = np.sort(t)
    first = 3200
    counts = naive.pixel_counts(x, y, t, -10**9, 10**9, 64, 36)
    for hot_events in (0, 1, 2, 2999, 3050):  # about the saturated pixel's count too
        hot = _census(x, y, t, sectors, first, first_k, dtype, hot_events)[0]
        np.testing.assert_array_equal(hot, counts > hot_events)
    hot, kept, pixel, kept_t, kept_sector, ordered = _census(x, y, t, sectors, first,
                                                             first_k, dtype)
    assert ordered
    np.testing.assert_array_equal(hot, counts > 40)
    every = naive.first_events(x, y, 64, 36, first, first_k)
    every = every[sectors[y[every], x[every]] >= 0] if every.size else every
    np.testing.assert_array_equal(kept, every)
    np.testing.assert_array_equal(pixel, y[kept].astype(np.int64) * 64 + x[kept])
    np.testing.assert_array_equal(kept_t, t[kept])
    np.testing.assert_array_equal(kept_sector, sectors[y[kept], x[kept]])


@pytest.mark.parametrize("swap", [0, 1, 1699, 1700, 1701, 4998])
def test_pixel_census_tells_whether_times_are_in_order(events, swap):
    sectors = np.zeros((36, 64), np.int16)
    x, y, t = events["x"], events["y"], events["t"].copy()
    assert _census(x, y, t, sectors, 1700, 1)[-1]
    t[swap], t[swap + 1] = t[swap + 1] + 1, t[swap]  # one step back, anywhere
    assert not _census(x, y, t, sectors, 1700, 1)[-1]
    assert _census(x[:0], y[:0], t[:0], sectors, 0, 1)[-1]


@pytest.mark.parametrize("width", [1, 3, 64, 1279, 1280, 4096, 65535])
def test_row_of_is_integer_division(width):
    rng = np.random.default_rng(width)
    pixels = np.concatenate([np.arange(3 * width + 2), rng.integers(0, 2**31 - 1, 20_000),
                             np.arange(2**31 - 3 * width, 2**31 - 1)])
    rows = np.array([_extract_kernels._row_of(int(p), width, 1.0 / width) for p in pixels[::7]])
    np.testing.assert_array_equal(rows, pixels[::7] // width)


@pytest.mark.parametrize("first_k", [1, 3])
def test_census_then_grouping_equals_the_two_pass_split(events, first_k):
    rng = np.random.default_rng(11)
    sectors = rng.integers(-1, 5, (36, 64)).astype(np.int16)
    hot = rng.random(sectors.shape) < 0.1
    x, y, t = events["x"], events["y"], events["t"]
    first = int(np.searchsorted(t, 0))
    _, kept, pixel, kept_t, kept_sector, _ = _census(x, y, t, sectors, first, first_k)
    xb, yb = 30.25, 17.5
    offsets, index, pixel_grouped, d, t_grouped = _extract_kernels.group_by_sector(
        kept, pixel, kept_t, kept_sector, hot, xb, yb, 5)
    two_pass = _extract_kernels.sector_split(x, y, t, np.where(hot, -1, sectors).astype(np.int16), 0,
                                     int(t[-1]) + 1, 5, first_k)
    np.testing.assert_array_equal(offsets, two_pass[0])
    np.testing.assert_array_equal(index, two_pass[1])
    np.testing.assert_array_equal(d, np.sqrt((x[index] - xb) ** 2 + (y[index] - yb) ** 2))
    np.testing.assert_array_equal(t_grouped, t[index])
    np.testing.assert_array_equal(pixel_grouped, y[index].astype(np.int64) * 64 + x[index])


@pytest.fixture(scope="module")
def middle_shot():
    from fieldrig.station import Station, load_station

    from .conftest import DEFAULT_STATION

    data = load_station(DEFAULT_STATION).to_toml_dict()
    data["camera"] = [c for c in data["camera"] if c["name"] == "middle"]
    station = Station.model_validate(data)
    return station, naive.synthetic_shot(station, seed=4, detonation_us=5_000)["middle"]


@pytest.mark.parametrize(("overrides", "strict"), [({}, {}), ({"first_events_per_pixel": 0}, {}),
                                                  ({"roi_tolerance_px": 8.0},
                                                   {"min_front_events": 2500})])
def test_extract_fronts_matches_numpy(middle_shot, overrides, strict):
    from fieldrig.measure import MeasureConfig, PolarMap
    from fieldrig.measure.extract import extract_camera, sector_windows

    station, events = middle_shot
    config = MeasureConfig(**overrides)
    polar = PolarMap.cached(station, station.cameras["middle"], config)
    fronts = extract_camera(events, polar, config, 5_000)
    d = np.concatenate([s.d_px for s in fronts.sectors])
    t = np.concatenate([s.t_us for s in fronts.sectors])
    offsets = np.cumsum([0] + [s.d_px.size for s in fronts.sectors])
    todo, d_start, d_end, _ = sector_windows(polar, offsets, config)
    args = (d, t, offsets, todo, d_start, d_end)
    config = config.model_copy(update=strict)  # more front events asked for: status 2
    status, rois, seeds, front = _extract_kernels.extract_fronts(
        *args, config.window_width_px, config.t_bin_us, config.window_time_us,
        config.roi_band_px[0], config.roi_band_px[1], config.roi_growth, config.roi_tolerance_px,
        config.d_bin_px, config.density_radius_px, config.density_radius_bins,
        config.seed_separation, config.slope_tolerance, config.rebase_px,
        config.min_front_events)
    ref_status, ref_rois, ref_seeds, ref_front = naive.extract_fronts(*args, config)
    np.testing.assert_array_equal(status, ref_status)
    np.testing.assert_array_equal(rois, ref_rois)
    np.testing.assert_array_equal(seeds, ref_seeds)
    np.testing.assert_array_equal(front, ref_front)
    assert (status == 0).sum() >= 5  # the comparison covers real fronts
    if strict:
        assert (status == 2).any()


def test_percentile_inplace_is_numpy_percentile():
    rng = np.random.default_rng(15)
    for n in [1, 2, 3, 7, 100, 101, 1999, 2000]:
        for values in (rng.normal(size=n), rng.integers(0, 4, n).astype(float)):
            for q in (0.0, 1.0, 2.0, 37.5, 50.0, 98.0, 99.0, 100.0):
                assert _stats_kernels.percentile_inplace(values.copy(), q) == naive.percentile(values, q)


def test_median_inplace_is_numpy_median_and_partitions():
    rng = np.random.default_rng(16)
    assert np.isnan(_stats_kernels.median_inplace(np.empty(0)))
    for n in [1, 2, 3, 8, 100, 101, 1600, 5001]:
        for values in (rng.normal(size=n), rng.integers(0, 4, n).astype(float),
                       np.sort(rng.normal(size=n)), np.sort(rng.normal(size=n))[::-1].copy()):
            expected = naive.median(values)
            for guess in (np.nan, expected, expected + 0.1, -5.0, 5.0, values[0]):
                work = values.copy()
                assert _stats_kernels.median_inplace(work, guess) == expected
                np.testing.assert_array_equal(np.sort(work), np.sort(values))  # reordered
                k = n // 2
                assert (work[:k].max(initial=-np.inf) <= work[k]
                        <= work[k + 1:].min(initial=np.inf))


def test_median_of_and_select_counting_are_exact_order_statistics():
    rng = np.random.default_rng(21)
    assert np.isnan(_stats_kernels.median_of(np.empty(0), np.empty(0)))
    for n in [1, 2, 3, 8, 100, 511, 512, 513, 1260, 1501, 5000]:
        for values in (rng.normal(size=n), rng.integers(0, 4, n).astype(float),
                       np.abs(rng.standard_cauchy(n)), np.sort(rng.normal(size=n)),
                       np.sort(rng.normal(size=n))[::-1].copy(), np.full(n, 2.5)):
            before = values.copy()
            scratch = np.empty(n)
            assert _stats_kernels.median_of(values, scratch) == naive.median(values)
            np.testing.assert_array_equal(values, before)  # left as it is
            for k in {0, min(1, n - 1), n // 3, n // 2, n - 1}:
                assert _stats_kernels.select_counting(values, k, scratch) == naive.kth_smallest(values, k)


@pytest.mark.parametrize("degree", [1, 2, 3, 4, 5, 6])
def test_normal_fit_is_weighted_least_squares(degree):
    rng = np.random.default_rng(22)
    n = 1300
    x = np.linspace(-1.0, 1.0, n)
    y = np.polynomial.polynomial.polyval(x, rng.normal(size=degree + 1)) + rng.normal(0, 0.01, n)
    weight = rng.uniform(0.0, 1.0, n) / np.maximum(np.abs(rng.normal(0, 0.01, n)), 1e-5)
    weight[rng.random(n) < 0.1] = 0.0  # rejected points take no part
    m = degree + 1
    got = _fit_kernels._normal_fit(x, y, weight, m, np.empty(n), np.empty((m, m)), np.empty(m))
    expected = naive.weighted_polyfit(x, y, weight, degree)
    np.testing.assert_allclose(got, expected, rtol=1e-7, atol=1e-9)


def test_median_of_with_a_guess_is_the_same_median():
    rng = np.random.default_rng(23)
    for n in [1, 2, 7, 600, 1260, 1261]:
        values = rng.normal(size=n)
        expected = naive.median(values)
        for guess, width in ((expected, 0.1), (expected + 0.05, 0.1), (expected + 0.3, 0.1),
                             (-5.0, 1.0), (np.nan, 0.1), (expected, 0.0), (values[0], 1e-12)):
            assert _stats_kernels.median_of(values, np.empty(n), guess, width) == expected


def test_percentile_of_is_numpy_percentile():
    rng = np.random.default_rng(24)
    for n in [1, 2, 3, 7, 100, 511, 1260, 2000]:
        for values in (rng.normal(size=n), rng.integers(0, 4, n).astype(float),
                       np.sort(rng.uniform(3.0, 5.0, n))):
            before = values.copy()
            for q in (0.0, 1.0, 2.0, 37.5, 50.0, 98.0, 99.0, 100.0):
                assert _stats_kernels.percentile_of(values, q, np.empty(n)) == naive.percentile(values, q)
            np.testing.assert_array_equal(values, before)


@pytest.mark.parametrize("degree", [1, 2, 3, 4, 5, 6])
def test_quantile_step_is_one_reweighted_least_squares(degree):
    rng = np.random.default_rng(25)
    n = 1400
    x = np.linspace(-1.0, 1.0, n)
    truth = rng.normal(size=degree + 1)
    y = np.polynomial.polynomial.polyval(x, truth) - rng.exponential(0.02, n)
    inlier = rng.random(n) > 0.05
    start = truth + rng.normal(0, 0.01, degree + 1)
    residual = y - np.polynomial.polynomial.polyval(x, start)
    m = degree + 1
    got = _fit_kernels._quantile_step(x, y, start.copy(), residual, inlier, 0.85, 1e-4,
                                  np.empty(n), np.empty(n), np.empty((m, m)), np.empty(m))
    expected = naive.quantile_step(x, y, start, inlier, 0.85, 1e-4)
    np.testing.assert_allclose(got, expected, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("degree", [1, 2, 3, 4, 5, 6])
def test_residuals_are_polyval_bit_for_bit(degree):
    rng = np.random.default_rng(26)
    x = rng.uniform(-1.0, 1.0, 777)
    y = rng.normal(size=x.size)
    c = rng.normal(size=degree + 1)
    out = np.empty(x.size)
    _fit_kernels._residuals(x, y, c, out)
    np.testing.assert_array_equal(out, y - np.polynomial.polynomial.polyval(x, c))


def test_scaled_robust_polyfit_is_the_numpy_fit_on_scaled_time():
    rng = np.random.default_rng(27)
    t = np.sort(rng.uniform(2_000.0, 20_000.0, 1500))
    r = 1.0 + 6e-4 * t - 1e-8 * t**2 - rng.exponential(0.02, t.size)
    r[rng.random(t.size) < 0.03] -= 0.5
    c, kept, mid, scale, lo, hi, rms, count = _fit_kernels.scaled_robust_polyfit(
        t, r, 5, 3.0, 5, 0.85, 12)
    assert mid == 0.5 * (t.min() + t.max()) and scale == 0.5 * (t.max() - t.min())
    x = (t - mid) / scale
    expected, inlier = naive.robust_polyfit(x, r, np.ones(t.size, bool), 5, 3.0, 5, 0.85, 12)
    np.testing.assert_array_equal(kept, inlier)
    fitted = np.polynomial.polynomial.polyval(x, c)
    np.testing.assert_allclose(fitted, np.polynomial.polynomial.polyval(x, expected), atol=2e-5)
    assert (lo, hi, count) == (t[kept].min(), t[kept].max(), kept.sum())
    assert rms == pytest.approx(np.sqrt(np.mean((r - fitted)[kept] ** 2)), rel=1e-9)


def test_near_window_keeps_the_points_within_the_half_width():
    rng = np.random.default_rng(16)
    r = rng.uniform(0, 10, 3000)
    t = np.sort(rng.uniform(0, 1e4, 3000))
    t_near, r_near = _fit_kernels.near_window(t, r, 4.0, 1.0)
    near = np.abs(r - 4.0) <= 1.0
    np.testing.assert_array_equal(t_near, t[near])
    np.testing.assert_array_equal(r_near, r[near])


def test_interp_rows_is_np_interp_per_row():
    rng = np.random.default_rng(17)
    fp = np.arange(0.0, 50.0, 0.5)
    xp = np.cumsum(rng.uniform(0.0, 0.2, (6, fp.size)), axis=1)
    xp[2, 10:13] = xp[2, 10]  # repeated values, as np.interp allows
    rows = rng.integers(0, 6, 400)
    x = rng.uniform(-1.0, 12.0, 400)
    x[:6] = xp[np.arange(6), [0, 5, 10, 11, -1, 3]]  # exactly on knots
    x[6] = np.nan
    rows[:6] = np.arange(6)
    found = _polar_kernels.interp_rows(x, rows, xp, fp)
    np.testing.assert_array_equal(found, naive.interp_rows(x, rows, xp, fp))


@pytest.mark.parametrize("check_coverage", [True, False])
def test_local_velocity_matches_numpy(check_coverage):
    from fieldrig.measure.fit import robust_polyfit, velocity_at

    rng = np.random.default_rng(18)
    t = np.sort(rng.uniform(2_000.0, 20_000.0, 6000))
    r = 1.0 + 6e-4 * t - 1e-8 * t**2 - rng.exponential(0.02, t.size)  # ~1.6-9 m, lagging events
    r[rng.random(t.size) < 0.03] -= 0.5
    psi, _ = robust_polyfit(t, r, 5, 3.0, quantile=0.85, quantile_iterations=12)
    found = 0
    for radius in (1.2, 2.0, 4.0, 6.0, 8.0, 8.7, 12.0):
        got = velocity_at(psi, t, r, radius, 3, 1.0, 3.0, 5, 0.85, 12,
                          check_coverage=check_coverage)
        expected = naive.local_velocity(psi, t, r, radius, 1.0, 3, 3.0, 5, 0.85, 12,
                                        check_coverage)
        if expected is None:
            assert got is None
            continue
        found += 1
        assert got[0] == pytest.approx(expected[0], rel=1e-4)
        assert got[1] == pytest.approx(expected[1], abs=0.05)
    assert found >= 3


def test_front_points_gathers_time_and_table_radius(events):
    from fieldrig.measure import MeasureConfig, PolarMap
    from fieldrig.station import load_station

    from .conftest import DEFAULT_STATION

    station = load_station(DEFAULT_STATION)
    polar = PolarMap.build(station, station.cameras["left"], MeasureConfig())
    rng = np.random.default_rng(19)
    width = polar.camera.width
    index = np.sort(rng.choice(events.size, 5000, replace=False))
    pixel = (rng.integers(0, polar.camera.height, index.size) * width
             + rng.integers(0, width, index.size)).astype(np.int32)
    front = np.flatnonzero(rng.random(index.size) < 0.4)
    found = _extract_kernels.front_points(pixel, front, events["t"][index], width, *polar.limb_parameters)
    expected = naive.front_points(pixel, front, events["t"][index], polar.radius_m)
    for got, want in zip(found, expected, strict=True):
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, want)


def test_bound_velocity_matches_numpy():
    from fieldrig.measure.fit import Psi
    from fieldrig.measure.uncertainty import bound_slope, velocity_bound

    psi = Psi((6.0, 3.0, -0.6, 0.1, -0.02), 10_000.0, 8_000.0, 2_500.0, 18_000.0, 0.0, 100)
    table_r = np.linspace(0.5, 14.0, 48)
    for scale, distance in [(0.98, 4.0), (1.02, 6.0), (1.03, 8.5), (0.97, 13.9), (1.2, 0.2)]:
        bound = table_r * scale + 0.01 * np.sin(table_r)
        slope = bound_slope(bound, table_r)
        t_us = psi.time_at(distance) or 9_000.0
        v = float(psi.velocity(t_us))
        expected = naive.bound_velocity(bound, slope, table_r, distance, psi, v, t_us)
        assert velocity_bound(bound, slope, table_r, distance, psi, v, t_us) == pytest.approx(
            expected, rel=1e-9)


def test_gradient_is_np_gradient():
    rng = np.random.default_rng(20)
    for n in (2, 3, 48):
        x = np.cumsum(rng.uniform(0.01, 0.5, n))
        f = rng.normal(size=n)
        for grid in (x, np.arange(n) * 0.25, np.linspace(0.5, 14.0, n)):
            np.testing.assert_array_equal(_uncertainty_kernels.gradient(f, grid), naive.gradient(f, grid))


def test_psi_radius_and_velocity_are_numpy_polyval_bit_for_bit():
    """Psi is evaluated by a kernel (numpy.polynomial's Python costs 20 us a call, three
    calls a sector in every live chain); the offline results must not move by a bit."""
    from fieldrig.measure.fit import Psi

    polynomial = np.polynomial.polynomial
    rng = np.random.default_rng(1)
    for _ in range(50):
        c = tuple(rng.normal(0, 3, 6).tolist())
        t_mid, t_scale = rng.uniform(1e5, 2e5), rng.uniform(1e3, 2e4)
        psi = Psi(c, t_mid, t_scale, t_mid - t_scale, t_mid + t_scale, 0.0, 10)
        t = rng.uniform(t_mid - t_scale, t_mid + t_scale, 300)
        x = (t - t_mid) / t_scale
        np.testing.assert_array_equal(psi.radius(t), polynomial.polyval(x, c))
        np.testing.assert_array_equal(psi.velocity(t), polynomial.polyval(x, psi.derivative_array)
                                      / t_scale * 1e6)
        assert psi.radius(t.reshape(10, 30)).shape == (10, 30)
        one = psi.radius(float(t[0]))
        assert isinstance(one, np.float64) and one == polynomial.polyval(x[0], c)
