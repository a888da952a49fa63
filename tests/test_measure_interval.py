"""The statistical 95 % intervals (fieldrig.measure.interval) against known distributions.

The simulated-shot check (the intervals hold the truth on real chain output) is in
test_measure_acceptance.py; the full coverage study is `fieldrig coverage`.
"""

from __future__ import annotations

import numpy as np
import pytest

from fieldrig import physics
from fieldrig.measure.interval import intervals, local_velocity_stderr, sector_table

DISTANCES = (4.0, 6.0, 8.0)


def _table(rng, truth, sd, views=3, sectors=21, view_sd=0.0, fit=0.3):
    per_view = {}
    for k in range(views):
        shift = rng.normal(0.0, view_sd)
        per_view[f"v{k}"] = [{d: (truth[i] + shift + rng.normal(0.0, sd), fit, 0.0)
                              for i, d in enumerate(DISTANCES)} for _ in range(sectors)]
    return sector_table(per_view, DISTANCES)


def _weights(truth):
    return [1.0 / physics.charge_sensitivity(d, v) ** 2 for d, v in zip(DISTANCES, truth, strict=True)]


def test_median_interval_covers_at_its_level():
    """Sectors drawn around a known velocity: the interval holds it in ~95 % of trials,
    and its half-width is 1.96 x the median's true standard error (10 % either way)."""
    rng = np.random.default_rng(5)
    truth = [float(physics.empirical_velocity(d, 0.6)) for d in DISTANCES]
    held, half, estimates, views, combined = [], [], [], [], []
    for _ in range(150):
        found = intervals(_table(rng, truth, sd=0.9), _weights(truth), replicates=400, seed=1)
        v = found.velocity[4.0]
        held.append(v.low <= truth[0] <= v.high)
        half.append(0.5 * (v.high - v.low))
        estimates.append(v.estimate)
        views.append(v.stderr_views)
        combined.append(found.combined_charge.low <= 0.6 <= found.combined_charge.high)
    assert 0.88 <= np.mean(held) <= 0.995
    assert 0.88 <= np.mean(combined) <= 0.995
    true_stderr = np.std(estimates)
    assert np.median(half) == pytest.approx(1.96 * true_stderr, rel=0.15)
    # the views agree: their part is mostly nothing
    assert np.median(views) < 0.05


def test_views_that_disagree_widen_the_interval():
    rng = np.random.default_rng(6)
    truth = [float(physics.empirical_velocity(d, 0.6)) for d in DISTANCES]
    quiet = intervals(_table(rng, truth, sd=0.9), _weights(truth), replicates=400)
    split = intervals(_table(rng, truth, sd=0.9, view_sd=2.0), _weights(truth), replicates=400)
    assert quiet.velocity[6.0].stderr < 0.3
    assert split.velocity[6.0].stderr_views > 0.4
    assert split.velocity[6.0].stderr > 2 * quiet.velocity[6.0].stderr


def test_charge_intervals_follow_eq_19_20():
    rng = np.random.default_rng(7)
    truth = [float(physics.empirical_velocity(d, 0.6)) for d in DISTANCES]
    found = intervals(_table(rng, truth, sd=0.9), _weights(truth), replicates=400)
    for d in DISTANCES:
        v, w = found.velocity[d], found.charge[d]
        assert w.low == pytest.approx(float(physics.charge_from_velocity(d, v.low)), rel=1e-9)
        assert w.high == pytest.approx(float(physics.charge_from_velocity(d, v.high)), rel=1e-9)
    combined = found.combined_charge
    # the weighted mean of uncorrelated distances: tighter than the best single one
    assert combined.stderr < min(found.charge[d].stderr for d in DISTANCES)


def test_front_offset_adds_a_part_that_does_not_average_out():
    rng = np.random.default_rng(8)
    truth = [float(physics.empirical_velocity(d, 0.6)) for d in DISTANCES]
    per_view = {f"v{k}": [{d: (truth[i] + rng.normal(0, 0.9), 0.3, -0.4) for i, d in enumerate(DISTANCES)}
                          for _ in range(200)] for k in range(3)}
    found = intervals(sector_table(per_view, DISTANCES), _weights(truth), front_offset_px=0.5,
                      replicates=300)
    # 600 sectors: sampling ~0.05 m/s; the offset's 0.5 px x 0.4 m/s/px stays
    assert found.velocity[4.0].stderr == pytest.approx(0.2, rel=0.15)


def test_fewer_sectors_than_a_median_can_use_fall_back_on_the_fit_floor():
    truth = [400.0, 371.0, 361.0]
    per_view = {"a": [{4.0: (400.0, 2.0, None)}] * 3}  # identical: bootstrap variance 0
    found = intervals(sector_table(per_view, DISTANCES), [1.0, 0.0, 0.0])
    assert found.velocity[4.0].stderr == pytest.approx(np.sqrt(np.pi / 2 * 4.0 / 3), rel=1e-6)
    assert 6.0 not in found.velocity and 8.0 not in found.velocity
    assert truth


def test_local_fit_stderr_matches_repeated_draws():
    """The covariance-based standard error of dr/dt against the spread over draws."""
    rng = np.random.default_rng(9)
    t = np.sort(rng.uniform(10_000, 16_000, 1200))
    t_at = 13_000.0
    r_true = 6.0 + 370e-6 * (t - t_at) - 1.2e-9 * (t - t_at) ** 2
    slopes, errors = [], []
    for _ in range(200):
        r = r_true + rng.normal(0, 0.01, t.size)
        near = np.abs(r - 6.0) <= 1.0
        x = (t[near] - t_at) * 1e-6
        slopes.append(np.polynomial.polynomial.polyfit(x, r[near], 3)[1])
        errors.append(local_velocity_stderr(t, r, 6.0, 3, 1.0, t_at, 3.0))
    assert np.median(errors) == pytest.approx(np.std(slopes), rel=0.15)


def test_local_fit_stderr_kernel_matches_numpy():
    from . import naive

    rng = np.random.default_rng(10)
    t = np.sort(rng.uniform(10_000, 16_000, 3000))
    r = 6.0 + 370e-6 * (t - 13_000) + rng.normal(0, 0.01, t.size)
    r[::97] += 0.2  # outliers
    for degree in (1, 3, 5):
        got = local_velocity_stderr(t, r, 6.0, degree, 1.0, 13_000.0, 3.0)
        assert got == pytest.approx(naive.local_velocity_stderr(t, r, 6.0, degree, 1.0, 13_000.0, 3.0),
                                    rel=1e-9)
    assert local_velocity_stderr(t[:10], r[:10], 6.0, 3, 1.0, 13_000.0, 3.0) is None
    assert naive.local_velocity_stderr(t[:10], r[:10], 6.0, 3, 1.0, 13_000.0, 3.0) is None


def test_coverage_summary_and_plot(tmp_path):
    from fieldrig.measure.report import coverage_plot
    from fieldrig.sim.coverage import ShotCoverage, draw_scene, summarise

    assert draw_scene(3) == draw_scene(3) and draw_scene(3) != draw_scene(4)
    shots = [ShotCoverage(scene=draw_scene(k), rows=[
        {"quantity": "velocity 4 m", "truth": 400.0, "estimate": 400.1, "low": 399.8,
         "high": 400.4 if k else 400.05, "inside": bool(k)},
        {"quantity": "charge combined", "truth": 0.6, "estimate": None, "low": None, "high": None,
         "inside": None}]) for k in range(4)]
    summary = summarise(shots)
    assert summary["velocity 4 m"]["coverage"] == 0.75 and summary["velocity 4 m"]["cases"] == 4
    assert summary["charge combined"]["missing"] == 4 and summary["charge combined"]["coverage"] is None
    assert summary["pooled"] == {"cases": 4, "coverage": 0.75}
    data = {"summary": {k: v for k, v in summary.items() if k != "charge combined"},
            "shots": [{"scene": s.scene, "rows": s.rows} for s in shots]}
    assert coverage_plot(data, tmp_path / "c.png").stat().st_size > 5000


def test_the_bootstrap_median_kernel_matches_numpy_nanmedian():
    from fieldrig.measure import _interval_kernels

    rng = np.random.default_rng(11)
    values = rng.normal(400.0, 5.0, (50, 9, 4))
    values[rng.random(values.shape) < 0.3] = np.nan
    values[:, :, 3] = np.nan  # a distance no sector reaches
    values[7, :8, 1] = np.nan  # one value left
    got = _interval_kernels.median_over_sectors(values)
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        expected = np.nanmedian(values, axis=1)
    np.testing.assert_array_equal(got, expected)
