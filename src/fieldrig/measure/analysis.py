"""The measurement chain end to end: events per camera -> radius, velocity, charge.

:func:`analyze` takes the station and each camera's events on the master timeline
(from a shot file or from .raw recordings) and returns a :class:`Measurement`: the
JSON-ready :class:`~fieldrig.measure.result.AnalysisResult` plus the intermediate
arrays the report draws.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from fieldrig import __version__, physics
from fieldrig.clock import ClockPlacement
from fieldrig.errors import FieldrigError
from fieldrig.events import as_events
from fieldrig.measure import _kernels
from fieldrig.measure.config import MeasureConfig
from fieldrig.measure.extract import CameraFronts, SectorFront, extract_camera
from fieldrig.measure.fit import Psi, robust_polyfit, velocity_at
from fieldrig.measure.interval import (
    front_offset_sensitivity,
    intervals,
    local_velocity_stderr,
    sector_table,
)
from fieldrig.measure.polar import PolarMap
from fieldrig.measure.result import (
    AnalysisResult,
    AngleResult,
    CameraResult,
    ChargeAt,
    CombinedCharge,
    SectorVelocity,
    VelocityAt,
)
from fieldrig.measure.uncertainty import (
    bound_slope,
    bounds_of,
    sector_bounds_table,
    velocity_bound,
)
from fieldrig.station import Station

DEFAULT_DISTANCES_M = (4.0, 6.0, 8.0)
CURVE_SAMPLES = 60
"""Points of each sector's r(t) and v(t) curve in the result."""


class AnalysisError(FieldrigError):
    """The recording cannot be measured; the message names the camera and why."""


@dataclass
class SectorFit:
    """The fits of one sector: Psi on the nominal radii and on the Eq. 21 bounds."""

    front: SectorFront
    t_us: np.ndarray
    r_m: np.ndarray
    inlier: np.ndarray
    psi: Psi
    bounds_table: tuple[np.ndarray, np.ndarray, np.ndarray]
    """(r, r_low, r_high) along the sector (Eq. 21)."""


@dataclass
class Measurement:
    """The result plus what the report needs to draw it."""

    result: AnalysisResult
    station: Station
    config: MeasureConfig
    fronts: dict[str, CameraFronts] = field(default_factory=dict)
    fits: dict[str, list[SectorFit]] = field(default_factory=dict)
    events: dict[str, np.ndarray] = field(default_factory=dict)


def analyze(station: Station, events: Mapping[str, np.ndarray], *,
            detonation_hint_us: float | None = None,
            distances_m: Sequence[float] = DEFAULT_DISTANCES_M,
            config: MeasureConfig | None = None, motion_field: bool = True,
            clocks: Mapping[str, ClockPlacement] | None = None) -> Measurement:
    """Measure one shot: ``events`` maps camera names to CD events on the master timeline.

    ``detonation_hint_us`` (the fire pulse, say) bounds the search for the flash and
    stands in for it when there is none; velocities never depend on it. ``clocks``
    says how each camera's clock was placed (reported per camera): an ``unplaced``
    camera's events are on its own clock, so it is measured per view only and left out
    of the combination over views, the detonation time and the 3D field.
    """
    config = config or MeasureConfig()
    cameras = station.cameras
    unknown = sorted(set(events) - set(cameras))
    if unknown:
        raise AnalysisError(f"camera(s) {unknown} are not in station {station.name!r} "
                            f"(it has {sorted(cameras)})")
    if not events:
        raise AnalysisError("no camera events to analyse")
    timings: dict[str, float] = {}
    measurement = Measurement(result=None, station=station, config=config)  # type: ignore[arg-type]
    camera_results: dict[str, CameraResult] = {}
    hint = None if detonation_hint_us is None else int(detonation_hint_us)
    for name, camera_events in events.items():
        camera_events = as_events(np.asarray(camera_events))
        start = time.perf_counter()
        polar = PolarMap.cached(station, cameras[name], config)
        timings[f"polar[{name}]"] = time.perf_counter() - start
        start = time.perf_counter()
        fronts = extract_camera(camera_events, polar, config, hint)
        timings[f"extract[{name}]"] = time.perf_counter() - start
        camera_events = measurement.events[name] = fronts.events  # in time order
        start = time.perf_counter()
        fits, angles = _fit_camera(fronts, distances_m, config)
        timings[f"fit[{name}]"] = time.perf_counter() - start
        measurement.fronts[name] = fronts
        measurement.fits[name] = fits
        camera_results[name] = CameraResult(
            blast_image_px=polar.centre_px, zeta_m=polar.zeta_m,
            flash_onset_us=fronts.flash_onset_us, hot_pixels=fronts.hot_pixels,
            events=int(camera_events.size), angles=angles,
            clock=None if clocks is None else clocks.get(name))
    placed = {name for name in camera_results if clocks is None or
              (name in clocks and clocks[name].ok)}
    nominal = station.blast.charge_kg
    velocity_rows = [_combine(camera_results, d, nominal, placed) for d in distances_m]
    charges = [_charge_at(row) for row in velocity_rows]
    combined = _combine_charges(velocity_rows, charges)
    _attach_intervals(camera_results, velocity_rows, charges, combined, config.front_offset_px)
    flashes = [c.flash_onset_us for name, c in camera_results.items()
               if c.flash_onset_us is not None and name in placed]
    if flashes:
        detonation, source = float(np.median(flashes)), "flash"
    elif hint is not None:
        detonation, source = float(hint), "hint"
    else:
        detonation, source = None, "fit"
    detonation_fit = _detonation_from_fit({n: c for n, c in camera_results.items() if n in placed},
                                          combined.charge_kg)
    if detonation is None:
        detonation = detonation_fit
    result = AnalysisResult(
        station=station.name, detonation_us=detonation, detonation_source=source,
        detonation_fit_us=detonation_fit, velocity_at=velocity_rows, charge_equivalent=charges,
        charge_combined=combined, nominal_charge_kg=nominal, cameras=camera_results,
        parameters={"fieldrig": __version__, **config.model_dump(mode="json")}, timings_s=timings)
    measurement.result = result
    if motion_field:
        from fieldrig.measure.field3d import reconstruct

        start = time.perf_counter()
        # Only views on the master timeline meet at common times.
        common = Measurement(result=result, station=station, config=config,
                             fronts={n: f for n, f in measurement.fronts.items() if n in placed},
                             fits={n: f for n, f in measurement.fits.items() if n in placed})
        result.motion_field = reconstruct(common) if common.fits else None
        result.timings_s["motion_field"] = time.perf_counter() - start
    return measurement


def _fit_camera(fronts: CameraFronts, distances_m: Sequence[float], config: MeasureConfig
                ) -> tuple[list[SectorFit], list[AngleResult]]:
    polar = fronts.polar
    fits: list[SectorFit] = []
    angles: list[AngleResult] = []
    for sector in fronts.sectors:
        angle = AngleResult(alpha_deg=sector.alpha_deg, status=sector.status,
                            front_events=int(sector.front.size))
        angles.append(angle)
        if not sector.ok:
            continue
        t, r = _kernels.front_points(sector.pixel, sector.front, sector.t_us,
                                     polar.camera.width, *polar.limb_parameters)
        quantile = {"quantile": config.front_quantile,
                    "quantile_iterations": config.quantile_iterations}
        # The global Psi draws the curves; a thousand or two events pin a quintic.
        psi, inlier = robust_polyfit(t, r, config.psi_degree, config.outlier_sigma,
                                     max_points=config.psi_max_points, **quantile)
        table = sector_bounds_table(polar, sector.sector, config, float(sector.d_px.max()) + 2)
        fits.append(SectorFit(sector, t, r, inlier, psi, table))
        grid = np.linspace(psi.t_lo_us, psi.t_hi_us, CURVE_SAMPLES)
        radius = psi.radius(grid)
        r_low, r_high = bounds_of(radius, table)
        angle.inliers = psi.inliers
        angle.residual_rms_m = psi.residual_rms_m
        angle.psi_coefficients = list(psi.coefficients)
        angle.psi_t_mid_us, angle.psi_t_scale_us = psi.t_mid_us, psi.t_scale_us
        angle.t_us = grid.tolist()
        angle.r_m = radius.tolist()
        angle.r_low_m = r_low.tolist()
        angle.r_high_m = r_high.tolist()
        angle.v_mps = psi.velocity(grid).tolist()
        slope_low, slope_high = bound_slope(table[1], table[0]), bound_slope(table[2], table[0])
        for distance in distances_m:
            nominal = velocity_at(psi, t, r, distance, config.local_degree,
                                  config.local_half_width_m, config.outlier_sigma, **quantile)
            if nominal is None:
                continue

            v, t_at = nominal
            angle.velocity_at.append(SectorVelocity(
                distance_m=distance, velocity_mps=v, t_us=t_at,
                fit_stderr_mps=local_velocity_stderr(t, r, distance, config.local_degree,
                                                     config.local_half_width_m, t_at,
                                                     config.outlier_sigma),
                low_mps=velocity_bound(table[1], slope_low, table[0], distance, psi, v, t_at),
                high_mps=velocity_bound(table[2], slope_high, table[0], distance, psi, v, t_at)))
        if angle.velocity_at:
            gains = front_offset_sensitivity(polar, sector.sector,
                                             [sv.distance_m for sv in angle.velocity_at],
                                             [sv.velocity_mps for sv in angle.velocity_at])
            for sv, gain in zip(angle.velocity_at, gains, strict=True):
                sv.offset_mps_per_px = float(gain) if np.isfinite(gain) else None
    return fits, angles


def _combine(cameras: Mapping[str, CameraResult], distance: float,
             nominal_kg: float | None, placed: set[str]) -> VelocityAt:
    """Median over the sectors of the placed views; every view's own median per camera."""
    values, lows, highs = [], [], []
    per_camera: dict[str, float] = {}
    for name, camera in cameras.items():
        mine = [sv for a in camera.angles for sv in a.velocity_at if sv.distance_m == distance]
        if mine:
            per_camera[name] = float(np.median([sv.velocity_mps for sv in mine]))
        if name not in placed:
            continue
        values += [sv.velocity_mps for sv in mine]
        lows += [sv.low_mps for sv in mine if sv.low_mps is not None]
        highs += [sv.high_mps for sv in mine if sv.high_mps is not None]
    empirical = None if nominal_kg is None else float(physics.empirical_velocity(distance, nominal_kg))
    if not values:
        return VelocityAt(distance_m=distance, velocity_mps=None, per_camera=per_camera,
                          empirical_mps=empirical)
    v = np.asarray(values)
    return VelocityAt(
        distance_m=distance, velocity_mps=float(np.median(v)), mean_mps=float(v.mean()),
        std_mps=float(v.std(ddof=1)) if v.size > 1 else 0.0, count=int(v.size),
        low_mps=float(np.median(lows)) if lows else None,
        high_mps=float(np.median(highs)) if highs else None,
        per_camera=per_camera, combined_cameras=sorted(n for n in placed if n in per_camera),
        empirical_mps=empirical)


def _charge(distance: float, velocity: float | None) -> float | None:
    if velocity is None or velocity <= physics.SOUND_SPEED_MPS:
        return None
    return float(physics.charge_from_velocity(distance, velocity))


def _charge_at(row: VelocityAt) -> ChargeAt:
    return ChargeAt(distance_m=row.distance_m, charge_kg=_charge(row.distance_m, row.velocity_mps),
                    low_kg=_charge(row.distance_m, row.low_mps),
                    high_kg=_charge(row.distance_m, row.high_mps))


def _combine_charges(rows: Sequence[VelocityAt], charges: Sequence[ChargeAt]) -> CombinedCharge:
    """Inverse-variance mean of the per-distance charges.

    Each distance's variance is that of its median velocity (1.2533 std / sqrt(n))
    times (dW/dv)^2: far distances, where velocity error costs most charge, weigh less.
    """
    all_weights = _charge_weights(rows, charges)
    used = [k for k, weight in enumerate(all_weights) if weight > 0]
    if not used:
        return CombinedCharge(charge_kg=None, method="no distance was measured")
    values = [charges[k].charge_kg for k in used]
    lows = [charges[k].low_kg for k in used]
    highs = [charges[k].high_kg for k in used]
    w = np.asarray([all_weights[k] for k in used]) / np.sum(all_weights)

    def mean(xs: list[float | None]) -> float | None:
        return None if any(x is None for x in xs) else float(np.dot(w, xs))

    return CombinedCharge(charge_kg=float(np.dot(w, values)), low_kg=mean(lows), high_kg=mean(highs),
                          method="inverse-variance mean over distances (variance of the median "
                                 "velocity times (dW/dv)^2)")


def _charge_weights(rows: Sequence[VelocityAt], charges: Sequence[ChargeAt]) -> list[float]:
    """Each distance's inverse variance for the combined charge (0: not used)."""
    weights = []
    for row, charge in zip(rows, charges, strict=True):
        if charge.charge_kg is None or row.velocity_mps is None:
            weights.append(0.0)
            continue
        sensitivity = physics.charge_sensitivity(row.distance_m, row.velocity_mps)
        spread = 1.2533 * (row.std_mps or 0.0) / np.sqrt(max(row.count, 1))
        sigma = abs(sensitivity) * max(spread, 1e-3)
        weights.append(1.0 / sigma**2)
    return weights


def _attach_intervals(cameras: Mapping[str, CameraResult], rows: Sequence[VelocityAt],
                      charges: Sequence[ChargeAt], combined: CombinedCharge,
                      front_offset_px: float) -> None:
    """The statistical 95 % intervals (fieldrig.measure.interval) onto the rows.

    The views are those each distance's median combined (``combined_cameras``), so a view
    left out of the combination is left out of its interval too."""
    combined_views = {row.distance_m: set(row.combined_cameras) for row in rows}
    per_view = {name: [{sv.distance_m: (sv.velocity_mps, sv.fit_stderr_mps, sv.offset_mps_per_px)
                        for sv in angle.velocity_at if name in combined_views[sv.distance_m]}
                       for angle in cameras[name].angles]
                for name in sorted(set().union(*combined_views.values()))}
    found = intervals(sector_table(per_view, [row.distance_m for row in rows]),
                      _charge_weights(rows, charges), front_offset_px)
    for row, charge in zip(rows, charges, strict=True):
        v = found.velocity.get(row.distance_m)
        if v is not None:
            row.stderr_mps, row.stderr_views_mps = v.stderr, v.stderr_views
            row.ci95_low_mps, row.ci95_high_mps = v.low, v.high
        w = found.charge.get(row.distance_m)
        if w is not None:
            charge.ci95_low_kg, charge.ci95_high_kg = w.low, w.high
    if found.combined_charge is not None:
        c = found.combined_charge
        combined.stderr_kg, combined.ci95_low_kg, combined.ci95_high_kg = c.stderr, c.low, c.high


def _detonation_from_fit(cameras: Mapping[str, CameraResult], charge_kg: float | None) -> float | None:
    """Median over sectors of t(R) minus the Eq. 19-20 arrival time at R for the charge."""
    if charge_kg is None:
        return None
    offsets = [sv.t_us - 1e6 * float(physics.arrival_time(sv.distance_m, charge_kg))
               for camera in cameras.values() for a in camera.angles for sv in a.velocity_at]
    return float(np.median(offsets)) if offsets else None
