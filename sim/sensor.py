"""The event-camera model of one simulated camera, per pixel and vectorised.

At construction every pixel gets what does not depend on time: the radius of the
sphere its ray is tangent to (so when the front's limb crosses it), how strongly
it responds (a smooth texture), its flash and cloud behaviour; hot pixels and the
LED blob are placed. :meth:`SensorModel.events` then returns, for any master-time
window, the events the sensor emits in it (master time, sorted), from kernels that
draw every random number as a hash of the pixel, so windows concatenate exactly.
:meth:`SensorModel.prerender` renders the blast once, relative to detonation, for the
live path: windows inside its horizon are then slices of it, the same events.
"""

from __future__ import annotations

import logging
import threading
import time
import zlib
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.special import erf

from fieldrig import physics
from fieldrig.clock import ClockModel
from fieldrig.events import EVENT_DTYPE
from fieldrig.station import Camera

from . import _kernels
from .config import SimConfig
from .scene import Front, limb_geometry

SLOT_US = 1000
"""Slot of the Poisson sources (cloud, hot pixels, background), master us."""
FLASH_RISE_US = 30.0
"""Mean delay of a pixel's flash ON events after detonation (exponential)."""
FLASH_ON_WIDTH_US = 40.0
FLASH_OFF_START_US = (150.0, 300.0)
"""A pixel's OFF events start uniformly in this range after detonation..."""
FLASH_OFF_WIDTH_US = 100.0
"""...and spread over this long."""
LED_ON_WIDTH_US = 10.0
"""Spread of one blob pixel's events after an LED edge (plus the latency jitter)."""

MAX_STAMP_TABLE_US = 1 << 16
"""Windows up to this long stamp local times through a per-microsecond table."""

log = logging.getLogger(__name__)

# Tags that keep the random streams of different sources apart.
_TEXTURE, _FRONT, _FLASH, _CLOUD, _HOT, _BACKGROUND, _LED, _EFFECTS, _REFLECTION = range(1, 10)


def camera_key(seed: int, name: str) -> int:
    """The integer that names one camera's random streams (stable under reordering)."""
    return (seed << 32) ^ zlib.crc32(name.encode())


@dataclass(frozen=True)
class Bursts:
    """Arguments of ``_kernels.burst_events``: one row per pixel burst.

    Rows are kept in order of their earliest time, so that a window only hands the
    kernel the rows that can reach it (a 1 ms live window touches a few thousand of
    a million); the order is fixed, so every window lists events the same way.
    """

    x: np.ndarray
    y: np.ndarray
    on_start: np.ndarray
    on_width: np.ndarray
    n_on: np.ndarray
    off_start: np.ndarray
    off_width: np.ndarray
    n_off: np.ndarray
    keys: np.ndarray

    def __post_init__(self) -> None:
        earliest = np.minimum(self.on_start, self.off_start)
        order = np.argsort(earliest, kind="stable")
        for name in self.__dataclass_fields__:
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name)[order]))
        latest = np.maximum(self.on_start + self.on_width, self.off_start + self.off_width)
        object.__setattr__(self, "_earliest", earliest[order])
        object.__setattr__(self, "_longest", float((latest - earliest[order]).max(initial=0.0)))
        object.__setattr__(self, "latest_us", float(latest.max(initial=-np.inf)))

    def events(self, jitter_us: float, t_min: float, t0: int, t1: int) -> tuple[np.ndarray, ...]:
        margin = _kernels.JITTER_CLIP * jitter_us + 1.0
        i0 = int(np.searchsorted(self._earliest, t0 - self._longest - margin, side="left"))
        i1 = int(np.searchsorted(self._earliest, t1 + margin, side="right"))
        rows = slice(i0, i1)
        return _kernels.burst_events(self.x[rows], self.y[rows], self.on_start[rows],
                                     self.on_width[rows], self.n_on[rows], self.off_start[rows],
                                     self.off_width[rows], self.n_off[rows], float(jitter_us),
                                     self.keys[rows], float(t_min), np.int64(t0), np.int64(t1))


@dataclass(frozen=True)
class PoissonPixels:
    """Arguments of ``_kernels.poisson_events``: one row per active pixel."""

    x: np.ndarray
    y: np.ndarray
    start: np.ndarray
    rate_per_us: np.ndarray
    keys: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "_p0_full", _kernels.full_slot_p0(self.rate_per_us,
                                                                  np.int64(SLOT_US)))

    def events(self, t0: int, t1: int) -> tuple[np.ndarray, ...]:
        return _kernels.poisson_events(self.x, self.y, self.start, self.rate_per_us,
                                       self._p0_full, self.keys, np.int64(SLOT_US),
                                       np.int64(t0), np.int64(t1))


def _keys(base: int, n: int) -> np.ndarray:
    return _kernels.stream_keys(np.uint64(base & 0xFFFFFFFFFFFFFFFF), np.zeros(1, np.int64), n)


def texture(width: int, height: int, scale_px: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth random texture in [0, 1] (bicubic interpolation of coarse noise)."""
    coarse = rng.random((int(np.ceil(height / scale_px)) + 4, int(np.ceil(width / scale_px)) + 4))
    rows, cols = np.mgrid[0:height, 0:width].astype(float) / scale_px + 1.0
    tex = ndimage.map_coordinates(coarse, [rows, cols], order=3, mode="nearest")
    lo, hi = tex.min(), tex.max()
    return (tex - lo) / (hi - lo) if hi > lo else np.full_like(tex, 0.5)


class SensorModel:
    """What one camera's pixels emit: the front, flash, cloud, hot pixels, background, LED."""

    def __init__(self, camera: Camera, front: Front, config: SimConfig,
                 led_position_m: np.ndarray | None, led_period_us: float) -> None:
        self.camera = camera
        self.config = config
        self.front = front
        self.key = camera_key(config.seed, camera.name)
        w, h = camera.width, camera.height
        self._name_crc = zlib.crc32(camera.name.encode())
        rng = np.random.default_rng([config.seed, self._name_crc, _TEXTURE])
        ys, xs = np.divmod(np.arange(w * h), w)
        self._x_all = xs.astype(np.uint16)
        self._y_all = ys.astype(np.uint16)
        tex = texture(w, h, config.texture_scale_px, rng).ravel()
        self.gain = 1.0 + config.texture_contrast * (2.0 * tex - 1.0)
        """Per-pixel response, in [1 - c, 1 + c]."""
        self._texture = tex
        self.shown = self._unoccluded()
        """Per pixel: not hidden by an occluding object (effects.occlusion)."""
        self.limb = limb_geometry(camera, front, xs.astype(float), ys.astype(float))
        self._front = self._front_bursts(rng)
        self._flash = self._flash_bursts(rng) if config.flash else None
        self._cloud = self._cloud_pixels() if config.cloud else None
        self._reflection = self._reflected_bursts() if config.effects.ground_reflection > 0 else None
        self._cloud_end_us = round(config.cloud_duration_ms * 1e3)
        self._hot = self._hot_pixels(rng)
        self.led_pixels, self._led_means = self._led_blob(led_position_m)
        self.led_period_us = led_period_us
        self._prerender_lock = threading.Lock()
        self._blast: tuple[np.ndarray, ...] | None = None
        self._blast_first = np.zeros(1, np.int64)
        self._blast_horizon_us = 0

    # -- per-pixel set-up ------------------------------------------------------
    def front_arrival_us(self) -> np.ndarray:
        """Per pixel (height, width): time after detonation the limb crosses it (inf: never)."""
        out = np.full((self.camera.height, self.camera.width), np.inf)
        out[self._front.y, self._front.x] = self._front.on_start
        return out

    def _front_bursts(self, rng: np.random.Generator) -> Bursts:
        cfg, front, limb = self.config, self.front, self.limb
        w, h = self.camera.width, self.camera.height
        symmetric = limb.symmetric_radius
        fires = limb.visible(front.ground_z_m) & (symmetric < front.max_radius())
        idx = np.flatnonzero(fires)
        arrival = front.arrival_us(symmetric[idx])
        # The band's transit: band_px over the limb's image speed, from the gradient of
        # the tangent radius (m/px) and the front's speed in that direction (m/s).
        gy, gx = np.gradient(limb.tangent_radius.reshape(h, w))
        metres_per_px = np.hypot(gx, gy).ravel()[idx]
        speed = physics.empirical_velocity(np.maximum(symmetric[idx], 1e-3), front.charge_kg)
        speed = speed * limb.factor[idx]
        transit = cfg.band_px * metres_per_px / speed * 1e6
        n_total = rng.poisson(cfg.front_events_per_pixel * self.gain[idx])
        n_on = rng.binomial(n_total, cfg.on_fraction)
        on_start, off_start = arrival, arrival + transit
        on_width, off_width = transit, transit
        n_off = n_total - n_on
        if cfg.effects.changes_front(self.camera.name):
            us_per_px = metres_per_px / speed * 1e6
            on_start, on_width, n_on, n_off, lag = self._front_effects(idx, arrival, transit, us_per_px,
                                                                      n_on, n_off)
            off_start, off_width = on_start + on_width, on_width
            keep = self.shown[idx]
            return Bursts(self._x_all[idx][keep], self._y_all[idx][keep], (on_start + lag)[keep],
                          on_width[keep], n_on[keep].astype(np.int32), (off_start + lag)[keep],
                          off_width[keep], n_off[keep].astype(np.int32),
                          _keys(self.key ^ _FRONT, len(idx))[keep])
        return Bursts(self._x_all[idx], self._y_all[idx], on_start, on_width,
                      n_on.astype(np.int32), off_start, off_width,
                      n_off.astype(np.int32), _keys(self.key ^ _FRONT, len(idx)))

    def _front_effects(self, idx: np.ndarray, arrival: np.ndarray, transit: np.ndarray,
                       us_per_px: np.ndarray, n_on: np.ndarray, n_off: np.ndarray
                       ) -> tuple[np.ndarray, ...]:
        """The harder scene's front (effects): (on_start, width, n_on, n_off, latency).
        Counts are drawn again (from the effects' own stream) only where an effect
        changes them, so each effect alone leaves the rest of the scene's draws as
        they are."""
        cfg = self.config
        fx = cfg.effects
        rng = np.random.default_rng([self.config.seed, self._name_crc, _EFFECTS])
        n = idx.size
        width = transit + fx.front_thickness_px * us_per_px
        start = arrival - fx.refraction_shift_px * us_per_px
        scale = np.ones(n)
        if fx.refraction_texture > 0:
            h, w = self.camera.height, self.camera.width
            gy, gx = np.gradient(self._texture.reshape(h, w))
            edge = np.hypot(gx, gy).ravel()[idx]
            edge = edge / max(float(edge.mean()), 1e-12)
            scale *= (1 - fx.refraction_texture) + fx.refraction_texture * edge
        if fx.threshold_mismatch > 0:
            threshold = np.clip(rng.normal(1.0, fx.threshold_mismatch, n), 0.3, 3.0)
            scale /= threshold
            # a higher threshold needs more of the band's contrast before the first event
            start = start + np.clip(threshold - 1.0, 0.0, 1.0) * width
        if np.any(scale != 1):
            n_total = rng.poisson(cfg.front_events_per_pixel * self.gain[idx] * scale)
            n_on = rng.binomial(n_total, cfg.on_fraction)
            n_off = n_total - n_on
        if fx.refractory_us > 0:
            cap = np.floor(width / fx.refractory_us).astype(np.int64) + 1
            n_on, n_off = np.minimum(n_on, cap), np.minimum(n_off, cap)
        lag = np.zeros(n)
        if fx.pixel_latency_us > 0:
            sigma = 0.5  # log-normal spread; the mean over pixels is pixel_latency_us
            lag = fx.pixel_latency_us * rng.lognormal(-sigma**2 / 2, sigma, n) / self.gain[idx]
        return start, width, n_on, n_off, lag

    def _unoccluded(self) -> np.ndarray:
        shown = np.ones(self.camera.width * self.camera.height, bool)
        box = self.config.effects.occlusion.get(self.camera.name)
        if box is not None:
            x0, y0, x1, y1 = box
            x, y = self._x_all.astype(float), self._y_all.astype(float)
            shown &= ~((x >= min(x0, x1)) & (x <= max(x0, x1)) & (y >= min(y0, y1)) & (y <= max(y0, y1)))
        return shown

    def _reflected_bursts(self) -> Bursts:
        """The front reflected by the ground: a sphere about the charge's mirror image,
        seen above the ground, ``ground_reflection`` times the direct front's events."""
        cfg, front = self.config, self.front
        mirror = Front(center=front.center * np.array([1, 1, -1]) + np.array([0, 0, 2 * front.ground_z_m]),
                       charge_kg=front.charge_kg, ground_z_m=front.ground_z_m)
        w, h = self.camera.width, self.camera.height
        ys, xs = np.divmod(np.arange(w * h), w)
        limb = limb_geometry(self.camera, mirror, xs.astype(float), ys.astype(float))
        # the reflection exists above the ground once the incident front has reached it
        fires = (limb.visible(front.ground_z_m) & (limb.tangent_radius < mirror.max_radius())
                 & (limb.tangent_radius > front.center[2] - front.ground_z_m) & self.shown)
        idx = np.flatnonzero(fires)
        arrival = mirror.arrival_us(limb.tangent_radius[idx])
        gy, gx = np.gradient(limb.tangent_radius.reshape(h, w))
        speed = physics.empirical_velocity(np.maximum(limb.tangent_radius[idx], 1e-3), front.charge_kg)
        transit = cfg.band_px * np.hypot(gx, gy).ravel()[idx] / speed * 1e6
        rng = np.random.default_rng([cfg.seed, self._name_crc, _REFLECTION])
        n_total = rng.poisson(cfg.effects.ground_reflection * cfg.front_events_per_pixel * self.gain[idx])
        n_on = rng.binomial(n_total, cfg.on_fraction)
        return Bursts(self._x_all[idx], self._y_all[idx], arrival, transit, n_on.astype(np.int32),
                      arrival + transit, transit, (n_total - n_on).astype(np.int32),
                      _keys(self.key ^ _REFLECTION, len(idx)))

    def _flash_bursts(self, rng: np.random.Generator) -> Bursts:
        n = self.camera.width * self.camera.height
        mean = self.config.flash_strength * self.gain
        n_on = rng.poisson(mean).astype(np.int32)
        n_off = rng.poisson(mean).astype(np.int32)
        on_start = rng.exponential(FLASH_RISE_US, n)
        off_start = rng.uniform(*FLASH_OFF_START_US, n)
        keys = _keys(self.key ^ _FLASH, n)
        fires = np.flatnonzero(((n_on + n_off) > 0) & self.shown)
        return Bursts(self._x_all[fires], self._y_all[fires], on_start[fires],
                      np.full(len(fires), FLASH_ON_WIDTH_US), n_on[fires], off_start[fires],
                      np.full(len(fires), FLASH_OFF_WIDTH_US), n_off[fires], keys[fires])

    def _cloud_pixels(self) -> PoissonPixels:
        cfg, limb = self.config, self.limb
        r_max = cfg.cloud_radius_m
        wind = np.asarray(cfg.effects.wind_mps, float)
        if np.any(wind != 0):
            return self._drifting_cloud(wind)
        inside = limb.visible(self.front.ground_z_m) & (limb.tangent_radius < r_max) & self.shown
        idx = np.flatnonzero(inside)
        # r(t) = r_max (1 - exp(-t / tau)) reaches the pixel's tangent radius at:
        enter = -cfg.cloud_growth_ms * 1e3 * np.log1p(-limb.tangent_radius[idx] / r_max)
        rate = cfg.cloud_hz * 1e-6 * self.gain[idx]
        return PoissonPixels(self._x_all[idx], self._y_all[idx], enter, rate,
                             _keys(self.key ^ _CLOUD, len(idx)))

    def _drifting_cloud(self, wind: np.ndarray, step_us: float = 500.0) -> PoissonPixels:
        """The cloud carried by the wind: a pixel enters it when its ray first passes
        within r(t) of the moving centre (c + wind t), above ground; it stays in."""
        cfg, front = self.config, self.front
        r_max, tau = cfg.cloud_radius_m, cfg.cloud_growth_ms * 1e3
        times = np.arange(step_us, cfg.cloud_duration_ms * 1e3, step_us)
        reach = r_max + float(np.linalg.norm(wind)) * times[-1] * 1e-6
        candidates = np.flatnonzero((self.limb.tangent_radius < reach) & self.shown)
        rays = self.camera.ray(self._x_all[candidates].astype(float), self._y_all[candidates].astype(float))
        enter = np.full(candidates.size, np.inf)
        for lo in range(0, candidates.size, 4096):
            part = slice(lo, lo + 4096)
            centre = front.center + wind * times[:, None] * 1e-6 - self.camera.position  # (m, 3)
            along = rays[part] @ centre.T  # (n, m)
            closest = self.camera.position + rays[part, None, :] * along[..., None]
            distance = np.linalg.norm(closest - (centre + self.camera.position)[None], axis=-1)
            inside = ((distance < r_max * (1 - np.exp(-times / tau))[None])
                      & (closest[..., 2] > front.ground_z_m) & (along > 0))
            first = np.argmax(inside, axis=1)
            enter[part] = np.where(inside.any(axis=1), times[first], np.inf)
        keep = np.isfinite(enter)
        idx = candidates[keep]
        return PoissonPixels(self._x_all[idx], self._y_all[idx], enter[keep],
                             cfg.cloud_hz * 1e-6 * self.gain[idx], _keys(self.key ^ _CLOUD, idx.size))

    def _hot_pixels(self, rng: np.random.Generator) -> PoissonPixels:
        n_pixels = self.camera.width * self.camera.height
        count = min(self.config.hot_pixels, n_pixels)
        idx = np.sort(rng.choice(n_pixels, count, replace=False))
        rate = self.config.hot_pixel_hz * 1e-6 * rng.uniform(0.5, 1.5, count)
        return PoissonPixels(self._x_all[idx], self._y_all[idx], np.full(count, -np.inf), rate,
                             _keys(self.key ^ _HOT, count))

    def _led_blob(self, led_position_m: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Blob pixels (n, 2) as (x, y) and the mean events per edge of each (:func:`led_blob`)."""
        if led_position_m is None or not self.config.led:
            return np.zeros((0, 2), np.uint16), np.zeros(0, np.float64)
        return led_blob(self.camera, led_position_m, self.config.led_blob_px,
                        self.config.led_events_per_edge)

    # -- the pre-rendered blast ---------------------------------------------------
    def blast_horizon_us(self) -> int:
        """How long after detonation :meth:`prerender` covers, whole slots of master us.

        ``config.prerender_ms`` if set; else until the last flash or front burst ends
        (the front leaving the largest radius this camera sees, jitter included) or the
        cloud ends, whichever is later: past that the blast emits nothing.
        """
        if self.config.prerender_ms is not None:
            horizon = self.config.prerender_ms * 1e3
        else:
            margin = _kernels.JITTER_CLIP * self.config.latency_jitter_us + 1.0
            ends = [b.latest_us + margin for b in (self._flash, self._front, self._reflection)
                    if b is not None]
            if self._cloud is not None:
                ends.append(self._cloud_end_us)
            horizon = max(ends, default=0.0)
        return int(np.ceil(horizon / SLOT_US)) * SLOT_US

    def prerender(self) -> None:
        """Render the flash, front and cloud once over ``[0, blast_horizon_us())`` after
        detonation, so that later windows inside it only slice, shift and merge.

        Idempotent and thread-safe. The events are those direct generation gives, in
        its order: every source is a function of the seed, and a stable sort of the
        parts (flash, front, cloud) keeps the kernels' order among equal times.
        """
        with self._prerender_lock:
            if self._blast is not None:
                return
            start = time.perf_counter()
            horizon = self.blast_horizon_us()
            parts = self._blast_direct(0, horizon)
            counts = np.zeros(horizon + 1, np.int64)
            for part in parts:
                _kernels.count_times(part[3], np.int64(0), np.int64(0), counts)
            n = int(counts.sum())
            # Compact storage: times relative to detonation fit int32, polarity int8.
            blast = (np.empty(n, np.uint16), np.empty(n, np.uint16), np.empty(n, np.int8),
                     np.empty(n, np.int32))
            first = np.cumsum(counts)
            next_slot = first.copy()
            for x, y, p, t in parts:
                _kernels.scatter_sorted(x, y, p, t, np.int64(0), np.int64(0), next_slot, *blast)
            self._blast_first = first
            self._blast_horizon_us = horizon
            self._blast = blast  # last: windows in other threads take it as the sign of ready
            log.info("camera %r: blast pre-rendered over %.1f ms after detonation: %.1f M events, "
                     "%.0f MB, %.2f s", self.camera.name, horizon / 1e3, n / 1e6,
                     self.prerendered_bytes / 1e6, time.perf_counter() - start)

    @property
    def prerendered_bytes(self) -> int:
        """Memory held by the pre-rendered blast (0 before :meth:`prerender`)."""
        if self._blast is None:
            return 0
        return sum(a.nbytes for a in self._blast) + self._blast_first.nbytes

    def _blast_direct(self, rel0: int, rel1: int) -> list[tuple[np.ndarray, ...]]:
        """Flash, front and cloud events in ``[rel0, rel1)`` us after detonation, generated."""
        jitter = self.config.latency_jitter_us
        cloud_end = min(rel1, self._cloud_end_us)
        sources = [self._flash.events(jitter, 0.0, rel0, rel1) if self._flash else None,
                   self._front.events(jitter, 0.0, rel0, rel1),
                   self._reflection.events(jitter, 0.0, rel0, rel1) if self._reflection else None,
                   self._cloud.events(rel0, cloud_end) if self._cloud and cloud_end > rel0 else None]
        return [part for part in sources if part is not None]

    # -- windows -----------------------------------------------------------------
    def events(self, t0: int, t1: int, detonation_us: int | None, led_epoch_us: float,
               clock: ClockModel | None = None) -> np.ndarray:
        """Every event with master time in ``[t0, t1)``, sorted by time (stable), stamped
        by ``clock`` (``rint(clock.to_local(t))``) if given, else in master time.

        Inside the pre-rendered horizon the blast is a slice of :meth:`prerender`'s
        arrays, merged with the other sources; beyond it (or before pre-rendering) it is
        generated: the same events either way.
        """
        terms = _clock_terms(clock)
        noise = self._noise(t0, t1, led_epoch_us)
        blast, shift = _NO_BLAST, _ZERO
        if detonation_us is not None and t1 > detonation_us:
            shift = np.int64(detonation_us)
            # Relative to detonation (an integer), so floor(det + t) = det + floor(t)
            rel0, rel1 = t0 - detonation_us, t1 - detonation_us
            if self._blast is not None and rel1 <= self._blast_horizon_us:
                # first[r]: the index of the first event at or after r us
                i0, i1 = int(self._blast_first[max(rel0, 0)]), int(self._blast_first[rel1])
                blast = tuple(a[i0:i1] for a in self._blast)
            else:
                parts = [(*part, shift) for part in self._blast_direct(rel0, rel1)]
                out = _sorted_events([*parts, (*noise, _ZERO)], t0, t1)
                _kernels.master_to_local(out["t"], *terms)
                return out
        if t1 - t0 > MAX_STAMP_TABLE_US:  # a long, quiet window: convert event by event
            out = _sorted_events([(*blast, shift), (*noise, _ZERO)], t0, t1)
            _kernels.master_to_local(out["t"], *terms)
            return out
        # Both runs are sorted: one merge, the blast's parts first at equal times as in
        # the direct order, stamped through a table of the window's local times.
        out = np.empty(len(blast[3]) + len(noise[3]), EVENT_DTYPE)
        _kernels.merge_sorted(*blast, shift, *noise, np.int64(t0),
                              _kernels.local_stamps(np.int64(t0), t1 - t0, *terms),
                              out["x"], out["y"], out["p"], out["t"])
        return out

    def _led_events(self, t0: int, t1: int, epoch_us: float) -> tuple[np.ndarray, ...]:
        n_pix = len(self._led_means)
        if n_pix == 0:
            return _NO_EVENTS
        period = self.led_period_us
        margin = self.config.led_latency_us + LED_ON_WIDTH_US + 5 * self.config.latency_jitter_us
        # Edge e: rising for even e at epoch + (e/2) period, falling half a period later.
        e0 = int(np.floor((t0 - margin - epoch_us) / (period / 2)))
        e1 = int(np.ceil((t1 - epoch_us) / (period / 2))) + 1
        return _kernels.led_events(self.led_pixels[:, 0], self.led_pixels[:, 1], self._led_means,
                                   np.uint64(self.key ^ _LED), float(epoch_us), period / 2,
                                   float(self.config.led_latency_us), LED_ON_WIDTH_US,
                                   float(self.config.latency_jitter_us), np.int64(e0),
                                   np.int64(e1), np.int64(t0), np.int64(t1))

    def _background(self, t0: int, t1: int) -> tuple[np.ndarray, ...]:
        """Uniform background activity (hash streams per slot and cell of pixels)."""
        return _kernels.background_events(
            np.uint64(self.key ^ _BACKGROUND), self.camera.width * self.camera.height,
            self.camera.width, self.config.background_hz * 1e-6, np.int64(SLOT_US),
            np.int64(t0), np.int64(t1))

    def _noise(self, t0: int, t1: int, led_epoch_us: float) -> tuple[np.ndarray, ...]:
        """LED, hot pixel and background events in ``[t0, t1)`` (master time), in that
        source order, stably sorted by time: a few hundred per millisecond."""
        parts = (self._led_events(t0, t1, led_epoch_us), self._hot.events(t0, t1),
                 self._background(t0, t1))
        x, y, p, t = (np.concatenate(column) for column in zip(*parts, strict=True))
        order = np.argsort(t, kind="stable")
        return x[order], y[order], p[order], t[order]


def led_blob(camera: Camera, position_m: np.ndarray, blob_px: float,
             events_per_edge: float) -> tuple[np.ndarray, np.ndarray]:
    """An LED's image blob: pixels (n, 2) as (x, y) and the mean events per edge of each.

    A Gaussian spot integrated over each pixel's area, with no hard edge: the
    means' centroid is the projected LED, and per-edge Poisson draws around them
    keep it there on average (integer counts fixed per pixel would not).
    """
    none = np.zeros((0, 2), np.uint16), np.zeros(0, np.float64)
    u, v, z = camera.project(np.asarray(position_m, float))
    if z <= 0:
        return none
    sigma = blob_px / np.sqrt(2.0)
    reach = int(np.ceil(3 * sigma)) + 1
    span = np.arange(-reach, reach + 1)
    px, py = np.broadcast_arrays(np.round(u) + span[None, :], np.round(v) + span[:, None])
    scale = sigma * np.sqrt(2.0)

    def pixel_share(centre: np.ndarray, at: float) -> np.ndarray:
        return 0.5 * (erf((centre + 0.5 - at) / scale) - erf((centre - 0.5 - at) / scale))

    share = pixel_share(px, u) * pixel_share(py, v)
    means = events_per_edge * share / share.max()
    keep = (means >= 1e-3) & camera.in_frame(px, py)
    return np.stack([px[keep], py[keep]], axis=1).astype(np.uint16), means[keep]


def _clock_terms(clock: ClockModel | None) -> tuple[float, float, float]:
    """``(offset, k reference, 1 + k)`` of ClockModel.to_local, k the drift; master: exact."""
    if clock is None:
        return 0.0, 0.0, 1.0
    k = clock.drift_ppm * 1e-6
    return float(clock.offset_us), k * clock.reference_us, 1.0 + k


def _sorted_events(parts: list[tuple[np.ndarray, ...]], t0: int, t1: int) -> np.ndarray:
    """The parts' events ``(x, y, p, t, shift)``, times ``t + shift``, in one EVENT_DTYPE
    array, stably sorted by time (part order breaks ties, so any window gives the
    same order)."""
    n = sum(len(part[3]) for part in parts)
    out = np.empty(n, EVENT_DTYPE)
    if t1 - t0 > 8 * n + (1 << 20):  # a long, sparse window: the histogram would dwarf it
        for k, name in enumerate(("x", "y", "p")):
            out[name] = np.concatenate([part[k] for part in parts])
        out["t"] = np.concatenate([part[3].astype(np.int64) + part[4] for part in parts])
        return out[np.argsort(out["t"], kind="stable")]
    counts = np.zeros(t1 - t0 + 1, np.int64)
    for part in parts:
        _kernels.count_times(part[3], part[4], np.int64(t0), counts)
    next_slot = np.cumsum(counts)
    for x, y, p, t, shift in parts:
        _kernels.scatter_sorted(x, y, p, t, shift, np.int64(t0), next_slot,
                                out["x"], out["y"], out["p"], out["t"])
    return out


_ZERO = np.int64(0)
_NO_BLAST = (np.zeros(0, np.uint16), np.zeros(0, np.uint16), np.zeros(0, np.int8),
             np.zeros(0, np.int32))
_NO_EVENTS = (np.zeros(0, np.uint16), np.zeros(0, np.uint16), np.zeros(0, np.int16),
              np.zeros(0, np.int64))
