"""From one camera's events to the front events of each angle sector (III.B-III.C).

Steps: drop hot pixels and the firelight flash, split the events into sectors
(polar lookup), place the adaptive ROI of Eq. 5-7 from two annular monitoring
windows, and keep the front events by the slope-iterative search of Eq. 8-11
(Algorithm 1). Parameters: :class:`~fieldrig.measure.config.MeasureConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fieldrig.measure import _kernels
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
    return flash_onset(_kernels.rate_histogram(t, t0, config.flash_bin_us, n_bins), t0, config)


def extract_camera(events: np.ndarray, polar: PolarMap, config: MeasureConfig,
                   detonation_hint_us: int | None = None) -> CameraFronts:
    """Front events of every sector of one camera (events on the master timeline, in
    time order)."""
    x, y, t = events["x"], events["y"], events["t"]
    cam = polar.camera
    t_first = int(t[0]) if t.size else 0
    t_max = int(t[-1]) + 1 if t.size else 0
    search_from = t_first if detonation_hint_us is None else max(t_first,
                                                                 int(detonation_hint_us) - 5_000)
    n_bins = max((t_max - search_from) // config.flash_bin_us + 1, 0)
    rate = _kernels.sorted_rate_histogram(t, search_from, config.flash_bin_us, n_bins)
    flash = flash_onset(rate, search_from, config)
    start = flash if flash is not None else detonation_hint_us
    t_min = t_first if start is None else max(t_first, int(start) + config.flash_skip_us)
    first = _kernels.first_at_or_after(t, t_min)  # skip the pre-trigger window and the flash
    # Hot pixels are counted over the whole recording: pre-trigger noise and the
    # flash add a few events per pixel, a hot pixel hundreds.
    counts, first_events = _kernels.pixel_census(x, y, cam.width, cam.height, first,
                                                 config.first_events_per_pixel)
    hot = counts > config.hot_pixel_events
    sector_lut = np.where(hot, -1, polar.sector).astype(np.int16)
    if config.first_events_per_pixel > 0:
        offsets, index, d_all, t_all = _kernels.group_by_sector(
            first_events, x, y, t, sector_lut, polar.distance_px, config.sector_count)
    else:
        offsets, index = _kernels.sector_split(x[first:], y[first:], t[first:], sector_lut,
                                               t_min, t_max, config.sector_count, 0)
        index += first
        d_all, t_all = polar.distance_px[y[index], x[index]], t[index]
    result = CameraFronts(camera=cam.name, polar=polar, flash_onset_us=flash, t_min_us=t_min,
                          t_max_us=t_max, hot_pixels=int(hot.sum()))
    for s, alpha in enumerate(polar.sector_centres_deg):
        part = slice(offsets[s], offsets[s + 1])
        result.sectors.append(extract_sector(s, alpha, index[part], d_all[part], t_all[part],
                                             polar, config))
    return result


def _window_point(d: np.ndarray, t: np.ndarray, d_lo: float, d_hi: float,
                  config: MeasureConfig) -> tuple[float, float] | None:
    """Reference point of one annular monitoring window: the median (t, d) of its
    events in the densest ``window_time_us`` span (the front passing through)."""
    inside = (d >= d_lo) & (d <= d_hi)
    if inside.sum() < 5:
        return None
    tw = t[inside]
    dw = d[inside]
    bin_us = config.t_bin_us
    t0 = int(tw.min())
    n_bins = int((int(tw.max()) - t0) // bin_us + 1)
    hist = _kernels.rate_histogram(tw, t0, bin_us, n_bins)
    span = max(1, config.window_time_us // bin_us)
    moving = np.convolve(hist, np.ones(span, np.int64), mode="full")[: n_bins + span - 1]
    end = int(np.argmax(moving))  # the span covers bins end - span + 1 .. end
    lo = t0 + (end - span + 1) * bin_us
    hi = t0 + (end + 1) * bin_us
    chosen = (tw >= lo) & (tw < hi)
    if chosen.sum() < 5:
        return None
    return float(np.median(tw[chosen])), float(np.median(dw[chosen]))


def _band_width(gap: np.ndarray, config: MeasureConfig) -> float:
    """q' by expansion (Eq. 6): widen the band until it stops gaining events."""
    lo, hi = config.roi_band_px
    gaps = np.sort(gap[gap >= 0])
    steps = np.arange(lo, hi + 1e-9, 2.0)
    inside = np.searchsorted(gaps, steps, side="right")
    for k in range(1, steps.size):
        if inside[k] - inside[k - 1] < config.roi_growth * max(inside[k - 1], 1):
            return float(steps[k - 1])
    return float(steps[-1])


def extract_sector(sector: int, alpha: float, idx: np.ndarray, d: np.ndarray, t: np.ndarray,
                   polar: PolarMap, config: MeasureConfig) -> SectorFront:
    """ROI and slope-iterative extraction for one sector's (d, t) events (time order)."""
    out = SectorFront(sector=sector, alpha_deg=alpha, event_index=idx, d_px=d, t_us=t,
                      front=np.empty(0, np.int64))
    if idx.size < config.min_front_events:
        out.status = "too few events"
        return out
    extent = polar.visible_extent_px(sector) - 2.0
    d_start, d_far = polar.distance_at_radius(sector, np.asarray(config.window_radius_m))
    d_end = min(float(d_far), extent)
    w = config.window_width_px
    if d_end - float(d_start) < 4 * w:
        out.status = "sector too short in view"
        return out
    p1 = _window_point(d, t, float(d_start), float(d_start) + w, config)
    p2 = _window_point(d, t, d_end - w, d_end, config)
    mid = 0.5 * (float(d_start) + d_end)
    pm = _window_point(d, t, mid - w / 2, mid + w / 2, config)
    if p1 is None or p2 is None or pm is None or not (p2[0] > pm[0] > p1[0]):
        out.status = "no front in the monitoring windows"
        return out
    (t1, d1), (t2, d2) = p1, p2
    line_mid = d1 + (pm[0] - t1) * (d2 - d1) / (t2 - t1)
    # epsilon starts from the measured sag of the (decelerating) front above its chord.
    epsilon = max(pm[1] - line_mid, 0.0) + config.roi_tolerance_px
    roi = Roi(t1, d1, t2, d2, config.roi_band_px[1], epsilon)
    for _ in range(2):  # Eq. 7: one correction of epsilon from the extracted front
        gap = roi.gap(d, t)
        in_span = (t >= t1) & (t <= t2) & (d >= d1) & (d <= d2)
        roi = Roi(t1, d1, t2, d2, _band_width(gap[in_span], config), roi.epsilon_px)
        front, seeds = _slope_iterative(d, t, roi, config)
        if front.size < config.min_front_events:
            out.roi, out.status = roi, "too few front events"
            return out
        corrected = _corrected_epsilon(roi, d[front], t[front], config)
        if abs(corrected - roi.epsilon_px) < 0.5:
            break
        roi = Roi(t1, d1, t2, d2, roi.band_px, corrected)
    out.roi, out.front, out.seeds = roi, front, seeds
    return out


def _corrected_epsilon(roi: Roi, d: np.ndarray, t: np.ndarray, config: MeasureConfig) -> float:
    """Eq. 7: move the band so the front keeps T from its edges.

    Distances are taken along d (the paper's cos(atan(k)) converts them to the
    perpendicular; along d the band is simply q' wide). The 2nd and 98th percentiles
    stand for min and max so that one stray event does not move the band.
    """
    gap = roi.gap(d, t)
    near, far = np.percentile(gap, [2.0, 98.0])
    tol = config.roi_tolerance_px
    if near < tol and far + (tol - near) <= roi.band_px - tol:
        return roi.epsilon_px + (tol - near)
    if far > roi.band_px - tol and near - (far - roi.band_px + tol) >= tol:
        return roi.epsilon_px - (far - roi.band_px + tol)
    return roi.epsilon_px


def _slope_iterative(d: np.ndarray, t: np.ndarray, roi: Roi,
                     config: MeasureConfig) -> tuple[np.ndarray, tuple]:
    """Eq. 8-11 and Algorithm 1 on the ROI's candidates; returns positions of S'."""
    candidates = np.flatnonzero(roi.contains(d, t))
    if candidates.size < 2:
        return candidates[:0], None
    dc = d[candidates]
    tc = t[candidates]
    d0 = roi.d1_px - roi.band_px
    n_d = int(np.ceil((roi.d2_px - d0) / config.d_bin_px)) + 1
    t0 = int(roi.t1_us)
    n_t = int((int(roi.t2_us) - t0) // config.t_bin_us) + 1
    hist = _kernels.dt_histogram(dc, tc, d0, config.d_bin_px, n_d, t0, config.t_bin_us, n_t)
    d_index = np.floor((dc - d0) / config.d_bin_px).astype(np.int64)
    t_index = (tc - t0) // config.t_bin_us
    density = _kernels.box_density(d_index, t_index, hist, config.density_radius_px,
                                   config.density_radius_bins)
    first = int(np.argmax(density))
    apart = np.abs(tc - tc[first]) >= config.seed_separation * (roi.t2_us - roi.t1_us)
    if not apart.any():
        return candidates[:0], None
    second = int(np.flatnonzero(apart)[np.argmax(density[apart])])
    a, b = sorted((first, second), key=lambda k: tc[k])
    ta, da, tb, db = float(tc[a]), float(dc[a]), float(tc[b]), float(dc[b])
    k_tau = (db - da) / (tb - ta)
    if k_tau <= 0:
        return candidates[:0], None
    rho = config.slope_tolerance * k_tau
    keep = np.zeros(candidates.size, np.bool_)
    # Middle set S2: slope to the farther of the two seeds.
    middle = np.flatnonzero((tc >= ta) & (tc <= tb))
    to_a = tc[middle] - ta
    to_b = tb - tc[middle]
    ref_d = np.where(to_a >= to_b, da, db)
    ref_t = np.where(to_a >= to_b, ta, tb)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = (dc[middle] - ref_d) / (tc[middle] - ref_t)
    keep[middle[np.abs(k - k_tau) <= rho]] = True
    keep[a] = keep[b] = True
    tcf = tc.astype(np.float64)
    # Front set S1: walk back in time from t', reference e'', benchmark e'.
    start = int(np.searchsorted(tc, ta, side="left")) - 1
    _kernels.slope_walk(dc, tcf, start, -1, -1, db, tb, da, ta, k_tau, rho,
                        config.rebase_px, keep)
    # Back set S3: walk forward from t'', reference e', benchmark e''.
    start = int(np.searchsorted(tc, tb, side="right"))
    _kernels.slope_walk(dc, tcf, start, tc.size, 1, da, ta, db, tb, k_tau, rho,
                        config.rebase_px, keep)
    return candidates[keep], ((ta, da), (tb, db))
