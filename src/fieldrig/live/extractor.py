"""The streaming extractor: radius and velocity per camera and sector while the wave runs.

It is measure's chain cut to what can run on packets as they arrive. Built from
the same parts: measure's polar lookup tables (d, sector per pixel) and Eq. 12-14
radius along each sector (``PolarMap.radius_along``), measure's robust Psi fit.
Per camera and sector a d-t histogram accumulates each pixel's first event after
the flash, as offline (numba kernel); after each packet (at most every
``REFIT_PERIOD_S``) each sector's front is taken as the leading edge of activity per
time column and turned into r(t) (kernel ``advance_fronts``); a line through its newest
points gives the live radius and velocity, and at the end of the shot a Psi fit per
sector and measure's local fit give the velocity at 4, 6 and 8 m.

The difference from the offline pass is stated, not hidden: offline, the adaptive
ROI and the slope-iterative search (Eq. 5-11) need the whole d-t diagram, so the
live path uses the leading edge instead, which sits up to a band width ahead of the
front's densest events; the shot summary lists live and offline velocities at the
same distances and their difference. The extractor may thin and skip work: behind,
it reads a sample of each packet (:class:`Thinning`), and its bus queue is bounded in
events and in age (``RigSettings.live_max_age_s``: a live view wants the newest data,
not a backlog); every event passed over or skipped is counted.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from statistics import median
from typing import TYPE_CHECKING, Any

import numpy as np

from fieldrig.events import EVENT_DTYPE, Packet
from fieldrig.live._kernels import accumulate_dt, advance_fronts, time_cuts
from fieldrig.live.bus import BusClosed, Delivery
from fieldrig.live.ring import PreTriggerRing
from fieldrig.live.shot import ShotState, ShotWindow

if TYPE_CHECKING:
    from fieldrig.live.rig import LiveRig

log = logging.getLogger(__name__)

D_BIN_PX = 2.0
T_BIN_US = 200
MIN_CELL_EVENTS = 4
MIN_CELL_SAMPLES = 2
"""Thinned, a leading edge needs at least this many pixels read in its bin: each weighs
``keep_every``, and one would let a lone noise pixel pass for the front."""
EDGE_FRACTION = 0.2
MIN_POINTS = 8
"""Fewest leading-edge points (time columns) before a sector gets a fit."""
FIT_MIN_RADIUS_M = 2.0
"""Below this the front is inside the products cloud: not fitted (offline starts at 3 m)."""
PSI_DEGREE = 3
RECENT_POINTS = 10
"""Leading-edge points (2 ms) of the local line that gives the current velocity."""
MAX_PLAUSIBLE_MPS = 3000.0
EXIT_MARGIN_BINS = 3
"""A sector's front this close (d bins) to the end of its view has left it: beyond, the
leading edge would be the frame border or the products cloud, not the front."""
BEHIND_BINS = 4
"""A leading-edge point this far (d bins) behind the front already reached is not the front."""
FLOOR_POINTS = 5
"""The radius reached is the running maximum of the median of this many newest points
(one noise point ahead of the front cannot raise it)."""
STALL_COLUMNS = 10
"""A sector without a new front point for this many time bins (2 ms) is stalled."""
SLICE_US = 1000
"""Packets are accumulated in slices of this span (a multiple of ``T_BIN_US``, so a slice
ends on complete columns): a catch-up packet of 20 ms does not hold back the estimate
of its first millisecond."""
RING_COLUMNS = 256
"""Time columns (51 ms) of the d-t histogram kept at once: a column is taken into the
fronts once the camera has passed it, and its row reused; a long shot window costs no
more memory than a short one."""
REFIT_PERIOD_S = 0.01
"""An estimate follows each packet, but at most this often, behind or not (one refit of a
camera costs about 0.3 ms; refitting every 20 ms while behind raised the simulated
shot's latency p99 by a few ms and saved nothing measurable)."""
THIN_BLOCK = 64
"""Thinned, the extractor reads runs of this many events (a cache line holds four) and
passes over the runs between them."""
LATENCY_SAMPLES = 20_000
DISTANCES_M = (4.0, 6.0, 8.0)
"""Where the summary compares live and offline velocity (``fieldrig analyze``'s default)."""


class _CameraTables:
    """What the extractor needs of measure's PolarMap for one camera.

    ``cells[y, x]`` is the pixel's histogram column, ``sector * n_d + distance bin``, or
    the dtype's maximum outside every sector: a pixel's first event costs one lookup in
    a table of 2 bytes per pixel (4 where the columns need it).
    """

    def __init__(self, polar: Any, sector_count: int) -> None:
        self.polar = polar
        self.sector_count = sector_count
        inside = polar.sector >= 0
        self.n_d = int(np.ceil(float(polar.distance_px[inside].max(initial=0.0)) / D_BIN_PX)) + 1
        kd = (polar.distance_px / D_BIN_PX).astype(np.int64)
        dtype = np.uint16 if sector_count * self.n_d < np.iinfo(np.uint16).max else np.uint32
        self.cells = np.ascontiguousarray(np.where(inside, polar.sector.astype(np.int64) * self.n_d + kd,
                                                   np.iinfo(dtype).max).astype(dtype))
        self.radius_of_bin = np.ascontiguousarray(np.stack(
            [polar.radius_along(s, (np.arange(self.n_d) + 0.5) * D_BIN_PX)
             for s in range(sector_count)]).astype(np.float64))
        """Eq. 12-14 radius (m) at each distance bin's centre, per sector."""
        self.exit_bin = np.array([int(polar.visible_extent_px(s) // D_BIN_PX) - EXIT_MARGIN_BINS
                                  for s in range(sector_count)], np.int64)


class Thinning:
    """How much of the stream the extractor reads: all of it while it keeps up.

    A blast is a burst of several times what one core can take (ADR 0004). Skipping
    whole packets would leave holes in time, and a hole at the wrong moment loses the
    velocity at a distance; reading a sample of every packet keeps each time column's
    leading edge, with counts that are noisier but still estimate the full ones. The
    share is set from how long the slice about to be read has waited since it arrived:
    past a third of the age bound with more waiting, half as much is read (down to
    1 / ``max_keep_every``); under an eighth, twice as much, up to everything.
    """

    def __init__(self, max_age_ns: int, max_keep_every: int) -> None:
        self.keep_every = 1
        self.max_keep_every = max_keep_every
        self.behind_ns = max_age_ns // 3
        self.caught_up_ns = max_age_ns // 8

    def update(self, waited_ns: int, more_waiting: bool) -> int:
        if waited_ns > self.behind_ns and more_waiting:
            self.keep_every = min(self.max_keep_every, self.keep_every * 2)
        elif waited_ns < self.caught_up_ns:
            self.keep_every = max(1, self.keep_every // 2)
        return self.keep_every


class FrontState:
    WAITING = "waiting"
    """No leading edge beyond the products cloud yet."""
    TRACKING = "tracking"
    STALLED = "stalled"
    """No new front point for ``STALL_COLUMNS`` time bins."""
    LEFT_VIEW = "left_view"
    """The front reached the end of the sector's view (frame border or horizon)."""


class _CameraFronts:
    """Every sector's front of one camera as it grows: the leading-edge points accepted
    as the front, at most one per time column (kernel ``advance_fronts``).

    A front only grows. Points behind the radius already reached (the products
    cloud once the front has passed, a reflection) are rejected, and once the edge
    reaches the end of the sector's view the sector stops: its last estimate stands.
    The radius reached (``floor_bin``, that points may fall behind by at most
    BEHIND_BINS) is the running maximum of the median of the newest FLOOR_POINTS points.
    """

    def __init__(self, sector_count: int, n_t: int) -> None:
        self.bins = np.zeros((sector_count, n_t), np.int64)
        self.t = np.zeros((sector_count, n_t))
        """Per sector, the points' times (us, master), ``count`` of them."""
        self.r = np.zeros((sector_count, n_t))
        self.count = np.zeros(sector_count, np.int64)
        self.floor_bin = np.full(sector_count, -1, np.int64)
        self.left = np.zeros(sector_count, np.bool_)
        self.last_column = np.full(sector_count, -1, np.int64)
        self.estimate = np.zeros((sector_count, 4))
        """Per sector, the newest plausible line through its recent points:
        radius (m), speed (m/s), time (us), points."""
        self.has_estimate = np.zeros(sector_count, np.bool_)

    def advance(self, tab: _CameraTables, track: _ShotTrack, name: str, done: int, n_t: int) -> None:
        """Take the camera's new complete time columns ``done`` to ``n_t``."""
        advance_fronts(track.hist[name], track.peak[name], track.outer[name],
                       track.column_weight[name], done, n_t - done, tab.n_d, tab.radius_of_bin,
                       tab.exit_bin, float(track.start_us), float(T_BIN_US), MIN_CELL_EVENTS,
                       MIN_CELL_SAMPLES, EDGE_FRACTION, BEHIND_BINS, FLOOR_POINTS,
                       FIT_MIN_RADIUS_M, RECENT_POINTS, MIN_POINTS, MAX_PLAUSIBLE_MPS,
                       self.bins, self.t, self.r, self.count, self.floor_bin, self.left,
                       self.last_column, self.estimate, self.has_estimate)

    def states(self, columns_done: int) -> list[str]:
        stalled = (columns_done - 1 - self.last_column > STALL_COLUMNS).tolist()
        return [FrontState.LEFT_VIEW if left else FrontState.WAITING if not n else
                FrontState.STALLED if late else FrontState.TRACKING
                for left, n, late in zip(self.left.tolist(), self.count.tolist(), stalled,
                                         strict=True)]


class _ShotTrack:
    """The histograms and latest fits of one shot.

    Made when the shot is armed, so that allocating and first touching its tens of MB
    happens then and not at the flash, when the extractor is furthest behind; the fire
    time comes with :meth:`begin`.
    """

    def __init__(self, shot_id: str, n_t: int, tables: dict[str, _CameraTables]) -> None:
        self.shot_id = shot_id
        self.fire_us = self.start_us = 0
        self.n_t = n_t
        ring = min(n_t, RING_COLUMNS)
        self.hist = {name: np.empty((ring, tab.sector_count * tab.n_d), np.uint16)
                     for name, tab in tables.items()}
        """Per camera, the d-t histograms of every sector: a ring of time columns."""
        for hist in self.hist.values():
            hist.fill(0)  # written now: np.zeros would leave the pages to be faulted in later
        self.peak = {name: np.zeros((ring, tab.sector_count), np.uint16) for name, tab in tables.items()}
        """Per camera, time column and sector: the column's largest count."""
        self.outer = {name: np.full((ring, tab.sector_count), -1, np.int32)
                      for name, tab in tables.items()}
        """Per camera, time column and sector: the column's outermost non-empty distance bin."""
        self.column_weight = {name: np.zeros(ring, np.uint16) for name in tables}
        """Per camera and time column: the largest weight of a pixel counted in it."""
        self.seen = {name: np.zeros((tab.cells.shape[0], -(-tab.cells.shape[1] // 64)), np.uint64)
                     for name, tab in tables.items()}
        """Per camera, a bit per pixel: its first event since the flash is counted."""
        self.fronts = {name: _CameraFronts(tab.sector_count, n_t) for name, tab in tables.items()}
        self.last_valid: dict[str, dict[str, Any]] = {}
        """Per camera, the newest estimate made from tracking sectors (held once none is)."""
        self.columns_done = dict.fromkeys(tables, 0)
        self.newest_us = dict.fromkeys(tables, 0)
        self.events = dict.fromkeys(tables, 0)
        self.thinned = dict.fromkeys(tables, 0)
        """Per camera, events inside the shot's window that thinning passed over."""
        self.keep_every_max = 1
        self.estimate: dict[str, Any] | None = None
        self.cameras: dict[str, dict[str, Any]] = {}
        """Each camera's newest estimate; a refit redoes only the cameras with new data."""
        self.dirty = False
        self.dirty_cameras: set[str] = set()

    def begin(self, fire_us: int, start_us: int) -> None:
        """The fire: events from ``start_us`` (after the flash) on are the shot's."""
        self.fire_us, self.start_us = fire_us, start_us
        self.newest_us = dict.fromkeys(self.hist, start_us)


def _columns(window: ShotWindow) -> int:
    """Time columns of a shot's d-t histograms: its post-trigger window."""
    return max(1, int(window.post_trigger_ms * 1000) // T_BIN_US + 1)


def _event_percentile(samples: np.ndarray, q: float) -> float | None:
    """Percentile over events of ``samples`` rows (latency, events): a slice of a million
    events weighs a million times one of a single event."""
    if not len(samples):
        return None
    order = np.argsort(samples[:, 0])
    cumulative = np.cumsum(samples[order, 1])
    return float(samples[order[np.searchsorted(cumulative, q / 100 * cumulative[-1])], 0])


class LiveExtractor:
    """A bus consumer in its own thread; :meth:`latest` is what the HTTP stream shows."""

    def __init__(self, rig: LiveRig, queue_events: int | None = None,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        """``clock_ns`` tells how long a packet has waited since the bus took it (the
        bus's clock); tests that drive :meth:`_consume` fix it."""
        from fieldrig.measure.config import MeasureConfig
        from fieldrig.measure.polar import PolarMap

        self.rig = rig
        self._clock_ns = clock_ns
        self.config = MeasureConfig()
        self.subscription = rig.bus.subscribe(
            "live", queue_events or rig.settings.live_queue_events, lossless=False,
            max_age_s=rig.settings.live_max_age_s)
        self.tables = {cam.name: _CameraTables(PolarMap.build(rig.station, cam, self.config),
                                               self.config.sector_count)
                       for cam in rig.station.camera}
        self._track: _ShotTrack | None = None
        self._armed: _ShotTrack | None = None
        """The armed shot's track, made before its fire."""
        self._held: PreTriggerRing[Delivery] | None = None
        """While armed, the newest packets (``ring_margin_ms``), for when the fire is
        known."""
        self._finished: dict[str, dict[str, Any]] = {}
        self._started: set[str] = set()
        self._synced_ns = 0
        self._lock = threading.Lock()
        self._latest: dict[str, Any] | None = None
        self._pending: list[tuple[int, int]] = []
        """(arrival ns, events) of slices accumulated since the last published estimate."""
        self._latency: deque[tuple[float, int]] = deque(maxlen=LATENCY_SAMPLES)
        self._skipped_in_shot: dict[str, int] = {}
        """Per shot, the events of its window (after the flash) that the queue skipped."""
        self.subscription.on_drop = self._count_skipped
        self._skipped_partial = 0
        """Events of packets this thread stopped on part-way (too old by then)."""
        self._skipped_partial_by_camera: dict[str, int] = {}
        self.thinning = Thinning(int(rig.settings.live_max_age_s * 1e9),
                                 rig.settings.live_max_keep_every)
        self._thinned = 0
        """Events passed over by thinning, since start."""
        self._last_fit = 0.0
        self.fits = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-extractor", daemon=True)
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load from cache) the kernels before any shot can be armed."""
        # Through the shot's own code, so the array layouts are the shot's: a field of one
        # event is contiguous, of two strided, as in a packet.
        track = _ShotTrack("warm-up", 2, self.tables)
        track.begin(0, 0)
        name = next(iter(self.tables))
        events = np.zeros(2, EVENT_DTYPE)
        self._accumulate(track, name, events[:1], keep_every=1)  # a one-event slice: contiguous
        self._accumulate(track, name, events, keep_every=1)
        track.newest_us[name] = T_BIN_US
        self._camera_estimate(track, name)
        time_cuts(events["t"], np.zeros(1, np.int64))
        # measure's fit kernels too: compiled mid-shot on a cold cache they stalled a first shot.
        from fieldrig.measure.fit import robust_polyfit
        from fieldrig.measure.fit import velocity_at as local_velocity

        t = np.linspace(0.0, 20_000.0, 64)
        r = 2.0 + 4e-4 * t
        psi, _ = robust_polyfit(t, r, PSI_DEGREE, self.config.outlier_sigma)
        local_velocity(psi, t, r, 6.0, self.config.local_degree, self.config.local_half_width_m,
                       self.config.outlier_sigma)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.subscription.close()
        self._thread.join(5.0)

    def _count_skipped(self, packet: Any) -> None:
        """(On a drop, in the producer's or this thread) count the packet's events inside the
        current shot's window, from the machine's fire time: the extractor may not have
        seen the fire yet."""
        machine = self.rig.machine
        with machine.lock:
            shot_id, fire, window = machine.shot_id, machine.fire_time_us, machine.window
        if shot_id is None or fire is None or window is None:
            return
        t = packet.events["t"]
        lo, hi = time_cuts(t, np.array([fire + self.config.flash_skip_us,
                                        fire + int(window.post_trigger_ms * 1000)])).tolist()
        if hi > lo:
            with self._lock:
                self._skipped_in_shot[shot_id] = self._skipped_in_shot.get(shot_id, 0) + hi - lo

    # --- the loop -------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                delivery = self.subscription.get(0.01)
            except BusClosed:
                return
            self._sync_shot()
            if delivery is not None:
                self._consume(delivery)
            else:  # idle: publish what the last packets added (held back by REFIT_PERIOD_S)
                self._refit()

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
            with self._lock:
                skipped = self._skipped_in_shot.pop(track.shot_id, 0)
            self._finished[track.shot_id] = {**self._shot_result(track), "skipped_events": skipped}
            self._track = None
        if state == ShotState.ARMED and window is not None and \
                (self._armed is None or self._armed.shot_id != shot_id):
            assert shot_id is not None
            self._armed = _ShotTrack(shot_id, _columns(window), self.tables)
            self._held = PreTriggerRing(int(self.rig.settings.ring_margin_ms * 1000),
                                        packet_of=lambda delivery: delivery.packet)
        elif state == ShotState.IDLE:
            self._armed = self._held = None
        if self._track is None and fire is not None and state in (ShotState.TRIGGERED,
                                                                   ShotState.RECORDING):
            assert shot_id is not None and window is not None
            armed = self._armed if self._armed is not None and self._armed.shot_id == shot_id \
                else _ShotTrack(shot_id, _columns(window), self.tables)  # the arm went by unseen
            self._track, self._armed = armed, None
            self._track.begin(fire, fire + self.config.flash_skip_us)
            self._started.add(shot_id)
            with self._lock:  # latency is reported per shot
                self._latency.clear()
            self._pending = []
            # The fire is known some time after the cameras streamed past it: take what
            # came meanwhile (without it, the first milliseconds of the front were lost,
            # uncounted, whenever the notice was late).
            held, self._held = self._held, None
            for deliveries in (held.since(fire) if held is not None else {}).values():
                for delivery in deliveries:
                    self._consume(delivery)

    def _consume(self, delivery: Delivery) -> None:
        track, packet = self._track, delivery.packet
        if track is None or packet.camera not in track.hist:
            if self._held is not None:  # armed: the fire may already be behind this packet
                self._held.push(delivery)
            return
        events, name = packet.events, packet.camera
        t = events["t"]
        # Slice ends on the SLICE_US grid (events are time-sorted), the last one at the packet's end.
        first = (int(t[0]) // SLICE_US + 1) * SLICE_US if len(t) else packet.t_end
        ends = [*range(first, packet.t_end, SLICE_US), packet.t_end]
        # (np.searchsorted would first copy the strided time field of the whole packet.)
        cuts = [*time_cuts(t, np.array(ends[:-1], np.int64)).tolist(), len(t)]
        start = 0
        max_age_ns = self.subscription.max_age_ns
        for end, cut in zip(ends, cuts, strict=True):
            waited_ns = self._clock_ns() - delivery.arrived_ns
            more_waiting = self.subscription.queued() > 0
            if max_age_ns is not None and start < len(t) and more_waiting and waited_ns > max_age_ns:
                # Starved mid-packet (a burst, a busy CPU) even thinned: newer packets wait;
                # skip to them.
                self._skip_rest(packet, start)
                track.newest_us[name] = max(track.newest_us[name], packet.t_end)
                break
            if cut > start:
                if (end - track.start_us) // T_BIN_US - track.columns_done[name] >= \
                        len(track.hist[name]) - 1:
                    self._advance(track, name)  # before the slice reuses rows not taken yet
                self._accumulate(track, name, events[start:cut],
                                 self.thinning.update(waited_ns, more_waiting))
                self._pending.append((delivery.arrived_ns, cut - start))
            start = cut
            track.newest_us[name] = max(track.newest_us[name], end)
            track.dirty = True
            track.dirty_cameras.add(name)
            if time.monotonic() - self._last_fit >= REFIT_PERIOD_S:
                self._refit()

    def _accumulate(self, track: _ShotTrack, name: str, events: np.ndarray, keep_every: int) -> None:
        tab = self.tables[name]
        added, passed_over = accumulate_dt(
            track.hist[name], track.peak[name], track.outer[name], track.column_weight[name],
            track.seen[name], tab.cells, events["x"], events["y"], events["t"],
            np.int64(track.start_us), np.int64(T_BIN_US), np.int64(track.n_t), np.int64(tab.n_d),
            np.int64(keep_every), np.int64(THIN_BLOCK))
        track.events[name] += added
        track.thinned[name] += passed_over
        track.keep_every_max = max(track.keep_every_max, keep_every)
        self._thinned += passed_over

    def _skip_rest(self, packet: Packet, start: int) -> None:
        rest = Packet(packet.camera, packet.events[start:], packet.triggers[:0], packet.t_start,
                      packet.t_end, packet.status)
        n = len(rest.events)
        with self._lock:
            self._skipped_partial += n
            self._skipped_partial_by_camera[packet.camera] = \
                self._skipped_partial_by_camera.get(packet.camera, 0) + n
        self._count_skipped(rest)

    # --- fits -------------------------------------------------------------------------
    def _advance(self, track: _ShotTrack, name: str) -> None:
        """Grow the camera's fronts up to its newest complete time column (a column is
        final once the camera has passed it)."""
        n_t = int(min(track.n_t, max(0, track.newest_us[name] - track.start_us) // T_BIN_US))
        done = track.columns_done[name]
        if n_t > done:
            track.fronts[name].advance(self.tables[name], track, name, done, n_t)
            track.columns_done[name] = n_t

    def _camera_estimate(self, track: _ShotTrack, name: str) -> dict[str, Any]:
        tab, fronts = self.tables[name], track.fronts[name]
        self._advance(track, name)
        states = fronts.states(track.columns_done[name])
        sectors = [{"sector": s, "alpha_deg": float(tab.polar.sector_centres_deg[s]), "r_m": r_m,
                    "v_mps": v_mps, "t_us": t_us, "points": int(points), "state": states[s]}
                   for s in np.flatnonzero(fronts.has_estimate).tolist()
                   for r_m, v_mps, t_us, points in [fronts.estimate[s].tolist()]]
        tracking = [x for x in sectors if x["state"] == FrontState.TRACKING]
        if tracking:
            # (statistics.median: a tenth of np.median's cost on a few dozen values)
            track.last_valid[name] = {
                "radius_m": float(median([x["r_m"] for x in tracking])),
                "velocity_mps": float(median([x["v_mps"] for x in tracking])),
                "estimate_t_after_fire_ms": (float(median([x["t_us"] for x in tracking]))
                                             - track.fire_us) / 1000}
            front_state = FrontState.TRACKING
        elif FrontState.LEFT_VIEW in states:
            front_state = FrontState.LEFT_VIEW
        elif FrontState.STALLED in states:
            front_state = FrontState.STALLED
        else:
            front_state = FrontState.WAITING
        held = track.last_valid.get(name, {"radius_m": None, "velocity_mps": None,
                                           "estimate_t_after_fire_ms": None})
        return {**held, "front": front_state, "events": track.events[name],
                "t_after_fire_ms": (track.newest_us[name] - track.fire_us) / 1000,
                "sectors_left_view": states.count(FrontState.LEFT_VIEW), "sectors": sectors}

    def _refit(self, force: bool = False) -> None:
        track = self._track
        if track is None or not (track.dirty or force):
            return
        self._last_fit = time.monotonic()
        for name in track.hist if force else track.dirty_cameras:
            track.cameras[name] = self._camera_estimate(track, name)
        track.dirty_cameras.clear()
        cameras = dict(track.cameras)
        estimate = {"shot_id": track.shot_id, "fire_time_us": track.fire_us, "cameras": cameras,
                    "fit": self.fits + 1}
        track.estimate = estimate
        track.dirty = False
        self.fits += 1
        now = time.monotonic_ns()
        with self._lock:
            self._latest = estimate
            self._latency.extend(((now - arrived) / 1e9, n) for arrived, n in self._pending)
        self._pending = []

    def _shot_result(self, track: _ShotTrack) -> dict[str, Any]:
        """Velocity at the comparison distances: Psi and measure's local fit per sector."""
        from fieldrig.measure.fit import robust_polyfit
        from fieldrig.measure.fit import velocity_at as local_velocity

        config = self.config
        fronts: dict[str, list[tuple]] = {}
        for name in track.hist:
            fronts[name] = []
            sector_fronts = track.fronts[name]
            for s, n in enumerate(sector_fronts.count.tolist()):
                if n >= MIN_POINTS:
                    t, r = sector_fronts.t[s, :n].copy(), sector_fronts.r[s, :n].copy()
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
                "thinned_events": sum(track.thinned.values()),
                "thinned_by_camera": dict(track.thinned), "keep_every_max": track.keep_every_max,
                "method": "leading edge of the per-sector d-t histogram "
                          f"({D_BIN_PX:g} px x {T_BIN_US} us); velocity at a distance from Psi "
                          f"(degree {PSI_DEGREE}) and measure's local fit"}

    # --- what others read -------------------------------------------------------------
    def latest(self) -> dict[str, Any] | None:
        with self._lock:
            return self._latest

    def reading(self) -> dict[str, int]:
        """How much of the stream the extractor reads now (cheap: for every live update)."""
        sub = self.subscription.stats()
        with self._lock:
            skipped = sub.dropped_events + self._skipped_partial
        return {"keep_every": self.thinning.keep_every, "thinned_events": self._thinned,
                "skipped_events": skipped}

    def stats(self) -> dict[str, Any]:
        """:meth:`reading`, and skips per camera, queue depth and latency percentiles."""
        with self._lock:
            samples = np.array(self._latency, float).reshape(-1, 2)
            partial_by_camera = dict(self._skipped_partial_by_camera)
        sub = self.subscription.stats()
        by_camera = dict(sub.dropped_by_camera)
        for camera, n in partial_by_camera.items():
            by_camera[camera] = by_camera.get(camera, 0) + n
        return {"fits": self.fits, **self.reading(),
                "skipped_by_camera": by_camera, "queued_events": sub.queued_events,
                "latency_p50_s": _event_percentile(samples, 50),
                "latency_p99_s": _event_percentile(samples, 99),
                "latency_samples": len(samples)}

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
            result = {**result, **{k: v for k, v in self.stats().items() if k.startswith("latency")}}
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

