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
import os
import threading
import time
from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np

from fieldrig.events import EVENT_DTYPE, Packet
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
EXTRACTOR_NICE = 10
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
        self.hist = {name: np.zeros((n_t, tab.sector_count * tab.n_d), np.uint16)
                     for name, tab in tables.items()}
        self.edges = {name: np.full((tab.sector_count, n_t), -1, np.int64) for name, tab in tables.items()}
        self.columns_done = dict.fromkeys(tables, 0)
        self.newest_us = dict.fromkeys(tables, start_us)
        self.events = dict.fromkeys(tables, 0)
        self.estimate: dict[str, Any] | None = None
        self.dirty = False


def _lower_priority() -> None:
    """Nice this thread (Linux): when the CPU is short the recorder goes first, and the
    extractor, which may skip, falls behind and skips."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), EXTRACTOR_NICE)
    except (AttributeError, OSError) as error:  # not Linux, or not permitted
        log.debug("live extractor keeps its priority: %s", error)


class LiveExtractor:
    """A bus consumer in its own thread; :meth:`latest` is what the HTTP stream shows."""

    def __init__(self, rig: LiveRig, refit_hz: float = 40.0, queue_events: int | None = None) -> None:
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
        self._started: set[str] = set()
        self._synced_ns = 0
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
        # The same array layouts as in a shot (fields of packets, sector blocks of the histogram).
        events = np.zeros(1, EVENT_DTYPE)
        tab = next(iter(self.tables.values()))
        accumulate_dt(np.zeros((1, 1), np.uint16), events["x"], events["y"], events["t"],
                      tab.cell_lut, np.int64(1), np.int64(T_BIN_US))
        leading_edge(np.zeros((2, 4), np.uint16)[:, 0:2], 2, MIN_CELL_EVENTS, EDGE_FRACTION)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.subscription.close()
        self._thread.join(5.0)

    # --- the loop -------------------------------------------------------------------
    def _run(self) -> None:
        _lower_priority()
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
        self._synced_ns = time.monotonic_ns()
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
            self._started.add(shot_id)
            with self._lock:  # latency is reported per shot
                self._latency_s.clear()
            self._pending_ns = []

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
    def _edges(self, track: _ShotTrack, name: str) -> int:
        """Bring the camera's leading edges up to its newest complete time column; their count."""
        tab = self.tables[name]
        n_t = int(min(track.n_t, max(0, track.newest_us[name] - track.start_us) // T_BIN_US))
        done = track.columns_done[name]
        if n_t > done:
            hist, edges = track.hist[name], track.edges[name]
            for s in range(tab.sector_count):
                # Only the new columns: a column is final once the camera has passed it.
                block = hist[done:n_t, s * tab.n_d:(s + 1) * tab.n_d]
                edges[s, done:n_t] = leading_edge(block, n_t - done, MIN_CELL_EVENTS, EDGE_FRACTION)
            track.columns_done[name] = n_t
        return n_t

    def _front(self, track: _ShotTrack, name: str, s: int, n_t: int) -> tuple[np.ndarray, np.ndarray]:
        """A sector's leading edge as (t_us, r_m), outside the products cloud."""
        edge = track.edges[name][s, :n_t]
        cols = np.flatnonzero(edge >= 0)
        r = self.tables[name].radius_of_bin[s][edge[cols]]
        keep = r >= FIT_MIN_RADIUS_M
        return track.start_us + (cols[keep] + 0.5) * T_BIN_US, r[keep]

    def _refit(self, force: bool = False) -> None:
        self._last_fit = time.monotonic()
        track = self._track
        if track is None or not (track.dirty or force):
            return
        cameras: dict[str, Any] = {}
        for name in track.hist:
            tab = self.tables[name]
            n_t = self._edges(track, name)
            sectors = []
            for s in range(tab.sector_count):
                t, r = self._front(track, name, s, n_t)
                if t.size < MIN_POINTS:
                    continue
                # Now: a line through the newest points gives the front's current speed.
                slope, intercept = np.polyfit(t[-RECENT_POINTS:], r[-RECENT_POINTS:], 1)
                t_now = float(t[-1])
                v_now = float(slope * 1e6)
                if not (0.0 < v_now < MAX_PLAUSIBLE_MPS):
                    continue  # a sector whose edge is noise or a reflection
                sectors.append({"sector": s, "alpha_deg": float(tab.polar.sector_centres_deg[s]),
                                "r_m": float(slope * t_now + intercept), "v_mps": v_now,
                                "t_us": t_now, "points": int(t.size)})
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
            self._latest = estimate
            self._latency_s.extend((now - t) / 1e9 for t in self._pending_ns)
        self._pending_ns = []

    def _shot_result(self, track: _ShotTrack) -> dict[str, Any]:
        """Velocity at the comparison distances: Psi and measure's local fit per sector."""
        from fieldrig.measure.fit import robust_polyfit
        from fieldrig.measure.fit import velocity_at as local_velocity

        config = self.config
        fronts: dict[str, list[tuple]] = {}
        for name in track.hist:
            n_t = self._edges(track, name)
            fronts[name] = []
            for s in range(self.tables[name].sector_count):
                t, r = self._front(track, name, s, n_t)
                if t.size >= MIN_POINTS:
                    psi, _ = robust_polyfit(t, r, PSI_DEGREE, config.outlier_sigma)
                    fronts[name].append((psi, t, r))
        velocity_at = []
        for distance in DISTANCES_M:
            per_camera = {}
            every: list[float] = []
            for name, sectors in fronts.items():
                values = [found[0] for psi, t, r in sectors
                          if (found := local_velocity(psi, t, r, distance, config.local_degree,
                                                      config.local_half_width_m,
                                                      config.outlier_sigma)) is not None
                          and 0.0 < found[0] < MAX_PLAUSIBLE_MPS]
                if values:
                    per_camera[name] = float(np.median(values))
                    every.extend(values)
            # As offline: the median over every sector and view that reaches the distance.
            velocity_at.append({"distance_m": distance, "per_camera": per_camera, "count": len(every),
                                "velocity_mps": float(np.median(every)) if every else None})
        return {"estimate": track.estimate, "velocity_at": velocity_at, "events": dict(track.events),
                "method": "leading edge of the per-sector d-t histogram "
                          f"({D_BIN_PX:g} px x {T_BIN_US} us); velocity at a distance from Psi "
                          f"(degree {PSI_DEGREE}) and measure's local fit"}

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

    def shot_summary(self, shot_id: str, timeout_s: float = 30.0) -> dict[str, Any] | None:
        """The live side of a finished shot (waits for the extractor to catch up)."""
        asked_ns = time.monotonic_ns()
        deadline = time.monotonic() + timeout_s
        while shot_id not in self._finished and time.monotonic() < deadline:
            if shot_id not in self._started and self._synced_ns > asked_ns:
                return None  # the shot ended before the extractor saw it triggered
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

