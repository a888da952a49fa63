"""Statistical 95 % intervals of the velocity at each distance and of the charge.

Eq. 21's bounds (:mod:`fieldrig.measure.uncertainty`) say how far a radius could move
if every calibration and extraction error sat at its worst; they are true and wide.
These intervals say how well this shot's data pin each estimate:

- **sectors**: the velocity at a distance is the median over every sector and view
  that reaches it. Its sampling error comes from a bootstrap stratified by view:
  each replicate redraws every view's sectors with replacement (the same sectors at
  every distance, so the distances keep their correlation and the combined charge
  gets its own interval from the same replicates).
- **fit**: each sector's local fit has a covariance (:func:`local_velocity_stderr`);
  the median cannot be known better than those allow, (pi/2) mean(var) / n, which
  is a floor under the bootstrap variance (it matters when few sectors reach a
  distance).
- **front offset**: the front is a band a few pixels wide and the extraction puts
  it somewhere in that band (the first events' upper envelope). An offset of the
  front's image distance by eps px does not change the radius' rate through a
  linear r(d), but r(d) (Eq. 12-14) curves: the velocity moves by v r''/r' eps,
  0.06-0.13 % per pixel at 4-8 m on the default station
  (:func:`front_offset_sensitivity`). The same offset holds for every sector, so
  this part does not shrink with their number; ``MeasureConfig.front_offset_px``
  is its standard deviation.
- **views**: views may disagree by more than their sectors' scatter explains (a
  view's calibration shifts all its radii). The variance of the per-view estimates
  beyond their own bootstrap variance (DerSimonian-Laird's tau^2, never negative) is
  added, divided by the number of views.

The interval is the estimate +- 1.96 standard errors; the charge at a distance is
the velocity interval's ends carried through Eq. 19-20 (monotonic), the combined
charge the weighted mean of the replicates' per-distance charges (the weights the
analysis uses). Coverage on simulated shots: ``scripts/interval_coverage.py`` and
docs/measurement.md.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fieldrig import physics
from fieldrig.measure import _interval_kernels

Z95 = 1.959964
"""Two-sided 95 % point of the normal distribution."""
BOOTSTRAP_REPLICATES = 1000
BOOTSTRAP_SEED = 20250101
"""Fixed, so the same shot always gets the same interval."""
MEDIAN_EFFICIENCY = np.pi / 2
"""Var(median) / Var(mean) for normal data: the fit floor's factor."""


@dataclass(frozen=True)
class SectorTable:
    """Every sector's velocity (and its fit's standard error) at each distance, by view.

    ``values[view]`` and ``fit_stderr[view]`` are (sectors, distances) arrays, NaN
    where the sector does not reach the distance.
    """

    distances_m: tuple[float, ...]
    values: dict[str, np.ndarray]
    fit_stderr: dict[str, np.ndarray]
    offset_gain: dict[str, np.ndarray]
    """Velocity change (m/s) per pixel of outward front offset."""


@dataclass(frozen=True)
class Interval:
    estimate: float
    stderr: float
    low: float
    high: float
    stderr_views: float = 0.0
    """The between-view part of ``stderr`` (0 when the views agree within their noise)."""


@dataclass(frozen=True)
class Intervals:
    velocity: dict[float, Interval]
    """Per distance, m/s."""
    charge: dict[float, Interval]
    """Per distance, kg (low/high carried from the velocity interval)."""
    combined_charge: Interval | None
    """kg; None when no distance gives a charge."""


def local_velocity_stderr(t_us: np.ndarray, r_m: np.ndarray, radius_m: float, degree: int,
                          half_width_m: float, t_at_us: float, outlier_sigma: float,
                          rounds: int = 3) -> float | None:
    """Standard error (m/s) of the local fit's dr/dt at ``t_at_us``.

    Least squares of degree ``degree`` on the events within ``half_width_m`` of
    ``radius_m`` (the local fit's points), outliers beyond ``outlier_sigma`` robust
    sigmas dropped, covariance sigma^2 (X^T X)^-1 with sigma from the MAD of the
    kept residuals. None when too few points.
    """
    value = _interval_kernels.local_velocity_stderr(
        np.asarray(t_us, float), np.asarray(r_m, float), float(radius_m), float(half_width_m),
        int(degree), float(t_at_us), float(outlier_sigma), int(rounds))
    return None if np.isnan(value) else float(value)


def front_offset_sensitivity(polar, sector: int, radii_m: np.ndarray, velocities_mps: np.ndarray,
                             step_px: float = 2.0) -> np.ndarray:
    """dv/d(eps) (m/s per px) at each radius: the velocity change if the front's image
    distance were eps px larger at every time, v r''(d) / r'(d) on the sector's centre
    line where it shows the radius (``polar`` a :class:`~fieldrig.measure.polar.PolarMap`);
    NaN where that is not defined."""
    radii = np.atleast_1d(np.asarray(radii_m, float))
    d = np.asarray(polar.distance_at_radius(sector, radii), float)
    offsets = step_px * np.array([-1.0, 0.0, 1.0])
    r_minus, r_mid, r_plus = np.asarray(polar.radius_along(sector, d[None, :] + offsets[:, None]), float)
    slope = (r_plus - r_minus) / (2 * step_px)
    curvature = (r_plus - 2 * r_mid + r_minus) / step_px**2
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = np.asarray(velocities_mps, float) * curvature / slope
    return np.where((d > 2 * step_px) & (slope > 0) & np.isfinite(gain), gain, np.nan)


def _charges(distances: np.ndarray, velocities: np.ndarray) -> np.ndarray:
    """Eq. 19-20 charge for velocities (..., distances); NaN at or below c0."""
    out = np.full(velocities.shape, np.nan)
    ok = np.isfinite(velocities) & (velocities > physics.SOUND_SPEED_MPS * (1 + 1e-9))
    d = np.broadcast_to(distances, velocities.shape)
    out[ok] = physics.charge_from_velocity(d[ok], velocities[ok])
    return out


def _combined(charges: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted mean over the last axis (the distances with a weight); NaN if any is NaN."""
    used = weights > 0
    if not np.any(used):
        return np.full(charges.shape[:-1], np.nan)
    w = weights[used] / weights[used].sum()
    return charges[..., used] @ w


def _nanmedian_over_sectors(values: np.ndarray) -> np.ndarray:
    """(..., sectors, distances) -> (..., distances): the median of the finite values."""
    sectors, distances = values.shape[-2:]
    flat = np.ascontiguousarray(values, float).reshape(-1, sectors, distances)
    return _interval_kernels.median_over_sectors(flat).reshape((*values.shape[:-2], distances))


def _variance(values: np.ndarray, axis: int = 0) -> np.ndarray:
    """Sample variance over ``axis`` of the finite values (NaN with fewer than two)."""
    finite = np.isfinite(values)
    n = finite.sum(axis=axis)
    filled = np.where(finite, values, 0.0)
    mean = filled.sum(axis=axis) / np.maximum(n, 1)
    deviation = np.where(finite, values - np.expand_dims(mean, axis), 0.0)
    return np.where(n >= 2, (deviation**2).sum(axis=axis) / np.maximum(n - 1, 1), np.nan)


def intervals(table: SectorTable, charge_weights: Sequence[float], front_offset_px: float = 0.0,
              replicates: int = BOOTSTRAP_REPLICATES, seed: int = BOOTSTRAP_SEED) -> Intervals:
    """95 % intervals of the median velocity per distance, the charge per distance and
    the combined charge (``charge_weights`` per distance, 0 where unused), with
    ``front_offset_px`` the standard deviation of the common front offset."""
    distances = np.asarray(table.distances_m, float)
    weights = np.asarray(charge_weights, float)
    views = [v for v in table.values if table.values[v].size]
    pooled = np.concatenate([table.values[v] for v in views]) if views else np.empty((0, distances.size))
    fit_var = (np.concatenate([table.fit_stderr[v] for v in views]) ** 2
               if views else np.empty((0, distances.size)))
    rng = np.random.default_rng(seed)
    draws = {v: rng.integers(0, table.values[v].shape[0], (replicates, table.values[v].shape[0]))
             for v in views}
    # replicates x sectors x distances, per view and pooled
    per_view_boot = {v: table.values[v][draws[v]] for v in views}
    pooled_boot = (np.concatenate([per_view_boot[v] for v in views], axis=1) if views
                   else np.empty((replicates, 0, distances.size)))

    def statistics(values: np.ndarray) -> np.ndarray:
        """(..., sectors, distances) -> (..., distances + 1): velocities, combined charge."""
        v = _nanmedian_over_sectors(values)
        return np.concatenate([v, _combined(_charges(distances, v), weights)[..., None]], axis=-1)

    estimate = statistics(pooled)
    boot_var = _variance(statistics(pooled_boot))
    # fit floor for the velocities; carried to the combined charge by its sensitivities
    counts = np.isfinite(pooled).sum(axis=0)
    mean_fit_var = np.array([np.nanmean(fit_var[:, k]) if counts[k] and np.isfinite(fit_var[:, k]).any()
                             else 0.0 for k in range(distances.size)])
    floor_v = MEDIAN_EFFICIENCY * mean_fit_var / np.maximum(counts, 1)
    sens = np.array([physics.charge_sensitivity(d, v) if np.isfinite(v) and v > physics.SOUND_SPEED_MPS
                     else 0.0 for d, v in zip(distances, estimate[:-1], strict=True)])
    w = np.where(weights > 0, weights, 0.0)
    w = w / w.sum() if w.sum() > 0 else w
    floor_w = float(np.sum((w * sens) ** 2 * floor_v))
    floor = np.concatenate([floor_v, [floor_w]])
    sampling_var = np.fmax(boot_var, floor)
    # the common front offset: median gain per distance, carried to the combined charge
    gains = (np.concatenate([table.offset_gain[v] for v in views]) if views
             else np.empty((0, distances.size)))
    gain = np.array([np.nanmedian(gains[:, k]) if np.isfinite(gains[:, k]).any() else 0.0
                     for k in range(distances.size)])
    offset_sd = front_offset_px * np.concatenate([np.abs(gain), [abs(float(np.sum(w * sens * gain)))]])
    # between views: excess of the per-view estimates' scatter over their own noise
    view_var = np.zeros_like(estimate)
    if len(views) >= 2:
        own = np.array([statistics(table.values[v]) for v in views])
        own_var = np.array([_variance(statistics(per_view_boot[v])) for v in views])
        for k in range(estimate.size):
            ok = np.isfinite(own[:, k]) & np.isfinite(own_var[:, k])
            if ok.sum() >= 2:
                excess = np.var(own[ok, k], ddof=1) - np.mean(own_var[ok, k])
                view_var[k] = max(excess, 0.0) / ok.sum()
    stderr = np.sqrt(sampling_var + view_var + offset_sd**2)

    velocity: dict[float, Interval] = {}
    charge: dict[float, Interval] = {}
    for k, d in enumerate(distances):
        if not np.isfinite(estimate[k]) or not np.isfinite(stderr[k]):
            continue
        v, s = float(estimate[k]), float(stderr[k])
        velocity[float(d)] = Interval(v, s, v - Z95 * s, v + Z95 * s, float(np.sqrt(view_var[k])))
        w_mid, w_lo, w_hi = _charges(np.full(3, d), np.array([v, v - Z95 * s, v + Z95 * s]))
        if np.isfinite(w_mid):
            charge[float(d)] = Interval(float(w_mid), float(abs(sens[k]) * s),
                                        float(w_lo) if np.isfinite(w_lo) else 0.0, float(w_hi),
                                        float(abs(sens[k]) * np.sqrt(view_var[k])))
    combined = None
    if np.isfinite(estimate[-1]) and np.isfinite(stderr[-1]):
        c, s = float(estimate[-1]), float(stderr[-1])
        combined = Interval(c, s, c - Z95 * s, c + Z95 * s, float(np.sqrt(view_var[-1])))
    return Intervals(velocity=velocity, charge=charge, combined_charge=combined)


SectorValues = tuple[float, float | None, float | None]
"""(velocity, fit stderr, offset gain) of one sector at one distance."""


def sector_table(per_view: Mapping[str, Sequence[Mapping[float, SectorValues]]],
                 distances_m: Sequence[float]) -> SectorTable:
    """Build a :class:`SectorTable` from, per view, each sector's ``{distance:
    (velocity, fit stderr, offset gain)}`` (None where not known)."""
    distances = tuple(float(d) for d in distances_m)
    columns: tuple[dict[str, np.ndarray], ...] = ({}, {}, {})
    for view, sectors in per_view.items():
        arrays = np.full((3, len(sectors), len(distances)), np.nan)
        for i, sector in enumerate(sectors):
            for k, d in enumerate(distances):
                for j, value in enumerate(sector.get(d, ())):
                    arrays[j, i, k] = np.nan if value is None else value
        keep = np.isfinite(arrays[0]).any(axis=1)
        for column, array in zip(columns, arrays, strict=True):
            column[view] = array[keep]
    return SectorTable(distances, *columns)
