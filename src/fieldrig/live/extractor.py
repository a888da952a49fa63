"""The streaming extractor: measure's own chain, run on the shot as it arrives.

Per camera, each in-sector pixel's first event after the flash is gathered packet by
packet (kernel ``collect_first_events``: the census of measure's ``pixel_census`` with
``first_events_per_pixel = 1``). At most every ``CHAIN_PERIOD_S`` while the shot runs,
and once more when its window closes, the census so far goes through the offline
chain's code with the offline pass's :class:`~fieldrig.measure.config.MeasureConfig`
(the station file's ``[measure]``): ``measure.extract.extract_first_events`` (the ROI of Eq. 5-7,
the slope-iterative search of Eq. 8-11) and ``measure.analysis.sector_psi`` (Psi) give
every sector's r(t) so far; at the close ``measure.analysis.fit_camera`` and
``combine_cameras`` give velocity per distance with the Eq. 21 bounds and the charge,
the offline result's own models.

Where the live pass must differ, the difference is a parameter of that code and shows
in its output:

- while the front runs, the outer monitoring window sits where the front has surely
  passed: at ``REACH_FRACTION`` of the nominal charge's radius at the newest time
  (``outer_window_m`` per camera); at the close it is the configured one;
- the extractor reads a sample of each packet (:class:`Thinning`, ``keep_every``,
  ``thinned_events``) while behind, while the recorder's rings fill
  (``RECORDING_BEHIND_FILL``: the recording comes first), and for a camera whose census
  has stopped growing (``CENSUS_IDLE_GROWTH``: its pixels have fired, as once the front
  has crossed the view); what it passed over is read again in full at the close
  (``revisited_events``), so the shot's result is that of reading everything, as far as
  ``RigSettings.live_max_revisit_events`` allows holding them (``not_revisited_events``
  past it). Packets older than ``RigSettings.live_max_age_s``
  are skipped (``skipped_events``): those are lost to the live pass;
- hot pixels are counted over the pre-trigger data held since the arm (offline: over
  the whole recording); the flash is taken at the fire (offline: found in the rate).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from statistics import median
from typing import TYPE_CHECKING, Any

import numpy as np

from fieldrig import physics
from fieldrig.events import EVENT_DTYPE, Packet, empty_triggers
from fieldrig.live._kernels import (
    binned_track,
    collect_first_events,
    count_pixel_events,
    revisit_first_events,
    time_cuts,
)
from fieldrig.live.bus import BusClosed, Delivery, PacketBus
from fieldrig.live.estimates import (
    CameraEstimate,
    ExtractorReading,
    LiveEstimate,
    LiveTracks,
    SectorTrack,
)
from fieldrig.live.process import fault_in
from fieldrig.live.ring import PreTriggerRing
from fieldrig.live.shot import ShotMachine, ShotState, ShotWindow

if TYPE_CHECKING:
    from fieldrig.live.rig import RigSettings
    from fieldrig.measure.config import MeasureConfig
    from fieldrig.measure.polar import PolarMap
    from fieldrig.station import Station

log = logging.getLogger(__name__)

CHAIN_PERIOD_S = 0.02
"""While a shot runs, the chain is rerun on the census at most this often."""
PUBLISH_PERIOD_S = 0.005
"""Estimates whose input has not changed are published at most this often (the slices
taken meanwhile are in them: their latency is measured to there)."""
REACH_FRACTION = 0.7
"""While the front runs, the outer monitoring window is placed at this fraction of the
nominal charge's radius at the newest time: behind the front for any charge above a
third of the nominal (radius scales with its cube root), so the window has seen the
front pass."""
RECHAIN_OUTER_M = 0.25
"""With no new first events, the chain runs again once the outer window has moved this
far (about a millisecond of the front's travel at the charge's nominal speed)."""
TRACK_BIN_US = 250
"""The r(t) track streamed per sector: the median of its front points per bin this long."""
SLICE_US = 1000
"""Packets are taken in slices of this span: a catch-up packet of 20 ms does not hold
back the estimate of its first millisecond, and the thinning follows the backlog."""
THIN_BLOCK = 64
"""Thinned, the extractor reads runs of this many events and passes over the runs between."""
LATENCY_SAMPLES = 20_000
KEEP_SHOTS = 20
"""Finished shots whose live result stays at hand (the summary has it for good)."""
DISTANCES_M = (4.0, 6.0, 8.0)
"""Where the shot's live result gives velocity (``fieldrig analyze``'s default)."""


RECORDING_BEHIND_FILL = 0.05
"""While the recorder's rings are fuller than this (5 % of 1 GiB: about 60 ms at 3 x 20 M
events/s), the extractor reads thinned whatever its own queue: the recording comes first,
and on 2 cores the CPU the extractor saves is the recorder's."""
FILL_LOOKUP_PERIOD_S = 0.005
"""How often the extractor looks up how full the recorder's rings are."""
THIN_BEHIND_S = 0.05
"""A slice that waited longer than this, with more waiting, halves what is read."""
THIN_CAUGHT_UP_S = 0.02
"""A slice that waited less than this doubles it (up to everything)."""
CENSUS_IDLE_GROWTH = 1e-3
"""A camera whose census gained fewer first events than this per event read (in a slice of
at least ``CENSUS_IDLE_MIN_READ`` events) is read at the sparsest share until a slice
gains more (per ``CENSUS_IDLE_MIN_READ`` events at least): its pixels have fired, and
reading every later event of theirs finds nothing."""
CENSUS_IDLE_MIN_READ = 1000
REVISIT_NICE = 10
"""The close's revisit runs on a thread of its own at this much lower priority (ADR 0017):
up to a second of a core, at a moment when the cameras go on streaming and the recorder
writes its last chunks; they come first. Its kernel holds no GIL, so the lower priority
cannot hold the camera threads behind it."""


def _lower_priority() -> None:
    """(A worker's initializer) lower the calling thread's priority by ``REVISIT_NICE``."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), REVISIT_NICE)
    except OSError as error:  # the revisit still runs, at the rig's priority
        log.warning("cannot lower the revisit thread's priority: %s", error)


class Thinning:
    """How much of the stream the extractor reads: all of it while it keeps up.

    A blast is a burst of several times what one core can take (ADR 0004). Skipping
    whole packets would leave holes in time; reading a sample of every packet keeps
    each pixel's first events along the whole front (a pixel fires several times as the
    front passes, so most pixels are still seen within microseconds of their first
    event). The share is set from how long the slice about to be read has waited since
    it arrived: past ``behind_s`` with more waiting, half as much is read (down to
    1 / ``max_keep_every``); under ``caught_up_s``, twice as much, up to everything.
    """

    def __init__(self, max_keep_every: int, behind_s: float = THIN_BEHIND_S,
                 caught_up_s: float = THIN_CAUGHT_UP_S) -> None:
        self.keep_every = 1
        self.max_keep_every = max_keep_every
        self.behind_ns = int(behind_s * 1e9)
        self.caught_up_ns = int(caught_up_s * 1e9)

    def update(self, waited_ns: int, more_waiting: bool, recording_behind: bool = False) -> int:
        """The share for the next slice; ``recording_behind``: the recorder needs the CPU,
        read less as if behind."""
        if recording_behind or (waited_ns > self.behind_ns and more_waiting):
            self.keep_every = min(self.max_keep_every, self.keep_every * 2)
        elif waited_ns < self.caught_up_ns:
            self.keep_every = max(1, self.keep_every // 2)
        return self.keep_every


class _RevisitStore:
    """Where the slices read thinned wait for the close's revisit: one buffer of the
    extractor's, its pages faulted in when it is made. (Holding the packets themselves kept
    their memory from being reused: every new packet then faulted in fresh pages in the
    camera threads, 300 k faults and 40-100 ms more behind schedule in a 30 s shot at 3 x 20
    M events/s.) Copying a slice in costs the extractor about a nanosecond an event."""

    def __init__(self, capacity_events: int) -> None:
        self._raw = np.empty(capacity_events, np.dtype((np.void, EVENT_DTYPE.itemsize)))
        fault_in(self._raw)
        self.used = 0

    def hold(self, events: np.ndarray) -> tuple[int, int] | None:
        """Copy ``events`` in; where they are ([start, stop) of :meth:`events`, valid until
        :meth:`clear`); None when full."""
        n = len(events)
        if self.used + n > len(self._raw):
            return None
        start = self.used
        self._raw[start:start + n] = np.ascontiguousarray(events).view(self._raw.dtype)
        self.used += n
        return start, self.used

    @property
    def capacity(self) -> int:
        return len(self._raw)

    def events(self) -> np.ndarray:
        """The buffer as events (only the spans :meth:`hold` gave hold any)."""
        return self._raw.view(EVENT_DTYPE)

    def clear(self) -> None:
        """The revisit is done: the buffer is free for the next shot."""
        self.used = 0


class _HeldCounts:
    """Per camera, events per pixel of what the held pre-trigger ring holds, kept as its
    packets come and go while armed: at the fire the hot pixels are then a comparison,
    not a pass over the held data (28 ms of CPU at the flash for 200 ms of it at 3 x 14 M
    events/s, 90 ms of wall time on a loaded machine, which every first slice waited)."""

    def __init__(self, polars: dict[str, PolarMap]) -> None:
        self.counts = {name: np.zeros(polar.sector.shape, np.int32) for name, polar in polars.items()}

    def clear(self) -> None:
        for counts in self.counts.values():
            counts.fill(0)

    def add(self, packet: Packet, step: int = 1) -> None:
        """Count the packet's events (``step`` -1: it left the ring)."""
        counts = self.counts.get(packet.camera)
        if counts is not None:
            count_pixel_events(counts, packet.events["x"], packet.events["y"], np.int32(step))

    def hot_before(self, name: str, held: list[Delivery], fire_us: int, hot_events: int
                   ) -> np.ndarray:
        """(height, width) bool: the pixels with more than ``hot_events`` held events before
        ``fire_us`` (``held``: the camera's held deliveries that reach past it)."""
        counts = self.counts[name].copy()
        for delivery in held:
            events = delivery.packet.events
            after = events[int(time_cuts(events["t"], np.array([fire_us], np.int64))[0]):]
            count_pixel_events(counts, after["x"], after["y"], np.int32(-1))
        return counts > hot_events


class _LatencySamples:
    """The newest rows of (latency s, of it the wait to be read s, events), one per
    published slice, kept in an array: the status reads them as a copy. (Kept as tuples,
    turning 20,000 of them into an array took 7 ms with the GIL at every status read.)"""

    def __init__(self, capacity: int) -> None:
        self._rows = np.zeros((capacity, 3))
        self._next = 0
        self._filled = 0

    def extend(self, rows: list[tuple[float, float, int]]) -> None:
        """Add ``rows``; past the capacity the oldest go."""
        if not rows:
            return
        capacity = len(self._rows)
        block = np.asarray(rows, float)[-capacity:]
        n = len(block)
        first = min(n, capacity - self._next)  # up to the end, the rest from the start
        self._rows[self._next:self._next + first] = block[:first]
        self._rows[:n - first] = block[first:]
        self._next = (self._next + n) % capacity
        self._filled = min(capacity, self._filled + n)

    def clear(self) -> None:
        self._next = self._filled = 0

    def array(self) -> np.ndarray:
        """A copy of the rows held (in no particular order)."""
        return self._rows[:self._filled].copy()


class _Census:
    """One camera's first events of one shot, as measure's pixel census gives them."""

    def __init__(self, polar: PolarMap) -> None:
        height, width = polar.sector.shape
        capacity = int((polar.sector >= 0).sum()) + 1
        self.seen = np.zeros((height, -(-width // 64)), np.uint64)
        """A bit per pixel: its first event since the flash is taken."""
        self.pixel = np.empty(capacity, np.int32)
        self.t = np.empty(capacity, np.int64)
        self.sector = np.empty(capacity, np.int16)
        self.n = 0
        self.hot = np.zeros((height, width), np.bool_)
        self.thinned = 0
        self.deferred: list[tuple[int, int]] = []
        """Slices read thinned, to be read again in full at the close: where they are in
        the revisit store."""
        self.deferred_events = 0
        self.not_revisited = 0
        """Events passed over by thinning in slices not held (the revisit bound was reached)."""
        self.revisited = 0
        self.newest_us = 0
        self.chained_n = -1
        """``n`` at the last chain run (-1: none yet)."""
        self.chained_outer_m = 0.0
        """The outer monitoring window of the last chain run."""
        self.idle = False
        """The last slice read added (almost) no first event (``CENSUS_IDLE_GROWTH``)."""

    def revisit(self, sector_of_pixel: np.ndarray, held: np.ndarray, t0: int, t_end: int,
                worker: ThreadPoolExecutor) -> int:
        """Read the deferred slices (in ``held``, the revisit store's events) again in full
        (kernel ``revisit_first_events``, on ``worker``), then put the census back in time
        order; the events read again. Only the kernel runs on the worker: it holds no GIL,
        and a niced thread that held it would keep every other thread waiting for it."""
        if not self.deferred:
            return 0
        n = self.n
        index = np.full(sector_of_pixel.size, -1, np.int64)
        index[self.pixel[:n]] = np.arange(n)
        by_time = np.argsort(self.t[:n], kind="stable")  # the census is in time order already
        spans = np.array(self.deferred, np.int64)
        n = worker.submit(revisit_first_events, np.zeros_like(self.seen), index, self.seen,
                          sector_of_pixel, by_time, held["x"], held["y"], held["t"], spans,
                          np.int64(t0), np.int64(t_end), self.pixel, self.t, self.sector,
                          np.int64(n)).result()
        count = int((spans[:, 1] - spans[:, 0]).sum())
        self.deferred = []
        self.deferred_events = 0
        order = np.argsort(self.t[:n], kind="stable")
        self.pixel[:n], self.t[:n], self.sector[:n] = (self.pixel[:n][order], self.t[:n][order],
                                                       self.sector[:n][order])
        self.n = n
        self.revisited += count
        return count


class _ShotTrack:
    """The census and the latest chain results of one shot.

    Made when the shot is armed, so that allocating its arrays happens then and not at
    the flash, when the extractor is furthest behind; the fire time comes with :meth:`begin`.
    """

    def __init__(self, shot_id: str, window: ShotWindow, polars: dict[str, PolarMap]) -> None:
        self.shot_id = shot_id
        self.window = window
        self.fire_us = self.start_us = self.end_us = 0
        self.census = {name: _Census(polar) for name, polar in polars.items()}
        self.cameras: dict[str, CameraEstimate] = {}
        """Per camera, the newest estimate (light: radius, velocity, counts)."""
        self.tracks: dict[str, list[SectorTrack]] = {}
        """Per camera, every sector's r(t) and v so far (the whole track, not a sample)."""
        self.fronts: dict[str, Any] = {}
        """Per camera, the newest CameraFronts."""
        self.revision = 0
        self.keep_every_max = 1
        self.dirty: set[str] = set()

    def begin(self, fire_us: int, start_us: int) -> None:
        """The fire: events from ``start_us`` (after the flash) on are the shot's."""
        self.fire_us, self.start_us = fire_us, start_us
        self.end_us = fire_us + int(self.window.post_trigger_ms * 1000)
        for census in self.census.values():
            census.newest_us = start_us


def _event_percentile(samples: np.ndarray, q: float, column: int = 0) -> float | None:
    """Percentile over events of ``samples[:, column]`` (rows: values..., events): a slice
    of a million events weighs a million times one of a single event."""
    if not len(samples):
        return None
    order = np.argsort(samples[:, column])
    cumulative = np.cumsum(samples[order, -1])
    return float(samples[order[np.searchsorted(cumulative, q / 100 * cumulative[-1])], column])


def _binned_track(t: np.ndarray, r: np.ndarray, psi: Any
                  ) -> tuple[list[float], list[float], list[float]]:
    """A sector's front points (in time order) as one point per TRACK_BIN_US bin (kernel
    ``binned_track``: the mean time and the lower median radius of the bin's points), and
    Psi's velocity there."""
    if not t.size:
        return [], [], []
    tb, rb = binned_track(t, r, float(TRACK_BIN_US))
    return (np.round(tb).tolist(), np.round(rb, 4).tolist(),
            np.round(psi.velocity(tb), 1).tolist())


class LiveExtractor:
    """A bus consumer in its own thread; :meth:`latest` and :meth:`tracks` are what the
    HTTP stream shows."""

    def __init__(self, station: Station, machine: ShotMachine, bus: PacketBus,
                 settings: RigSettings, queue_events: int | None = None,
                 config: MeasureConfig | None = None,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        """The parts it reads: the station (geometry, charge, ``[measure]``), the shot
        machine (it listens to its transitions), the bus (a lossy subscription; the
        recorder's fill) and the rig's settings (``live_*``, ``ring_margin_ms``).
        ``clock_ns`` tells how long a packet has waited since the bus took it (the bus's
        clock); tests that drive :meth:`_consume` fix it."""
        from fieldrig.measure.config import MeasureConfig
        from fieldrig.measure.polar import PolarMap

        self.bus = bus
        self._clock_ns = clock_ns
        self.machine = machine
        self.station = station
        self.config = config or MeasureConfig.of_station(station)
        self.subscription = bus.subscribe(
            "live", queue_events or settings.live_queue_events, lossless=False,
            max_age_s=settings.live_max_age_s)
        self.ring_margin_us = int(settings.ring_margin_ms * 1000)
        self.polars = {cam.name: PolarMap.cached(station, cam, self.config)
                       for cam in station.camera}
        self._track: _ShotTrack | None = None
        self._armed: _ShotTrack | None = None
        """The armed shot's track, made before its fire."""
        self._held: PreTriggerRing[Delivery] | None = None
        """While armed, the newest packets (``ring_margin_ms``): the fire is known some time
        after the cameras streamed past it, and the hot pixels are counted over them."""
        self._held_counts = _HeldCounts(self.polars)
        """Events per pixel of what ``_held`` holds."""
        self._finished: dict[str, dict[str, Any]] = {}
        self._started: set[str] = set()
        self._synced_ns = 0
        self._lock = threading.Lock()
        self._latest: LiveEstimate | None = None
        self._tracks: LiveTracks | None = None
        self._pending: dict[str, list[tuple[int, int, int]]] = {}
        """Per camera, (arrival ns, ns it waited to be read, events) of slices taken since its
        last published estimate."""
        self._latency = _LatencySamples(LATENCY_SAMPLES)
        """(latency s, of it waiting to be read s, events) per published slice."""
        self._skipped_in_shot: dict[str, int] = {}
        """Per shot, the events of its window (after the flash) that the queue skipped."""
        self._skipped_total = 0
        self._skipped_by_camera: dict[str, int] = {}
        self.subscription.on_drop = self._count_skipped
        self.thinning = Thinning(settings.live_max_keep_every)
        self._behind = False
        """The recording was behind at the last look (:meth:`_recording_behind`)."""
        self._fill_looked_up_ns = -(1 << 62)
        self._revisit_store = _RevisitStore(settings.live_max_revisit_events)
        self._revisit_worker = ThreadPoolExecutor(1, thread_name_prefix="live-revisit",
                                                  initializer=_lower_priority)
        self._thinned = 0
        """Events of shot windows passed over by thinning, since start."""
        self._thinned_by_camera: dict[str, int] = {}
        self._last_publish = 0
        """When :meth:`_refit` last published what had not changed (``clock_ns``)."""
        self._last_chain_end = 0
        """When the last chain run ended (``clock_ns``)."""
        self._last_chain_ns = 0
        """How long the last chain run took."""
        self.fits = 0
        self._shot_changed = threading.Event()
        """Set by the shot machine on every transition (it pushes its changes)."""
        self._shot_changed.set()
        self.machine.listen(lambda _transition: self._shot_changed.set())
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-extractor", daemon=True)
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load from cache) the kernels before any shot can be armed: through
        the shot's own code on a synthetic front, so every kernel of the chain runs."""
        name, polar = next(iter(self.polars.items()))
        track = _ShotTrack("warm-up", ShotWindow(post_trigger_ms=40), {name: polar})
        track.begin(0, 0)
        events = np.zeros(2, EVENT_DTYPE)
        held = Delivery(Packet(name, events, empty_triggers(), 0, 1), 0)
        self._held_counts.add(held.packet)
        self._held_counts.hot_before(name, [held], 0, self.config.hot_pixel_events)
        self._held_counts.clear()
        self._take(track, name, events[:1], keep_every=1)  # a one-event slice: contiguous
        self._take(track, name, events, keep_every=1)
        time_cuts(events["t"], np.zeros(1, np.int64))
        height, width = polar.sector.shape
        y, x = np.mgrid[0:height:2, 0:width:2]
        d = polar.distance_px[y, x]
        front = np.zeros(x.size, EVENT_DTYPE)
        front["x"], front["y"] = x.ravel(), y.ravel()
        front["t"] = (d.ravel() * 20.0).astype(np.int64)  # a front at 0.05 px/us
        front.sort(order="t")
        self._take(track, name, front, keep_every=1)
        track.census[name].newest_us = int(front["t"][-1])
        # As if read thinned (as much as may be held): the revisit compiles too.
        track.census[name].deferred.append(self._revisit_store.hold(front[:self._revisit_store.capacity]))
        self._finish(track)
        self._finished.clear()
        self._latest = self._tracks = None

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.subscription.close()
        if self._thread.ident is not None:  # started
            self._thread.join(5.0)
        self._revisit_worker.shutdown(wait=False, cancel_futures=True)

    def _count_skipped(self, packet: Any) -> None:
        """(On a drop, in the producer's or this thread) count the packet's events inside the
        current shot's window, from the machine's fire time: the extractor may not have
        seen the fire yet. Events outside every shot's window are not needed: not counted."""
        with self.machine.lock:
            shot_id, fire, window = self.machine.shot_id, self.machine.fire_time_us, self.machine.window
        if shot_id is None or fire is None or window is None:
            return
        t = packet.events["t"]
        lo, hi = time_cuts(t, np.array([fire + self.config.flash_skip_us,
                                        fire + int(window.post_trigger_ms * 1000)])).tolist()
        if hi > lo:
            with self._lock:
                self._skipped_in_shot[shot_id] = self._skipped_in_shot.get(shot_id, 0) + hi - lo
                self._skipped_total += hi - lo
                self._skipped_by_camera[packet.camera] = \
                    self._skipped_by_camera.get(packet.camera, 0) + hi - lo

    # --- the loop -------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                delivery = self.subscription.get(0.01)
            except BusClosed:
                return
            if self._shot_changed.is_set():
                self._shot_changed.clear()
                self._sync_shot()
            else:  # no change since the last look: it is still current
                self._synced_ns = time.monotonic_ns()
            if delivery is not None:
                self._consume(delivery)
            else:  # idle: run the chain on what came
                self._refit(force_chain=True)

    def _sync_shot(self) -> None:
        self._synced_ns = time.monotonic_ns()
        machine = self.machine
        with machine.lock:
            state, shot_id, fire, window = (machine.state, machine.shot_id, machine.fire_time_us,
                                            machine.window)
        track = self._track
        closed = track is not None and (shot_id != track.shot_id or
                                        state in (ShotState.IDLE, ShotState.FINALIZING))
        if track is not None and closed:
            if shot_id != track.shot_id or self._caught_up(track):
                self._finish(track)
                self._track = None
            else:
                self._shot_changed.set()  # look again after the next packet
        if state == ShotState.ARMED and window is not None and \
                (self._armed is None or self._armed.shot_id != shot_id):
            assert shot_id is not None
            self._armed = _ShotTrack(shot_id, window, self.polars)
            self._held_counts.clear()
            self._held = PreTriggerRing(self.ring_margin_us, packet_of=lambda d: d.packet,
                                        on_discard=lambda packet: self._held_counts.add(packet, -1))
            self._publish(self._armed)  # nothing of the last shot under the new one's id
        elif state == ShotState.IDLE:
            self._armed = self._held = None
        if self._track is None and fire is not None and state in (ShotState.TRIGGERED,
                                                                   ShotState.RECORDING):
            assert shot_id is not None and window is not None
            armed = self._armed if self._armed is not None and self._armed.shot_id == shot_id \
                else _ShotTrack(shot_id, window, self.polars)  # the arm went by unseen
            self._track, self._armed = armed, None
            armed.begin(fire, fire + self.config.flash_skip_us)
            self._started.add(shot_id)
            with self._lock:  # latency is reported per shot
                self._latency.clear()
            self._pending = {}
            held, self._held = self._held, None
            if held is not None:
                self._count_hot(armed, held, fire)
                for deliveries in held.since(fire).values():
                    for delivery in deliveries:
                        self._consume(delivery)

    def _caught_up(self, track: _ShotTrack) -> bool:
        """The window closed and the extractor has taken all of it that will come: every
        camera's stream has passed its end, or nothing waits in the queue."""
        return all(c.newest_us >= track.end_us for c in track.census.values()) or \
            self.subscription.queued() == 0

    def _count_hot(self, track: _ShotTrack, held: PreTriggerRing[Delivery], fire_us: int) -> None:
        """Hot pixels of each camera over the held pre-trigger data (measure's census rule:
        more than ``hot_pixel_events`` events)."""
        for name, deliveries in held.since(fire_us).items():
            if name in track.census:
                track.census[name].hot = self._held_counts.hot_before(
                    name, deliveries, fire_us, self.config.hot_pixel_events)

    def _consume(self, delivery: Delivery) -> None:
        track, packet = self._track, delivery.packet
        if track is None or packet.camera not in track.census:
            if self._held is not None:  # armed: the fire may already be behind this packet
                self._held_counts.add(packet)
                self._held.push(delivery)
            return
        events, name = packet.events, packet.camera
        census = track.census[name]
        if packet.t_end <= track.start_us or packet.t_start >= track.end_us:
            # Before the flash or after the window: not needed. The estimates still go out:
            # after the window the stream goes on, so the extractor is never idle until
            # the close, and what it read last would wait for the close's fits.
            self._refit()
            return
        t = events["t"]
        first = (int(t[0]) // SLICE_US + 1) * SLICE_US if len(t) else packet.t_end
        if first >= packet.t_end:  # one slice (the usual packet): no cut to search for
            ends, cuts = [packet.t_end], [len(t)]
        else:
            ends = [*range(first, packet.t_end, SLICE_US), packet.t_end]
            cuts = [*time_cuts(t, np.array(ends[:-1], np.int64)).tolist(), len(t)]
        start = 0
        max_age_ns = self.subscription.max_age_ns
        recording_behind = self._recording_behind()
        for end, cut in zip(ends, cuts, strict=True):
            waited_ns = self._clock_ns() - delivery.arrived_ns
            more_waiting = self.subscription.queued() > 0
            if max_age_ns is not None and start < len(t) and more_waiting and \
                    waited_ns > max_age_ns and self.thinning.keep_every >= self.thinning.max_keep_every:
                # Starved mid-packet (a burst, a busy CPU) even thinned all it may: skip to
                # newer packets.
                self._count_skipped(Packet(packet.camera, events[start:], packet.triggers[:0],
                                           packet.t_start, packet.t_end, packet.status))
                census.newest_us = max(census.newest_us, packet.t_end)
                break
            if cut > start:
                keep_every = self.thinning.update(waited_ns, more_waiting, recording_behind)
                self._take(track, name, events[start:cut],
                           self.thinning.max_keep_every if census.idle else keep_every)
                self._pending.setdefault(name, []).append((delivery.arrived_ns, waited_ns,
                                                           cut - start))
            start = cut
            census.newest_us = max(census.newest_us, end)
            track.dirty.add(name)
        self._refit()

    def _recording_behind(self) -> bool:
        """Whether the recorder's rings are fuller than ``RECORDING_BEHIND_FILL``, looked up
        at most every ``FILL_LOOKUP_PERIOD_S`` (a look reads every ring's header: per packet
        it cost a tenth of the extractor's time at 3 x 20 M events/s)."""
        now = self._clock_ns()
        if now - self._fill_looked_up_ns >= FILL_LOOKUP_PERIOD_S * 1e9:
            self._fill_looked_up_ns = now
            self._behind = self.bus.lossless_fill() > RECORDING_BEHIND_FILL
        return self._behind

    def _revisit(self, track: _ShotTrack) -> None:
        """At the close: every slice read thinned (and held) is read again in full, so the
        shot's census (and result) is that of reading everything. Its kernel runs on the
        revisit thread: the cameras and the recording first (``REVISIT_NICE``)."""
        held = self._revisit_store.events()
        for name, census in track.census.items():
            if census.revisit(self.polars[name].sector, held, track.start_us, track.end_us,
                              self._revisit_worker):
                track.dirty.add(name)
        self._revisit_store.clear()

    def _take(self, track: _ShotTrack, name: str, events: np.ndarray, keep_every: int) -> None:
        census = track.census[name]
        before = census.n
        census.n, passed_over = collect_first_events(
            census.seen, self.polars[name].sector, events["x"], events["y"], events["t"],
            np.int64(track.start_us), np.int64(track.end_us), np.int64(keep_every),
            np.int64(THIN_BLOCK), census.pixel, census.t, census.sector, np.int64(census.n))
        read = len(events) - passed_over
        if census.n - before >= CENSUS_IDLE_GROWTH * max(read, CENSUS_IDLE_MIN_READ):
            census.idle = False  # growing (a sparse read of a few hundred events may say so)
        elif read >= CENSUS_IDLE_MIN_READ:
            census.idle = True
        census.thinned += passed_over
        self._thinned += passed_over
        if passed_over:
            self._thinned_by_camera[name] = self._thinned_by_camera.get(name, 0) + passed_over
            held = self._revisit_store.hold(events)
            if held is not None:
                census.deferred.append(held)
                census.deferred_events += len(events)
            else:
                census.not_revisited += passed_over
        track.keep_every_max = max(track.keep_every_max, keep_every)

    # --- the chain --------------------------------------------------------------------
    def outer_window_m(self, track: _ShotTrack, name: str) -> float:
        """Where the outer monitoring window goes now (the configured one at the close)."""
        charge = self.station.blast.charge_kg
        elapsed_s = max(track.census[name].newest_us - track.fire_us, 0) / 1e6
        return min(self.config.window_radius_m[1],
                   REACH_FRACTION * float(physics.radius_at(elapsed_s, charge)))

    def _chain(self, track: _ShotTrack, name: str, final: bool = False) -> None:
        """Measure's chain on the camera's census so far."""
        from fieldrig.measure.analysis import sector_psi
        from fieldrig.measure.extract import extract_first_events

        census = track.census[name]
        n = census.n
        outer = self.config.window_radius_m[1] if final else self.outer_window_m(track, name)
        census.chained_n, census.chained_outer_m = n, outer
        if not final and outer <= self.config.window_radius_m[0] + 0.5:
            # The front has not passed the inner window yet: counts only.
            track.cameras[name] = CameraEstimate(
                radius_m=None, velocity_mps=None, estimate_t_after_fire_ms=None,
                t_after_fire_ms=(census.newest_us - track.fire_us) / 1000, first_events=n,
                hot_pixels=int(np.count_nonzero(census.hot)), sectors_ok=0, outer_window_m=outer,
                thinned_events=census.thinned)
            return
        fronts = extract_first_events(
            np.arange(n, dtype=np.int64), census.pixel[:n], census.t[:n], census.sector[:n],
            census.hot, self.polars[name], self.config, flash_onset_us=None,
            t_min_us=track.start_us, t_max_us=census.newest_us, outer_radius_m=outer)
        sectors, radii, speeds, times = [], [], [], []
        for sector in fronts.sectors:
            row = SectorTrack(sector=sector.sector, alpha_deg=sector.alpha_deg,
                              status=sector.status)
            if sector.ok:
                t, r, psi, _ = sector_psi(fronts, sector, self.config)
                row.t_us, row.r_m, row.v_mps = _binned_track(t, r, psi)
                t_end = psi.t_hi_us
                radii.append(float(psi.radius(t_end)))
                speeds.append(float(psi.velocity(t_end)))
                times.append(t_end)
            sectors.append(row)
        ok = len(radii)
        track.fronts[name] = fronts
        track.tracks[name] = sectors
        track.cameras[name] = CameraEstimate(
            radius_m=float(median(radii)) if ok else None,
            velocity_mps=float(median(speeds)) if ok else None,
            estimate_t_after_fire_ms=(median(times) - track.fire_us) / 1000 if ok else None,
            t_after_fire_ms=(census.newest_us - track.fire_us) / 1000, first_events=n,
            hot_pixels=int(np.count_nonzero(census.hot)), sectors_ok=ok, outer_window_m=outer,
            thinned_events=census.thinned)

    def _refit(self, force_chain: bool = False) -> None:
        track = self._track
        if track is None or not track.dirty:
            return
        now = self._clock_ns()
        # Unchanged estimates are published at most every PUBLISH_PERIOD_S: per packet, the
        # estimate models cost the CPU the recorder needs at rated load.
        if not force_chain and now - self._last_publish < PUBLISH_PERIOD_S * 1e9:
            return
        self._last_publish = now
        for name in [n for n in track.dirty if not self._chain_would_change(track, n)]:
            self._renew(track, name, chain=False)
        # After a chain, reading goes on at least as long as the chain took: behind, the
        # queue then drains between chains instead of waiting behind them.
        if not track.dirty or (not force_chain and now - self._last_chain_end <
                               max(CHAIN_PERIOD_S * 1e9, self._last_chain_ns)):
            return
        # One camera per run (a run costs milliseconds a camera, and the census waits
        # meanwhile): the one whose slices have waited longest for an estimate. (Chosen by
        # how much its census grew, a camera that grew less than the others waited for the
        # shot's close: 1.3 s in the simulated shot.)
        self._renew(track, min(track.dirty, key=self._oldest_pending_ns), chain=True)
        self._last_chain_end = self._clock_ns()
        self._last_chain_ns = self._last_chain_end - now

    def _renew(self, track: _ShotTrack, name: str, chain: bool) -> None:
        """The camera's estimate with what came since its last, published: the chain again
        (``chain``: its input changed), else the same fit with only the data's reach moved on."""
        track.dirty.discard(name)
        if chain:
            self._chain(track, name)
            self.fits += 1
        else:
            census = track.census[name]
            track.cameras[name] = track.cameras[name].model_copy(
                update={"t_after_fire_ms": (census.newest_us - track.fire_us) / 1000,
                        "thinned_events": census.thinned})
        self._publish(track, name)

    def _oldest_pending_ns(self, name: str) -> float:
        """When the camera's oldest slice not yet in a published estimate arrived."""
        slices = self._pending.get(name)
        return slices[0][0] if slices else float("inf")

    def _chain_would_change(self, track: _ShotTrack, name: str) -> bool:
        """Whether the chain has new input for the camera: first events gathered since its
        last run, or an outer window moved by ``RECHAIN_OUTER_M`` (a census that has seen
        every pixel, as under a long overload, would otherwise be fitted again and again,
        taking the CPU the recorder needs)."""
        census = track.census[name]
        return name not in track.cameras or census.n != census.chained_n or \
            abs(self.outer_window_m(track, name) - census.chained_outer_m) >= RECHAIN_OUTER_M

    def _publish(self, track: _ShotTrack, camera: str | None = None) -> None:
        """Publish the track's estimates; the slices taken of ``camera`` (None: every
        camera) are now in them (their latency is measured to here)."""
        track.revision += 1
        estimate = LiveEstimate(shot_id=track.shot_id, fire_time_us=track.fire_us or None,
                                cameras=dict(track.cameras), fit=self.fits,
                                revision=track.revision, keep_every_max=track.keep_every_max)
        tracks = LiveTracks(shot_id=track.shot_id, revision=track.revision,
                            fire_time_us=track.fire_us or None, cameras=dict(track.tracks))
        now = time.monotonic_ns()
        done = [self._pending.pop(camera, [])] if camera is not None else list(self._pending.values())
        if camera is None:
            self._pending = {}
        with self._lock:
            self._latest, self._tracks = estimate, tracks
            self._latency.extend([((now - arrived) / 1e9, waited / 1e9, n)
                                  for slices in done for arrived, waited, n in slices])

    def _finish(self, track: _ShotTrack) -> None:
        """The window closed: the chain once more with the configured windows, and the
        velocity per distance, charge and bounds of measure's analysis."""
        from fieldrig.measure.analysis import combine_cameras, fit_camera
        from fieldrig.measure.result import CameraResult

        started = time.perf_counter()
        # What came since each camera's last estimate gets one now: the revisit and the
        # final fits below take tenths of a second, and those slices would wait for them.
        for name in list(track.dirty):
            self._renew(track, name, chain=self._chain_would_change(track, name))
        self._revisit(track)
        cameras: dict[str, CameraResult] = {}
        per_camera: dict[str, dict[str, Any]] = {}
        for name in track.census:
            self._chain(track, name, final=True)
            fronts = track.fronts[name]
            _, angles = fit_camera(fronts, DISTANCES_M, self.config)
            polar = self.polars[name]
            cameras[name] = CameraResult(blast_image_px=polar.centre_px, zeta_m=polar.zeta_m,
                                         flash_onset_us=None, hot_pixels=fronts.hot_pixels,
                                         events=track.census[name].n, angles=angles)
            per_camera[name] = {"sectors": len(angles),
                                "sectors_ok": sum(1 for a in angles if a.status == "ok"),
                                "first_events": track.census[name].n,
                                "thinned_events": track.census[name].thinned}
        rows, charges, combined = combine_cameras(cameras, DISTANCES_M,
                                                  self.station.blast.charge_kg, self.config)
        self.fits += 1
        self._publish(track)
        with self._lock:
            skipped = self._skipped_in_shot.pop(track.shot_id, 0)
        for old in list(self._finished)[:-KEEP_SHOTS + 1]:  # the newest shots only
            del self._finished[old]
            self._started.discard(old)
        self._finished[track.shot_id] = {
            "shot_id": track.shot_id,
            "velocity_at": [row.model_dump(mode="json") for row in rows],
            "charge_equivalent": [row.model_dump(mode="json") for row in charges],
            "charge_combined": combined.model_dump(mode="json"),
            "cameras": per_camera,
            "psi": {name: [{"alpha_deg": a.alpha_deg, "coefficients": a.psi_coefficients,
                            "t_mid_us": a.psi_t_mid_us, "t_scale_us": a.psi_t_scale_us,
                            "t_lo_us": a.t_us[0], "t_hi_us": a.t_us[-1]}
                           for a in camera.angles if a.status == "ok"]
                    for name, camera in cameras.items()},
            "thinned_events": sum(c.thinned for c in track.census.values()),
            "revisited_events": sum(c.revisited for c in track.census.values()),
            "not_revisited_events": sum(c.not_revisited for c in track.census.values()),
            "keep_every_max": track.keep_every_max, "skipped_events": skipped,
            "final_fit_s": time.perf_counter() - started,
            "method": "measure's chain (extract_first_events, fit_camera, combine_cameras) on "
                      "each pixel's first event after the flash, gathered live",
        }

    # --- what others read -------------------------------------------------------------
    def latest(self) -> LiveEstimate | None:
        with self._lock:
            return self._latest

    def tracks(self) -> LiveTracks | None:
        """The shot's whole r(t) per camera and sector so far, with its ``revision``."""
        with self._lock:
            return self._tracks

    def reading(self) -> ExtractorReading:
        """How much of the shots' windows the extractor reads (cheap: for every live update)."""
        with self._lock:
            skipped = self._skipped_total
        return ExtractorReading(keep_every=self.thinning.keep_every,
                                thinned_events=self._thinned, skipped_events=skipped)

    def stats(self) -> dict[str, Any]:
        """:meth:`reading`, and skips per camera, queue depth and latency percentiles."""
        with self._lock:
            samples = self._latency.array()
            by_camera = dict(self._skipped_by_camera)
        sub = self.subscription.stats()
        return {"fits": self.fits, **self.reading().model_dump(),
                "skipped_by_camera": by_camera, "thinned_by_camera": dict(self._thinned_by_camera), "queued_events": sub.queued_events,
                "not_needed_events": max(0, sub.dropped_events - self._skipped_total),
                "latency_p50_s": _event_percentile(samples, 50),
                "latency_p99_s": _event_percentile(samples, 99),
                "latency_queue_p99_s": _event_percentile(samples, 99, column=1),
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
