"""From one camera's events to the front events of each angle sector (III.B-III.C).

Steps: drop hot pixels and the firelight flash, split the events into sectors
(polar lookup), place the adaptive ROI of Eq. 5-7 from two annular monitoring
windows, and keep the front events by the slope-iterative search of Eq. 8-11
(Algorithm 1). Parameters: :class:`~fieldrig.measure.config.MeasureConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fieldrig.measure import _extract_kernels
from fieldrig.measure._stats_kernels import first_at_or_after
from fieldrig.measure.config import MeasureConfig
from fieldrig.measure.polar import PolarMap


@dataclass(frozen=True)
class Roi:
    """Eq. 6 for one sector: the band below the line through (t1, d1) and (t2, d2)."""

    t1_us: float
    d1_px: float
    t2_us: float
    d2_px: float
    band_px: float
    """q': the band's width along d."""
    epsilon_px: float
    """The band's upper edge lies epsilon above the line."""

    @property
    def slope(self) -> float:
        return (self.d2_px - self.d1_px) / (self.t2_us - self.t1_us)

    def line(self, t_us: np.ndarray) -> np.ndarray:
        return self.d1_px + (np.asarray(t_us, float) - self.t1_us) * self.slope

    def gap(self, d_px: np.ndarray, t_us: np.ndarray) -> np.ndarray:
        """How far below the band's upper edge each (d, t) lies (pixels along d)."""
        return self.line(t_us) + self.epsilon_px - np.asarray(d_px, float)

    def contains(self, d_px: np.ndarray, t_us: np.ndarray) -> np.ndarray:
        g = self.gap(d_px, t_us)
        return ((g >= 0) & (g <= self.band_px) & (t_us >= self.t1_us) & (t_us <= self.t2_us)
                & (d_px >= self.d1_px) & (d_px <= self.d2_px))


@dataclass
class SectorFront:
    """One sector of one camera: its events, the ROI and the extracted front S'."""

    sector: int
    alpha_deg: float
    event_index: np.ndarray
    """Indices (into the camera's events) of every event of the sector in the analysed window."""
    pixel: np.ndarray
    """Each event's pixel, y width + x."""
    d_px: np.ndarray
    t_us: np.ndarray
    front: np.ndarray
    """Positions in ``event_index`` of the front events S'."""
    roi: Roi | None = None
    seeds: tuple[tuple[float, float], tuple[float, float]] | None = None
    """(t', d') and (t'', d''): the two densest events that set the first reference slope."""
    status: str = "ok"
    """"ok", or why the sector gave no front."""

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass
class CameraFronts:
    """The extraction of one camera."""

    camera: str
    polar: PolarMap
    flash_onset_us: int | None
    """First rate bin of the firelight flash (master timeline), when one was seen."""
    t_min_us: int
    t_max_us: int
    hot_pixels: int
    events: np.ndarray | None
    """The events that ``SectorFront.event_index`` points into: those given, or a copy
    sorted by time if they were not in time order (None for fronts from a census alone)."""
    sectors: list[SectorFront] = field(default_factory=list)


def flash_onset(rate: np.ndarray, t0: int, config: MeasureConfig) -> int | None:
    """Onset of the firelight flash in a frame-wide rate histogram (bins of
    ``config.flash_bin_us`` from ``t0``): the first bin above ``flash_factor`` times
    the median rate, provided the burst is the recording's largest.

    The flash lights the whole frame for a few hundred microseconds, far more events
    per bin than the front or the noise ever give.
    """
    if rate.size < 3:
        return None
    baseline = max(float(np.median(rate)), 1.0)
    above = np.flatnonzero(rate > config.flash_factor * baseline)
    if above.size == 0:
        return None
    first = int(above[0])
    if rate[first:].max() < 0.5 * rate.max():
        return None
    return t0 + first * config.flash_bin_us


def find_flash(t: np.ndarray, config: MeasureConfig, after_us: int | None = None) -> int | None:
    """:func:`flash_onset` of event times ``t``, searching from ``after_us`` on."""
    if t.size == 0:
        return None
    t0 = int(t.min()) if after_us is None else max(int(t.min()), int(after_us))
    n_bins = int((int(t.max()) - t0) // config.flash_bin_us + 1)
    return flash_onset(_extract_kernels.rate_histogram(t, t0, config.flash_bin_us, n_bins), t0, config)


def extract_camera(events: np.ndarray, polar: PolarMap, config: MeasureConfig,
                   detonation_hint_us: int | None = None) -> CameraFronts:
    """Front events of every sector of one camera (events on the master timeline;
    sorted by time first if they are not in time order)."""
    x, y, t = events["x"], events["y"], events["t"]
    cam = polar.camera
    t_first = int(t[0]) if t.size else 0
    t_max = int(t[-1]) + 1 if t.size else 0
    search_from = t_first if detonation_hint_us is None else max(t_first,
                                                                 int(detonation_hint_us) - 5_000)
    n_bins = max((t_max - search_from) // config.flash_bin_us + 1, 0)
    rate = _extract_kernels.sorted_rate_histogram(t, search_from, config.flash_bin_us, n_bins)
    flash = flash_onset(rate, search_from, config)
    start = flash if flash is not None else detonation_hint_us
    t_min = t_first if start is None else max(t_first, int(start) + config.flash_skip_us)
    first = first_at_or_after(t, t_min)  # skip the pre-trigger window and the flash
    # Hot pixels are counted over the whole recording: pre-trigger noise and the
    # flash add a few events per pixel, a hot pixel hundreds.
    state = np.empty(polar.sector.size, census_state_dtype(config.sector_count))
    hot, first_events, first_pixels, first_t, first_sectors, ordered = _extract_kernels.pixel_census(
        x, y, t, polar.sector, state, first, config.first_events_per_pixel,
        config.hot_pixel_events)
    if not ordered:  # the searches above assumed time order: sort, then all again
        return extract_camera(events[np.argsort(t, kind="stable")], polar, config,
                              detonation_hint_us)
    if config.first_events_per_pixel > 0:
        return extract_first_events(first_events, first_pixels, first_t, first_sectors, hot, polar,
                                    config, flash_onset_us=flash, t_min_us=t_min, t_max_us=t_max,
                                    events=events)
    sector_lut = np.where(hot, -1, polar.sector).astype(np.int16)
    offsets, index = _extract_kernels.sector_split(x[first:], y[first:], t[first:], sector_lut,
                                                   t_min, t_max, config.sector_count, 0)
    index += first
    d_all, t_all = polar.distance_px[y[index], x[index]], t[index]
    pixel_all = y[index].astype(np.int32) * cam.width + x[index]
    result = CameraFronts(camera=cam.name, polar=polar, flash_onset_us=flash, t_min_us=t_min,
                          t_max_us=t_max, hot_pixels=int(np.count_nonzero(hot)), events=events)
    return _search_sectors(result, offsets, index, pixel_all, d_all, t_all, config)


def extract_first_events(index: np.ndarray, pixel: np.ndarray, t: np.ndarray, sector: np.ndarray,
                         hot: np.ndarray, polar: PolarMap, config: MeasureConfig, *,
                         flash_onset_us: int | None, t_min_us: int, t_max_us: int,
                         events: np.ndarray | None = None,
                         outer_radius_m: float | None = None) -> CameraFronts:
    """The fronts of every sector from each pixel's first events after the flash (as
    :func:`_extract_kernels.pixel_census` gives them, in time order: ``index`` into
    ``events``, ``pixel`` = y width + x, ``t``, ``sector``); ``hot`` pixels are dropped.

    :func:`extract_camera` runs it on a whole recording; the live extractor on the first
    events it has gathered so far, with ``outer_radius_m`` (below
    ``config.window_radius_m[1]``) where the front has already passed: the ROI then
    ends there. ``events`` is what ``index`` points into (None: the census alone).
    """
    offsets, grouped, pixel_all, d_all, t_all = _extract_kernels.group_by_sector(
        index, pixel, t, sector, hot, *polar.centre_px, config.sector_count)
    result = CameraFronts(camera=polar.camera.name, polar=polar, flash_onset_us=flash_onset_us,
                          t_min_us=t_min_us, t_max_us=t_max_us, hot_pixels=int(np.count_nonzero(hot)),
                          events=events)
    return _search_sectors(result, offsets, grouped, pixel_all, d_all, t_all, config,
                           outer_radius_m)


def _search_sectors(result: CameraFronts, offsets: np.ndarray, index: np.ndarray,
                    pixel_all: np.ndarray, d_all: np.ndarray, t_all: np.ndarray,
                    config: MeasureConfig, outer_radius_m: float | None = None) -> CameraFronts:
    """The ROI and front S' of every sector (Eq. 5-11) from its events, grouped by sector."""
    polar = result.polar
    todo, d_start, d_end, reasons = sector_windows(polar, offsets, config, outer_radius_m)
    w = config.window_width_px
    status, rois, seeds, front = _extract_kernels.extract_fronts(
        d_all, t_all, offsets, todo, d_start, d_end, w, config.t_bin_us, config.window_time_us,
        config.roi_band_px[0], config.roi_band_px[1], config.roi_growth, config.roi_tolerance_px,
        config.d_bin_px, config.density_radius_px, config.density_radius_bins,
        config.seed_separation, config.slope_tolerance, config.rebase_px, config.min_front_events)
    for s, alpha in enumerate(polar.sector_centres_deg):
        part = slice(offsets[s], offsets[s + 1])
        sector = SectorFront(sector=s, alpha_deg=alpha, event_index=index[part],
                             pixel=pixel_all[part], d_px=d_all[part], t_us=t_all[part],
                             front=np.empty(0, np.int64))
        if status[s] < 0:
            sector.status = reasons[s]
        elif status[s] == 1:
            sector.status = "no front in the monitoring windows"
        else:
            sector.roi = Roi(*(float(v) for v in rois[s]))
            if status[s] == 2:
                sector.status = "too few front events"
            else:
                sector.front = np.flatnonzero(front[part])
                ta, da, tb, db = (float(v) for v in seeds[s])
                sector.seeds = ((ta, da), (tb, db))
        result.sectors.append(sector)
    return result


def census_state_dtype(n_sectors: int) -> type[np.unsignedinteger]:
    """The narrowest word that holds :func:`_extract_kernels.pixel_census`'s per-pixel state
    (sector + 1 above the count bits) for ``n_sectors`` sectors."""
    return np.uint16 if (n_sectors + 1) << _extract_kernels.COUNT_BITS <= 0xFFFF else np.uint32


def sector_windows(polar: PolarMap, offsets: np.ndarray, config: MeasureConfig,
                   outer_radius_m: float | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """Which sectors to search, and where their monitoring windows start and end (d,
    pixels): from ``window_radius_m`` on the sector's centre line, the outer one
    clipped to its visible extent (and to ``outer_radius_m`` when given). Sector s has ``offsets[s + 1] - offsets[s]``
    events; the reasons say why a sector is not searched."""
    n = offsets.size - 1
    inner, outer = config.window_radius_m
    if outer_radius_m is not None:
        outer = min(outer, outer_radius_m)
    sectors = np.arange(n)
    # One kernel call for all the sectors' window ends (a live chain asks every 20 ms).
    start = polar.distances_at_radii(sectors, np.full(n, float(inner)))
    far = np.minimum(polar.distances_at_radii(sectors, np.full(n, float(outer))),
                     polar.visible_extents_px() - 2.0)
    few = np.diff(offsets) < config.min_front_events
    short = ~few & (far - start < 4 * config.window_width_px)
    todo = ~few & ~short
    d_start = np.where(few, 0.0, start)
    d_end = np.where(few, 0.0, far)
    reasons = ["too few events" if few[s] else "sector too short in view" if short[s] else ""
               for s in range(n)]
    return todo, d_start, d_end, reasons
