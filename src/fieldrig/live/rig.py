"""The live rig: cameras, bus, recorder, live extractor, shot logic and monitor, composed.

Built once by the daemon from the station file and the adapters the ``serve``
command found. Its hot path runs in worker threads (one per camera, the
extractor) and in the recorder's own process (fed through shared memory, watched
by a thread here); the HTTP loop only calls the cheap methods here
(:meth:`status`, :meth:`arm`, :meth:`disarm`, ...), which take a lock briefly.
"""

from __future__ import annotations

import contextlib
import faulthandler
import logging
import shutil
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from pydantic import BaseModel, Field, PrivateAttr

from fieldrig.errors import FieldrigError
from fieldrig.events import EVENT_DTYPE
from fieldrig.live.acquisition import (
    CameraState,
    CameraWorker,
    ClockFollower,
    SharedTimebase,
    TrackedClock,
)
from fieldrig.live.adapters import CameraAdapter, CameraError
from fieldrig.live.armed_check import ArmedSyncCheck
from fieldrig.live.bus import PacketBus
from fieldrig.live.controller import ControllerError, ControllerStatus, ShotController
from fieldrig.live.pulses import MasterPulses
from fieldrig.live.recorder import Recorder, ShotOutcome, WriterFactory, shot_writer
from fieldrig.live.shot import ShotMachine, ShotState, ShotWindow, TransitionRefused, shot_id_for
from fieldrig.live.shot_store import ShotStore
from fieldrig.live.stall import Progress, StallDetector, rig_progress
from fieldrig.pulsebox.train import PulseTrain
from fieldrig.station import Camera, Station

log = logging.getLogger(__name__)

SYNC_TOLERANCE_US = 10.0
"""Largest clock-fit RMS residual accepted at arming (the paper's sync accuracy)."""
SYNC_RETRY_S = 30.0
"""While idle, a failed sync check is run again in the background after this long."""


class ArmRefused(FieldrigError):
    """Arming is not possible now; ``reasons`` lists every reason found."""

    def __init__(self, reasons: list[str]) -> None:
        super().__init__("; ".join(reasons))
        self.reasons = reasons


class RigSettings(BaseModel):
    """Tuning of the live rig (from the daemon's settings)."""

    shots_dir: Path = Path("shots")
    recorder_queue_events: int = Field(default=(1 << 30) // EVENT_DTYPE.itemsize, gt=0)
    """Bound of the recorder's shared-memory rings, shared equally by the cameras (default:
    1 GiB of events). A blast is a burst: the default simulated shot brings 21 M events
    (340 MB) in 45 ms, which the recorder writes over about half a second; the rings hold
    the difference. Memory is only used as far as the rings fill."""
    live_queue_events: int = Field(default=32_000_000, gt=0)
    """Bound of the live extractor's queue: a whole default shot's burst (21 M events;
    up to 512 MB while it waits, used only as far as it fills)."""
    live_max_age_s: float = Field(default=1.0, gt=0)
    """The live extractor skips (and counts) packets that waited longer than this. It tracks
    the whole shot: behind by 50 ms it first reads less of each packet
    (``live_max_keep_every``); a skipped packet is a hole in every sector's track, a
    thinned one is not."""
    live_max_keep_every: int = Field(default=64, ge=1, le=1024)
    """While behind, the live extractor reads at least one run of events in this many (1:
    it never thins, and skips instead). Every event of the simulated shot thinned 1/64:
    velocities at 4-8 m within 0.8 % of reading everything (1.7 % with ten times the
    default noise)."""
    live_max_revisit_events: int = Field(default=32_000_000, ge=0)
    """At most this many events read thinned are held for the full reading again at the
    close (512 MB at the default); past it, thinned slices are not held and the shot's
    live result counts them (``not_revisited_events``): a long overload must not grow
    the daemon's memory without bound. The recording has every event either way."""
    flush_interval_s: float = Field(default=0.25, gt=0)
    """The recorder process flushes the open shot file this often (at most about this
    plus one turn of its loop is at risk in a crash; docs/recording.md)."""
    ring_margin_ms: float = Field(default=200.0, ge=0)
    min_free_bytes: int = Field(default=256 * 1024 * 1024, ge=0)
    """Disk space kept free beyond the shot's estimated size."""
    assumed_rate_ev_s: float = Field(default=20e6, gt=0)
    """Per-camera rate assumed for the disk estimate when the measured rate is lower."""
    sync_valid_s: float = Field(default=300.0, ge=0)
    """A passed sync check this recent stands at arming (with the clocks still locked);
    an older or failed one is run again, which takes the check's span of data."""
    stall_after_s: float = Field(default=10.0, gt=0)
    """A camera, the recorder or the live extractor that makes no progress this long while
    it should is stalled: the watchdog pings stop (fieldrig.live.stall). Well above the
    longest honest pause (a batch write of the burst: about a second on 2 cores)."""


@dataclass(frozen=True)
class LedEvidence:
    """What an LED check used: kept so that the shot file can hold it (fieldrig.sync.stored)."""

    events: dict[str, np.ndarray]
    triggers: dict[str, np.ndarray]
    """As the recorder keeps them (the packets' edges)."""
    report: Any
    """The fieldrig.sync SyncReport."""
    window_us: tuple[int, int]


class SyncReport(BaseModel):
    ok: bool
    method: str
    at: str
    cameras: dict[str, dict[str, Any]]
    detail: str = ""
    _led: LedEvidence | None = PrivateAttr(default=None)

    @property
    def led(self) -> LedEvidence | None:
        return self._led


SyncCheck = Callable[["LiveRig"], SyncReport]
"""A sync check over the running rig (the LED check of fieldrig.sync, or the clock check)."""

Analyzer = Callable[[Path], dict[str, Any]]
"""The offline measurement of a closed shot file (measure's analysis)."""

ExtractorFactory = Callable[[Station, ShotMachine, PacketBus, "RigSettings"], Any]
"""Makes the live extractor from the parts it reads (``LiveExtractor``); it never sees
the rig itself."""


class ClockFactory(Protocol):
    def __call__(self, camera: Camera, station: Station) -> ClockFollower: ...


def clock_check(rig: LiveRig) -> SyncReport:
    """Every camera's clock is locked to the master with a residual within tolerance."""
    cameras: dict[str, dict[str, Any]] = {}
    for name, worker in rig.workers.items():
        model = worker.clock.model
        residual = model.residual_rms_us
        ok = worker.clock.locked and (residual is None or residual <= SYNC_TOLERANCE_US)
        cameras[name] = {"ok": ok, "method": model.method, "residual_rms_us": residual,
                         "edges_used": model.edges_used, "locked": worker.clock.locked}
    ok = all(c["ok"] for c in cameras.values())
    bad = [n for n, c in cameras.items() if not c["ok"]]
    return SyncReport(ok=ok, method="clock-fit", at=_now(), cameras=cameras,
                      detail="" if ok else f"clock not locked within {SYNC_TOLERANCE_US:g} us: {bad}")


def led_sync_check(rig: LiveRig, span_ms: float = 60.0, timeout_s: float = 5.0) -> SyncReport:
    """The LED check of fieldrig.sync over the next ``span_ms`` of every camera's stream.

    Stations without an LED get the clock check alone.
    """
    if rig.station.led is None:
        return clock_check(rig)
    from fieldrig.sync.check import sync_check

    subscription = rig.bus.subscribe(f"sync-check-{time.monotonic_ns()}", 50_000_000)
    chunks: dict[str, list[np.ndarray]] = {name: [] for name in rig.workers}
    edges: dict[str, list[np.ndarray]] = {name: [] for name in rig.workers}
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    deadline = time.monotonic() + timeout_s
    span_us = int(span_ms * 1000)
    try:
        while time.monotonic() < deadline:
            streaming = rig.streaming_cameras()
            # A common window: every streaming camera covers [latest first, + span).
            if streaming and all(c in first for c in streaming) and \
                    min(last[c] for c in streaming) >= max(first[c] for c in streaming) + span_us:
                break
            delivery = subscription.get(0.05)
            if delivery is None:
                continue
            packet = delivery.packet
            first.setdefault(packet.camera, packet.t_start)
            last[packet.camera] = packet.t_end
            chunks[packet.camera].append(packet.events)
            edges[packet.camera].append(packet.triggers)
    finally:
        rig.bus.unsubscribe(subscription)
    t0 = max(first.values(), default=0)
    events = {}
    for name, parts in chunks.items():
        if parts:
            e = np.concatenate(parts)
            events[name] = e[(e["t"] >= t0) & (e["t"] < t0 + span_us)]
    fit = rig.clocks.tracker.report() if isinstance(rig.clocks, TrackedClocks) else None
    clocks = {n: w.clock.model for n, w in rig.workers.items() if w.clock.locked}
    report = sync_check(rig.station, events, clocks, clock_fit=fit)
    cameras = {name: row.model_dump() for name, row in report.cameras.items()}
    failing = [f"{name}: {row.reason}" for name, row in report.cameras.items() if row.status != "PASS"]
    result = SyncReport(ok=report.passed, method="led", at=_now(), cameras=cameras,
                        detail="; ".join(failing))
    triggers = {name: np.concatenate(parts) for name, parts in edges.items() if parts}
    result._led = LedEvidence(events, triggers, report, (t0, t0 + span_us))
    return result


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


class TrackedClocks:
    """Clock factory over one fieldrig.sync ClockTracker shared by the station's cameras."""

    def __init__(self, station: Station) -> None:
        from fieldrig.sync.tracker import ClockTracker

        self.tracker = ClockTracker(station)

    def __call__(self, camera: Camera, station: Station) -> ClockFollower:
        return TrackedClock(self.tracker, camera)


class LiveRig:
    """The running rig. ``start()`` opens every camera; ``stop()`` closes everything."""

    def __init__(self, station: Station, adapters: dict[str, CameraAdapter],
                 controller: ShotController, writer_factory: WriterFactory = shot_writer,
                 settings: RigSettings | None = None,
                 clock_factory: ClockFactory | None = None,
                 sync_check: SyncCheck = led_sync_check,
                 analyzer: Analyzer | None = None,
                 extractor_factory: ExtractorFactory | None = None,
                 environment: Any = None,
                 watchdog: Callable[[], None] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.station = station
        self.environment = environment
        """What the adapters share (the sim session: fault injection in drills and tests)."""
        self.settings = settings or RigSettings()
        self.settings.shots_dir.mkdir(parents=True, exist_ok=True)
        self.controller = controller
        self.bus = PacketBus()
        self.machine = ShotMachine(self.settings.shots_dir / "audit.jsonl")
        self.sync_check_fn = sync_check
        self.analyzer = analyzer
        self.last_sync: SyncReport | None = None
        self._last_sync_at = 0.0
        self.started_at = time.time()
        self.clocks = clock_factory or TrackedClocks(station)
        self.armed_check = ArmedSyncCheck(
            self.sync_check, refuse_on_fail=station.led is None or station.led.on_check_fail == "refuse")
        self.master_pulses = MasterPulses(
            PulseTrain(station.controller.pulse_period_us, station.controller.pulse_width_us),
            station.master.trigger_channel)
        """The master's numbered pulses: a real controller's fire report -> master time."""
        self.workers = {name: CameraWorker(
            adapter, self.bus, self._clock_for(adapter), self._camera_state,
            self.master_pulses.add if adapter.camera.role == "master" else None)
            for name, adapter in adapters.items()}
        self.open_errors: dict[str, str] = {}
        self.shots_finalized = 0
        self.latest_result: dict[str, Any] | None = None
        """The newest closed shot's result as the live page shows it: the live side at once,
        the offline analysis when it is done (``offline_pending`` until then)."""
        self.fault_log: list[str] = []
        """Every fault seen since start, oldest first (:meth:`faults` has those standing)."""
        self.shot_fault: str | None = None
        """The last shot's recording fault (a full disk...), standing until the next arm."""
        self.store = ShotStore(self.settings.shots_dir, self.machine)
        self.recovered: list[str] = []
        """Shots recovered at start: their files left open by a writer that died."""
        self._armed_at = 0.0
        self._stop = threading.Event()
        self._finalizers: list[threading.Thread] = []
        self.recorder = Recorder(
            self.bus, self.machine, station, self.settings.shots_dir, writer_factory,
            clocks=lambda: {n: w.clock.model for n, w in self.workers.items()},
            live_cameras=self.streaming_cameras, on_closed=self._on_shot_closed,
            flush_interval_s=self.settings.flush_interval_s,
            ring_margin_ms=self.settings.ring_margin_ms,
            queue_events=self.settings.recorder_queue_events)
        try:
            self.extractor = (extractor_factory(station, self.machine, self.bus, self.settings)
                              if extractor_factory else None)
        except BaseException:
            self.recorder.discard()
            raise
        self._supervisor = threading.Thread(target=self._supervise, name="supervisor", daemon=True)
        self.watchdog = watchdog
        """Called by every supervision pass that finds no part stalled (systemd's watchdog)."""
        self.stalls = StallDetector(self.settings.stall_after_s, clock)
        self.stalled: dict[str, str] = {}
        """The parts stalled now, each with what it did not do."""
        self.watched: dict[str, Callable[[], Progress]] = {}
        """More parts for the stall check, by name (the daemon adds its HTTP loop)."""
        controller.set_fire_listener(self._on_fire)

    def _clock_for(self, adapter: CameraAdapter) -> ClockFollower:
        # An adapter whose times are already master times (a replayed shot file) keeps them.
        if adapter.sync.mode == "master" and adapter.camera.role != "master":
            return SharedTimebase("identity")
        return self.clocks(adapter.camera, self.station)

    # --- life cycle -----------------------------------------------------------------
    def start(self) -> None:
        self.recovered = self.store.recover_all()  # before the recorder can open a file
        self.recorder.start()  # first: its process starts and warms up before the cameras stream
        for name, worker in self.workers.items():
            try:
                worker.open()
            except CameraError as error:
                self.open_errors[name] = str(error)
                worker.stats.state = CameraState.LOST
                worker.stats.error = str(error)
                log.error("%s", error)
                continue
            worker.start()
        if self.extractor is not None:
            self.extractor.start()
        self._supervisor.start()

    def stop(self) -> None:
        self._stop.set()
        for worker in self.workers.values():
            worker.stop()
        self.recorder.stop()
        if self.extractor is not None:
            self.extractor.stop()
        self.bus.close()
        for thread in self._finalizers:
            thread.join(30.0)
        close_analyzer = getattr(self.analyzer, "close", None)  # a process to stop, if any
        if close_analyzer is not None:
            close_analyzer()
        self.controller.close()

    def streaming_cameras(self) -> set[str]:
        return {n for n, w in self.workers.items() if w.stats.state == CameraState.STREAMING}

    def _camera_state(self, camera: str, state: CameraState, error: str | None) -> None:
        if state == CameraState.LOST:
            self.fault_log.append(error or f"camera {camera!r} lost")
            with self.machine.lock:
                shot, current = self.machine.shot_id, self.machine.state
            if current != ShotState.IDLE:
                log.error("shot %s: camera %r lost while %s; the other cameras keep recording",
                          shot, camera, current.value)

    # --- control ------------------------------------------------------------------
    def arm_problems(self, window: ShotWindow) -> list[str]:
        """Every reason arming would be refused now (empty when it is possible)."""
        problems = []
        if self.recorder.fault is not None:
            problems.append(self.recorder.fault)
        for name, worker in self.workers.items():
            if worker.stats.state != CameraState.STREAMING:
                problems.append(f"camera {name!r} is {worker.stats.state.value}"
                                + (f": {worker.stats.error}" if worker.stats.error else ""))
        status = self.controller.status()
        if not status.connected:
            problems.append(f"pulse controller not connected: {status.detail}")
        report = self._sync_for_arming()
        if not report.ok and self.armed_check.refuse_on_fail:
            problems.append(f"sync check failed: {report.detail}")
        elif not report.ok:
            log.warning("arming despite a failed sync check (led.on_check_fail = 'warn'): %s",
                        report.detail)
        need = self.shot_bytes_estimate(window)
        free = shutil.disk_usage(self.settings.shots_dir).free
        if free < need + self.settings.min_free_bytes:
            problems.append(f"disk at {self.settings.shots_dir} has {free / 1e6:.0f} MB free; the shot "
                            f"needs about {need / 1e6:.0f} MB plus {self.settings.min_free_bytes / 1e6:.0f} MB reserve")
        return problems

    def _sync_for_arming(self) -> SyncReport:
        last, at = self.last_sync, self._last_sync_at
        if last is not None and last.ok and time.monotonic() - at <= self.settings.sync_valid_s:
            clocks = clock_check(self)
            if clocks.ok:
                return last
            self.last_sync = clocks
            return clocks
        return self.sync_check()

    def shot_bytes_estimate(self, window: ShotWindow) -> int:
        seconds = (window.pre_trigger_ms + window.post_trigger_ms) / 1000
        rate = sum(max(w.stats.rate_ev_s, self.settings.assumed_rate_ev_s) for w in self.workers.values())
        return int(rate * seconds * EVENT_DTYPE.itemsize * 1.2)

    def arm(self, window: ShotWindow, actor: str) -> str:
        """Arm a new shot; its id. Raises ArmRefused with every reason, or TransitionRefused."""
        with self.machine.lock:
            if self.machine.state != ShotState.IDLE:
                raise TransitionRefused(f"shot {self.machine.shot_id} is {self.machine.state.value}; "
                                        "disarm it first")
        problems = self.arm_problems(window)
        if problems:
            raise ArmRefused(problems)
        shot_id = shot_id_for(window.label)
        while (self.settings.shots_dir / f"{shot_id}.h5").exists() or \
                (self.settings.shots_dir / f"{shot_id}.json").exists():
            shot_id += "x"  # two arms within one second
        try:
            if self.controller.status().armed:  # left armed by a disarm that could not reach it
                self.controller.disarm()
            self.controller.arm()
        except ControllerError as error:
            raise ArmRefused([str(error)]) from None
        self._armed_at = time.monotonic()
        self.machine.begin(shot_id, window, actor, f"armed: {window.label or 'no label'}")
        self.shot_fault = None  # arming checked the disk again
        self.armed_check.start(shot_id)
        return shot_id

    def disarm(self, actor: str, reason: str = "disarm requested") -> bool:
        """Back to idle, keeping whatever was already recorded; False when already idle."""
        try:
            self.machine.transition(ShotState.IDLE, actor, reason,
                                    expect={ShotState.ARMED, ShotState.TRIGGERED, ShotState.RECORDING})
        except TransitionRefused:
            return False
        try:
            self.controller.disarm()
        except ControllerError as error:
            log.error("disarm: %s", error)
        return True

    def fire(self, actor: str) -> None:
        """Ask a simulated controller to fire (the real one fires from its own switch)."""
        with self.machine.lock:
            if self.machine.state != ShotState.ARMED:
                raise TransitionRefused(f"shot is {self.machine.state.value}, not armed")
            shot_id = self.machine.shot_id
        refusal = self.armed_check.fire_refusal(shot_id) if shot_id else None
        if refusal:
            raise TransitionRefused(f"fire refused: {refusal} (station led.on_check_fail)")
        log.info("fire requested by %s", actor)
        self.controller.fire()

    def sync_check(self) -> SyncReport:
        self.last_sync = self.sync_check_fn(self)
        self._last_sync_at = time.monotonic()
        return self.last_sync

    def _on_fire(self, t_master_us: int) -> None:
        with self.machine.lock:
            if self.machine.state != ShotState.ARMED:
                log.warning("fire pulse at %d us while %s: ignored", t_master_us, self.machine.state.value)
                return
            self.machine.fire_time_us = int(t_master_us)
            self.machine.transition(ShotState.TRIGGERED, "controller", f"fire pulse at {t_master_us} us")

    # --- supervision ----------------------------------------------------------------
    def _supervise(self) -> None:
        was_connected, line_faults = True, self.controller.status().line_faults
        while not self._stop.wait(0.1):
            with self.machine.lock:
                state, window = self.machine.state, self.machine.window
            if state == ShotState.ARMED and window is not None and \
                    time.monotonic() - self._armed_at > window.timeout_s:
                self.disarm("timer", f"auto-disarm: no fire pulse within {window.timeout_s:g} s")
            if state == ShotState.IDLE and self._sync_due():
                self.sync_check()
            status = self.controller.status()
            lost = was_connected and not status.connected
            if lost or status.line_faults > line_faults:
                # A drop that healed may still have lost the fire notification.
                fault = f"pulse controller {'lost' if lost else 'line dropped'}: {status.detail}"
                self.fault_log.append(fault)
                self.machine.last_fault = fault
                log.error("%s", fault)
                if state == ShotState.ARMED:
                    self.disarm("system", f"fault: {fault}")
            was_connected, line_faults = status.connected, status.line_faults
            self.watch()

    def watch(self) -> None:
        """One supervision pass's stall check: ping the watchdog while nothing is stalled.

        A stall is logged once, with every thread's stack (where it hangs), and kept in
        the fault log; while it lasts it is among :meth:`faults`; without pings systemd
        restarts the daemon after ``WatchdogSec``."""
        stalled = self.stalls.update(rig_progress(self))
        newly = [line for part, line in stalled.items() if part not in self.stalled]
        for line in newly:
            self.fault_log.append(line)
            log.error("%s; the watchdog pings stop", line)
        if newly:
            with contextlib.suppress(ValueError, OSError):  # stderr without a descriptor
                faulthandler.dump_traceback(all_threads=True)
        if self.stalled and not stalled:
            log.warning("no part stalled any more; the watchdog pings resume")
        self.stalled = stalled
        if not stalled and self.watchdog is not None:
            self.watchdog()

    def _sync_due(self) -> bool:
        """A background sync check keeps a recent pass, so that arming does not wait for the
        LED check's data (60 ms at least): refreshed at half its validity, retried when failed."""
        if self.streaming_cameras() != set(self.workers) or \
                not all(w.clock.locked for w in self.workers.values()):
            return False
        last = self.last_sync
        wait = self.settings.sync_valid_s / 2 if last is not None and last.ok else SYNC_RETRY_S
        return last is None or time.monotonic() - self._last_sync_at >= wait

    # --- shots ----------------------------------------------------------------------
    def _on_shot_closed(self, outcome: ShotOutcome) -> None:
        thread = threading.Thread(target=self._finalize, args=(outcome,),
                                  name=f"finalize-{outcome.shot_id}", daemon=True)
        self._finalizers = [t for t in self._finalizers if t.is_alive()] + [thread]
        thread.start()

    def _finalize(self, outcome: ShotOutcome) -> None:
        try:  # the box latches "fired" until disarmed; the next shot needs it running
            self.controller.disarm()
        except ControllerError as error:
            log.warning("shot %s: resetting the pulse controller: %s", outcome.shot_id, error)
        summary: dict[str, Any] = {
            "shot_id": outcome.shot_id, "label": outcome.window.label,
            "file": outcome.path.name, "fire_time_us": outcome.fire_time_us,
            "window": outcome.window.model_dump(), "ended_by": outcome.ended_by,
            "fault": outcome.fault, "closed_at": _now(),
            "cameras": {name: {"events": outcome.events.get(name, 0),
                               "triggers": outcome.triggers.get(name, 0),
                               "recorder_dropped": outcome.dropped.get(name, 0),
                               "state": self.workers[name].stats.state.value,
                               "error": self.workers[name].stats.error,
                               "clock": self.workers[name].clock.model.model_dump()}
                        for name in self.workers},
            "audit": [t.model_dump(mode="json") for t in self.machine.recent(outcome.shot_id)],
        }
        # (The armed LED check is written into the file: before the analysis opens it.)
        summary["sync_check"] = self.armed_check.record(outcome.shot_id, outcome.path, self.station)
        problems = self._shot_problems(outcome)
        summary["complete"] = not problems
        summary["reason"] = "; ".join(problems) or None
        if outcome.fault is not None:
            self.shot_fault = f"shot {outcome.shot_id} failed: {outcome.fault}"
            self.fault_log.append(self.shot_fault)
            # A writer that failed may leave the file flagged open: clear that now (5 bytes
            # in place, so a full disk allows it) and say what the file holds per camera.
            recovered, reason = self.store.recover_file(outcome.path)
            summary["recovery"] = {"at": _now(), "by": "recorder", "reason": reason,
                                   "file": recovered.model_dump() if recovered else None}
        # Stopping (SIGTERM): the file is closed; the summary must not hold the stop past the
        # unit's TimeoutStopSec, waiting for a stopped extractor or a whole analysis.
        stopping = self._stop.is_set()
        analyse = (not stopping and self.analyzer is not None and outcome.fault is None
                   and outcome.fire_time_us is not None)
        # The offline pass starts now, beside the live side's last fit (its own process).
        pending = None
        if analyse:
            analysis = ThreadPoolExecutor(1, thread_name_prefix="analysis")
            pending = analysis.submit(self.analyzer, outcome.path)
            analysis.shutdown(wait=False)  # (the submitted analysis still runs)
        if self.extractor is not None:
            summary["live"] = self.extractor.shot_summary(outcome.shot_id,
                                                          timeout_s=0.0 if stopping else 30.0)
        if analyse:  # the live side's result now, the offline one when it is done
            self.latest_result = {**summary, "offline_pending": True}
        if stopping:
            summary["offline_error"] = ("the daemon stopped before the offline analysis: "
                                        f"run `fieldrig analyze {outcome.path.name}`")
        elif pending is not None:
            try:
                offline = pending.result()
                summary["offline"] = offline
                if self.extractor is not None:
                    summary["live_vs_offline"] = self.extractor.compare(summary["live"], offline)
            except Exception as error:  # the file stays; the summary says why there is no analysis
                log.exception("shot %s: offline analysis failed", outcome.shot_id)
                summary["offline_error"] = f"{type(error).__name__}: {error}"
            summary["analysed_at"] = _now()
        # Written before it is announced: the page reloads the shot list when the result
        # changes, and must find the shot there.
        unsaved = self.store.write_summary(summary)
        if unsaved:
            self.fault_log.append(unsaved)
        self.latest_result = {**summary, "offline_pending": False}
        self.shots_finalized += 1
        with self.machine.lock:
            if self.machine.state == ShotState.FINALIZING and self.machine.shot_id == outcome.shot_id:
                self.machine.transition(ShotState.IDLE, "recorder", "shot file closed, summary written")

    def _shot_problems(self, outcome: ShotOutcome) -> list[str]:
        """Why a closed shot is not complete: its fault, cameras lost, events lost."""
        problems = ([outcome.fault] if outcome.fault else []) + self._cameras_not_streaming()
        problems += [f"camera {name!r}: {n:,} events lost before the recorder"
                     for name, n in outcome.dropped.items() if n]
        return problems

    def shots(self) -> list[dict[str, Any]]:
        """Every shot's summary, newest first; failed and recovered ones say so."""
        return self.store.list()

    def shot_summary(self, shot_id: str) -> dict[str, Any] | None:
        return self.store.get(shot_id)

    def shot_file(self, shot_id: str) -> Path | None:
        path = self.settings.shots_dir / f"{shot_id}.h5"
        return path if "/" not in shot_id and path.exists() else None

    # --- monitor ----------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        with self.machine.lock:
            shot = {"state": self.machine.state.value, "shot_id": self.machine.shot_id,
                    "fire_time_us": self.machine.fire_time_us,
                    "window": self.machine.window.model_dump() if self.machine.window else None,
                    "last_fault": self.machine.last_fault}
        cameras = {}
        for name, worker in self.workers.items():
            stats = asdict(worker.stats)
            stats["state"] = worker.stats.state.value
            stats["clock"] = worker.clock.model.model_dump() if worker.clock else None
            cameras[name] = stats
        controller: ControllerStatus = self.controller.status()
        return {
            "station": self.station.name, "uptime_s": time.time() - self.started_at,
            "shot": shot, "cameras": cameras, "controller": controller.model_dump(),
            "bus": [asdict(s) for s in self.bus.stats()],
            "recorder": self.recorder.status().model_dump(),
            "live": self.extractor.stats() if self.extractor is not None else None,
            "sync": self.last_sync.model_dump() if self.last_sync else None,
            "shots_finalized": self.shots_finalized, "faults": self.faults(),
            "fault_log": self.fault_log[-20:],
        }

    def _cameras_not_streaming(self) -> list[str]:
        return [f"camera {name!r} {worker.stats.state.value}"
                + (f": {worker.stats.error}" if worker.stats.error else "")
                for name, worker in self.workers.items()
                if worker.stats.state != CameraState.STREAMING]

    def faults(self) -> list[str]:
        """Every reason the rig cannot record a shot well now (empty when healthy):
        cameras not streaming, the pulse controller gone, the recorder process dead, the disk
        below its reserve, the last shot's recording fault, summaries not written, parts
        stalled (the watchdog pings have stopped for them). ``/healthz`` answers 503 with them."""
        reasons = self._cameras_not_streaming()
        controller = self.controller.status()
        if not controller.connected:
            reasons.append(f"pulse controller not connected: {controller.detail}")
        if self.recorder.fault is not None:
            reasons.append(self.recorder.fault)
        try:
            free = shutil.disk_usage(self.settings.shots_dir).free
            if free < self.settings.min_free_bytes:
                reasons.append(f"disk at {self.settings.shots_dir} has {free / 1e6:.0f} MB "
                               f"free, below the {self.settings.min_free_bytes / 1e6:.0f} MB "
                               "reserve")
        except OSError as error:
            reasons.append(f"shots directory {self.settings.shots_dir}: {error}")
        if self.shot_fault:
            reasons.append(self.shot_fault)
        return reasons + self.store.faults() + list(self.stalled.values())

