"""The streaming extractor: radius and velocity per camera and sector while the wave runs.

It is measure's chain cut to what can run on packets as they arrive. Built from
the same parts: measure's polar lookup tables (d, sector per pixel) and Eq. 12-14
radius along each sector (``PolarMap.radius_along``), measure's robust Psi fit.
Per camera and sector a d-t histogram accumulates the events after the fire pulse
(numba kernel); at ``refit_hz`` each sector's front is taken as the leading edge
of activity per time column, turned into r(t) and fitted with Psi, whose value and
slope at the newest time are the live radius and velocity.

The difference from the offline pass is stated, not hidden: offline, the adaptive
ROI and the slope-iterative search (Eq. 5-11) need the whole d-t diagram, so the
live path uses the leading edge instead, which sits up to a band width ahead of the
front's densest events; the shot summary lists live and offline velocities at the
same distances and their difference. The extractor may skip work: its bus queue
is bounded and lossy, and every event skipped is counted.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np

from fieldrig.events import Packet
from fieldrig.live._kernels import accumulate_dt, leading_edge
from fieldrig.live.bus import BusClosed
from fieldrig.live.shot import ShotState

if TYPE_CHECKING:
    from fieldrig.live.rig import LiveRig

log = logging.getLogger(__name__)

D_BIN_PX = 2.0
T_BIN_US = 200
MIN_CELL_EVENTS = 4
EDGE_FRACTION = 0.2
MIN_POINTS = 8
"""Fewest leading-edge points (time columns) before a sector gets a fit."""
FIT_MIN_RADIUS_M = 2.0
"""Below this the front is inside the products cloud: not fitted (offline starts at 3 m)."""
PSI_DEGREE = 3
RECENT_POINTS = 10
"""Leading-edge points (2 ms) of the local line that gives the current velocity."""
MAX_PLAUSIBLE_MPS = 3000.0
LATENCY_SAMPLES = 20_000
DISTANCES_M = (4.0, 6.0, 8.0)
"""Where the summary compares live and offline velocity (``fieldrig analyze``'s default)."""


class _CameraTables:
    """What the extractor needs of measure's PolarMap for one camera.

    ``cell_lut[y, x]`` is the pixel's histogram row, ``sector * n_d + distance bin``
    (-1 outside every sector), so accumulating an event is one lookup.
    """

    def __init__(self, polar: Any, sector_count: int) -> None:
        self.polar = polar
        self.sector_count = sector_count
        inside = polar.sector >= 0
        self.n_d = int(np.ceil(float(polar.distance_px[inside].max(initial=0.0)) / D_BIN_PX)) + 1
        kd = (polar.distance_px / D_BIN_PX).astype(np.int32)
        self.cell_lut = np.ascontiguousarray(
            np.where(inside, polar.sector.astype(np.int32) * self.n_d + kd, -1).astype(np.int32))
        self.radius_of_bin = [polar.radius_along(s, (np.arange(self.n_d) + 0.5) * D_BIN_PX)
                              for s in range(sector_count)]


class _ShotTrack:
    """The histograms and latest fits of one shot."""

    def __init__(self, shot_id: str, fire_us: int, start_us: int, n_t: int,
                 tables: dict[str, _CameraTables]) -> None:
        self.shot_id = shot_id
        self.fire_us = fire_us
        self.start_us = start_us
        self.n_t = n_t
        self.hist = {name: np.zeros((tab.sector_count * tab.n_d, n_t), np.uint16)
                     for name, tab in tables.items()}
        self.newest_us = dict.fromkeys(tables, start_us)
        self.events = dict.fromkeys(tables, 0)
        self.estimate: dict[str, Any] | None = None
        self.dirty = False


class LiveExtractor:
    """A bus consumer in its own thread; :meth:`latest` is what the HTTP stream shows."""

    def __init__(self, rig: LiveRig, refit_hz: float = 20.0, queue_events: int | None = None) -> None:
        from fieldrig.measure.config import MeasureConfig
        from fieldrig.measure.polar import PolarMap

        self.rig = rig
        self.config = MeasureConfig()
        self.refit_period_s = 1.0 / refit_hz
        self.subscription = rig.bus.subscribe(
            "live", queue_events or rig.settings.live_queue_events, lossless=False)
        self.tables = {cam.name: _CameraTables(PolarMap.build(rig.station, cam, self.config),
                                               self.config.sector_count)
                       for cam in rig.station.camera}
        self._track: _ShotTrack | None = None
        self._finished: dict[str, dict[str, Any]] = {}
        self._lock = threading.Lock()
        self._latest: dict[str, Any] | None = None
        self._pending_ns: list[int] = []
        self._latency_s: deque[float] = deque(maxlen=LATENCY_SAMPLES)
        self._last_fit = 0.0
        self.fits = 0
        self._stop = threading.Event()
        self._idle = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-extractor", daemon=True)
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load from cache) the kernels before any shot can be armed."""
        empty = np.zeros(1, np.int64)
        tab = next(iter(self.tables.values()))
        accumulate_dt(np.zeros((1, 1), np.uint16), empty.astype(np.uint16), empty.astype(np.uint16),
                      empty, tab.cell_lut, np.int64(1), np.int64(T_BIN_US))
        leading_edge(np.zeros((2, 2), np.uint16), 2, MIN_CELL_EVENTS, EDGE_FRACTION)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.subscription.close()
        self._thread.join(5.0)

    # --- the loop -------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                first = self.subscription.get(0.01)
            except BusClosed:
                return
            deliveries = ([first] if first else []) + self.subscription.drain()
            self._idle.clear()
            self._sync_shot()
            for delivery in deliveries:
                self._consume(delivery.packet, delivery.published_ns)
            if time.monotonic() - self._last_fit >= self.refit_period_s:
                self._refit()
            if not deliveries:
                self._idle.set()

    def _sync_shot(self) -> None:
        machine = self.rig.machine
        with machine.lock:
            state, shot_id, fire, window = (machine.state, machine.shot_id, machine.fire_time_us,
                                            machine.window)
        track = self._track
        if track is not None and (shot_id != track.shot_id or state in (ShotState.IDLE,
                                                                         ShotState.FINALIZING)):
            self._refit(force=True)
            self._finished[track.shot_id] = self._shot_result(track)
            self._track = None
        if self._track is None and fire is not None and state in (ShotState.TRIGGERED,
                                                                   ShotState.RECORDING):
            assert shot_id is not None and window is not None
            start = fire + self.config.flash_skip_us
            n_t = max(1, int(window.post_trigger_ms * 1000) // T_BIN_US + 1)
            self._track = _ShotTrack(shot_id, fire, start, n_t, self.tables)

    def _consume(self, packet: Packet, published_ns: int) -> None:
        track = self._track
        if track is None or packet.camera not in track.hist:
            return
        events = packet.events
        if len(events):
            tab = self.tables[packet.camera]
            added = accumulate_dt(track.hist[packet.camera], events["x"], events["y"], events["t"],
                                  tab.cell_lut, np.int64(track.start_us), np.int64(T_BIN_US))
            track.events[packet.camera] += added
        track.newest_us[packet.camera] = max(track.newest_us[packet.camera], packet.t_end)
        track.dirty = True
        self._pending_ns.append(published_ns)

    # --- fits -------------------------------------------------------------------------
    def _refit(self, force: bool = False) -> None:
        self._last_fit = time.monotonic()
        track = self._track
        if track is None or not (track.dirty or force):
            return
        from fieldrig.measure.fit import robust_polyfit

        cameras: dict[str, Any] = {}
        for name, hist in track.hist.items():
            tab = self.tables[name]
            n_t = int(min(track.n_t, max(0, track.newest_us[name] - track.start_us) // T_BIN_US))
            sectors = []
            for s in range(tab.sector_count):
                edge = leading_edge(hist[s * tab.n_d:(s + 1) * tab.n_d], n_t, MIN_CELL_EVENTS,
                                    EDGE_FRACTION)
                cols = np.flatnonzero(edge >= 0)
                r = tab.radius_of_bin[s][edge[cols]]
                keep = r >= FIT_MIN_RADIUS_M
                if keep.sum() < MIN_POINTS:
                    continue
                t = track.start_us + (cols[keep] + 0.5) * T_BIN_US
                r = r[keep]
                psi, inlier = robust_polyfit(t, r, PSI_DEGREE, self.config.outlier_sigma)
                # Now: a local line through the newest points (the front's current speed).
                recent = slice(-min(RECENT_POINTS, t.size), None)
                local, _ = robust_polyfit(t[recent], r[recent], 1, self.config.outlier_sigma)
                t_now = float(t[-1])
                v_now = float(local.velocity(t_now))
                if not (0.0 < v_now < MAX_PLAUSIBLE_MPS):
                    continue  # a sector whose edge is noise or a reflection
                sectors.append({"sector": s, "alpha_deg": float(tab.polar.sector_centres_deg[s]),
                                "r_m": float(local.radius(t_now)), "v_mps": v_now,
                                "t_us": t_now, "points": int(t.size),
                                "fit": (psi, t, r, inlier)})
            radius = float(np.median([x["r_m"] for x in sectors])) if sectors else None
            velocity = float(np.median([x["v_mps"] for x in sectors])) if sectors else None
            newest = track.newest_us[name]
            cameras[name] = {"radius_m": radius, "velocity_mps": velocity, "events": track.events[name],
                             "t_after_fire_ms": (newest - track.fire_us) / 1000,
                             "sectors": sectors}
        estimate = {"shot_id": track.shot_id, "fire_time_us": track.fire_us, "cameras": cameras,
                    "fit": self.fits + 1}
        track.estimate = estimate
        track.dirty = False
        self.fits += 1
        now = time.monotonic_ns()
        with self._lock:
            self._latest = _public(estimate)
            self._latency_s.extend((now - t) / 1e9 for t in self._pending_ns)
        self._pending_ns = []

    def _shot_result(self, track: _ShotTrack) -> dict[str, Any]:
        from fieldrig.measure.fit import velocity_at as local_velocity

        config = self.config
        estimate = track.estimate or {"cameras": {}}
        velocity_at = []
        for distance in DISTANCES_M:
            per_camera = {}
            every: list[float] = []
            for name, cam in estimate["cameras"].items():
                values = []
                for sector in cam["sectors"]:
                    psi, t, r, inlier = sector["fit"]
                    found = local_velocity(psi, t, r, inlier, distance, config.local_degree,
                                           config.local_half_width_m, config.outlier_sigma)
                    if found is not None:
                        values.append(found[0])
                if values:
                    per_camera[name] = float(np.median(values))
                    every.extend(values)
            # As offline: the median over every sector and view that reaches the distance.
            velocity_at.append({"distance_m": distance, "per_camera": per_camera, "count": len(every),
                                "velocity_mps": float(np.median(every)) if every else None})
        return {"estimate": _public(estimate) if track.estimate else None,
                "velocity_at": velocity_at, "events": dict(track.events),
                "method": "leading edge of the per-sector d-t histogram "
                          f"({D_BIN_PX:g} px x {T_BIN_US} us), Psi degree {PSI_DEGREE}, "
                          "velocity at a distance from measure's local fit"}

    # --- what others read -------------------------------------------------------------
    def latest(self) -> dict[str, Any] | None:
        with self._lock:
            return self._latest

    def stats(self) -> dict[str, Any]:
        with self._lock:
            latencies = np.array(self._latency_s) if self._latency_s else None
        sub = self.subscription.stats()
        return {"fits": self.fits, "skipped_events": sub.dropped_events,
                "skipped_by_camera": sub.dropped_by_camera, "queued_events": sub.queued_events,
                "latency_p50_s": float(np.percentile(latencies, 50)) if latencies is not None else None,
                "latency_p99_s": float(np.percentile(latencies, 99)) if latencies is not None else None,
                "latency_samples": 0 if latencies is None else int(latencies.size)}

    def shot_summary(self, shot_id: str, timeout_s: float = 5.0) -> dict[str, Any] | None:
        """The live side of a finished shot (waits for the extractor to catch up)."""
        deadline = time.monotonic() + timeout_s
        while shot_id not in self._finished and time.monotonic() < deadline:
            time.sleep(0.01)
        result = self._finished.get(shot_id)
        if result is not None:
            result = {**result, **{k: v for k, v in self.stats().items() if k.startswith("latency")
                                   or k == "skipped_events"}}
        return result

    @staticmethod
    def compare(live: dict[str, Any] | None, offline: dict[str, Any]) -> list[dict[str, Any]]:
        """Live against offline velocity at each distance both give."""
        if live is None:
            return []
        rows = []
        offline_at = {row["distance_m"]: row for row in offline.get("velocity_at", [])}
        for row in live["velocity_at"]:
            off = offline_at.get(row["distance_m"])
            lv, ov = row["velocity_mps"], (off or {}).get("velocity_mps")
            rows.append({"distance_m": row["distance_m"], "live_mps": lv, "offline_mps": ov,
                         "difference_mps": None if lv is None or ov is None else lv - ov,
                         "difference_pct": None if lv is None or not ov else 100 * (lv - ov) / ov})
        return rows


def _public(estimate: dict[str, Any]) -> dict[str, Any]:
    """The estimate without the fit objects (JSON for the stream and the summary)."""
    cameras = {name: {**cam, "sectors": [{k: v for k, v in s.items() if k != "fit"}
                                         for s in cam["sectors"]]}
               for name, cam in estimate["cameras"].items()}
    return {**estimate, "cameras": cameras}
