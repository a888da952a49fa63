"""The simulated rig: every camera's events and trigger edges, window by window.

One generator serves offline shots and the live daemon: :meth:`SimRig.window`
returns what a camera emits while the master clock is in ``[t0, t1)``, in that
camera's LOCAL clock. Every event and edge is a function of the seed alone, so
consecutive windows concatenate to exactly what one large window gives.
"""

from __future__ import annotations

import threading
import zlib

import numpy as np

from fieldrig.clock import ClockModel
from fieldrig.events import TRIGGER_DTYPE
from fieldrig.pulsebox.train import PulseTrain
from fieldrig.station import Camera, Station

from . import _kernels
from .config import SimConfig, SimError
from .scene import Front
from .sensor import SensorModel
from .truth import ShotTruth

DEFAULT_CHARGE_KG = 0.6
"""The paper's charge, used when neither the config nor the station gives one."""
_CLOCK, _MISSED = 11, 12
TRIGGER_BLOCK_US = 100_000


class SimRig:
    """The blast scene, the cameras and the pulse controller of one station, simulated."""

    def __init__(self, station: Station, config: SimConfig | None = None,
                 seed: int | None = None) -> None:
        config = config or SimConfig()
        if seed is not None:
            config = config.model_copy(update={"seed": seed})
        self.station = station
        self.config = config
        self._check_camera_names()
        charge = config.charge_kg or station.blast.charge_kg or DEFAULT_CHARGE_KG
        self.front = Front(center=station.blast.center, charge_kg=float(charge),
                           ground_z_m=station.blast.ground_z_m, asymmetry=config.asymmetry,
                           asymmetry_order=config.asymmetry_order,
                           asymmetry_axis=tuple(config.asymmetry_axis))
        self.train = PulseTrain(station.controller.pulse_period_us, station.controller.pulse_width_us)
        self.clocks = {cam.name: self._true_clock(cam) for cam in station.camera}
        self._detonation_us = config.detonation_time_us
        led = station.led if config.led else None
        self._led_position = None if led is None else np.asarray(led.position_m, float)
        self._led_period_us = 1e6 / led.flicker_hz if led else 0.0
        self._sensors: dict[str, SensorModel] = {}
        self._trigger_blocks: dict[str, tuple[int, np.ndarray, np.ndarray]] = {}
        """Per camera, the last block of edges: (block number, master times, edges)."""
        self._sensors_lock = threading.Lock()
        self._sensor_locks: dict[str, threading.Lock] = {}

    def _check_camera_names(self) -> None:
        known = set(self.station.cameras)
        for key, names in (("clocks", set(self.config.clocks)),
                           ("faults", self.config.faults.cameras())):
            unknown = sorted(names - known)
            if unknown:
                raise SimError(f"sim.{key}: unknown camera(s) {unknown}; the station has "
                               f"{sorted(known)}")

    def _true_clock(self, camera: Camera) -> ClockModel:
        """Master and cable-synced cameras share the master clock; slaves drift."""
        if camera.role == "master" or camera.sync == "cable" or self.config.clock_source == "cable":
            return ClockModel(method="truth")
        given = self.config.clocks.get(camera.name)
        rng = np.random.default_rng([self.config.seed, zlib.crc32(camera.name.encode()), _CLOCK])
        offset = -rng.uniform(0.0, self.config.max_offset_s) * 1e6
        drift = rng.uniform(-self.config.max_drift_ppm, self.config.max_drift_ppm)
        if given is not None and given.offset_us is not None:
            offset = given.offset_us
        if given is not None and given.drift_ppm is not None:
            drift = given.drift_ppm
        return ClockModel(offset_us=float(offset), drift_ppm=float(drift), method="truth")

    # -- the parts ---------------------------------------------------------------
    def sensor(self, camera: str) -> SensorModel:
        """The camera's pixel model (built on first use: it is the expensive part)."""
        with self._sensors_lock:  # one lock per camera: sensors build in parallel, each once
            lock = self._sensor_locks.setdefault(camera, threading.Lock())
        with lock:
            if camera not in self._sensors:
                cam = self._camera(camera)
                self._sensors[camera] = SensorModel(cam, self.front, self.config,
                                                    self._led_position, self._led_period_us)
        return self._sensors[camera]

    def _camera(self, name: str) -> Camera:
        try:
            return self.station.cameras[name]
        except KeyError:
            raise SimError(f"no camera {name!r} in station {self.station.name!r} "
                           f"(has {sorted(self.station.cameras)})") from None

    @property
    def detonation_time_us(self) -> int | None:
        return self._detonation_us

    def detonate(self, t_master_us: int) -> None:
        """Arm the blast at master time ``t_master_us``; windows before it hold none of it.

        Windows already returned are not revised: call this before asking for windows
        that reach the detonation.
        """
        self._detonation_us = int(t_master_us)

    # -- windows -----------------------------------------------------------------
    def window(self, camera: str, t0_master_us: int, t1_master_us: int
               ) -> tuple[np.ndarray, np.ndarray]:
        """``(events, triggers)`` the camera emits while the master clock is in [t0, t1),
        timestamped by its LOCAL clock, each sorted by time."""
        t0, t1 = int(t0_master_us), int(t1_master_us)
        if t1 < t0:
            raise SimError(f"window [{t0}, {t1}) us ends before it starts")
        clock = self.clocks[self._camera(camera).name]
        events = self.sensor(camera).events(t0, t1, self._detonation_us, self.led_epoch_us,
                                            clock)
        return events, self._triggers(camera, t0, t1)

    def triggers(self, camera: str, t0_master_us: int, t1_master_us: int) -> np.ndarray:
        """The camera's trigger edges of :meth:`window` alone (LOCAL clock, time-sorted):
        the same scene seen with another train needs no new events."""
        return self._triggers(self._camera(camera).name, int(t0_master_us), int(t1_master_us))

    def prerender(self, camera: str) -> None:
        """Build the camera's sensor and render its blast once (SensorModel.prerender), so
        that windows after a detonation are slices. Call it before the windows that
        need speed (the live path); one large window gains nothing from it."""
        self.sensor(camera).prerender()

    @property
    def led_epoch_us(self) -> float:
        """The pulse box drives the LED, so its rising edges are in phase with pulse 0."""
        return float(self.config.pulse_epoch_us)

    @staticmethod
    def master_to_local(clock: ClockModel, t_master: np.ndarray) -> np.ndarray:
        """Integer local microseconds a camera stamps on something at ``t_master``."""
        return np.rint(clock.to_local(t_master)).astype(np.int64)

    def _triggers(self, camera: str, t0: int, t1: int) -> np.ndarray:
        """The camera's edges with master time in [t0, t1): short windows (the live path's
        1 ms packets) slice a cached block of TRIGGER_BLOCK_US instead of redoing the train."""
        if t1 - t0 >= TRIGGER_BLOCK_US:
            return self._trigger_edges(camera, t0, t1)[1]
        pieces = []
        for block in range(t0 // TRIGGER_BLOCK_US, (t1 - 1) // TRIGGER_BLOCK_US + 1):
            cached = self._trigger_blocks.get(camera)
            if cached is None or cached[0] != block:
                start = block * TRIGGER_BLOCK_US
                cached = (block, *self._trigger_edges(camera, start, start + TRIGGER_BLOCK_US))
                self._trigger_blocks[camera] = cached
            _, master_t, edges = cached
            lo, hi = np.searchsorted(master_t, [t0, t1])
            pieces.append(edges[lo:hi])
        return pieces[0] if len(pieces) == 1 else np.concatenate(pieces)

    def _trigger_edges(self, camera: str, t0: int, t1: int) -> tuple[np.ndarray, np.ndarray]:
        """(master times, edges) of the camera's trigger edges in [t0, t1), time-sorted."""
        faults = self.config.faults
        if camera in faults.disconnected_trigger or self.config.clock_source in ("cable", "none"):
            return np.zeros(0, np.int64), np.zeros(0, TRIGGER_DTYPE)
        epoch = self.config.pulse_epoch_us
        longest = 2 * self.train.width_us
        first, count = self.train.pulses_between(t0 - epoch - longest, t1 - epoch)
        numbers = np.arange(first, first + count, dtype=np.int64)
        rise = epoch + self.train.rising_edges(first, count)
        fall = rise + self._widths(numbers)
        missed = faults.missed_pulses.get(camera, 0.0)
        if missed > 0:
            base = np.uint64((self.config.seed << 32) ^ zlib.crc32(camera.encode()) ^ _MISSED)
            keys = _kernels.stream_keys(base, numbers, 1)
            # The top 53 bits of a key, as a uniform in [0, 1): missed if below the fraction
            keep = (keys >> np.uint64(11)).astype(float) / 2.0**53 >= missed
            rise, fall = rise[keep], fall[keep]
        t = np.stack([rise, fall], axis=1).ravel()
        p = np.tile(np.array([1, 0], np.int16), len(rise))
        inside = (t >= t0) & (t < t1)
        out = np.zeros(int(inside.sum()), TRIGGER_DTYPE)
        out["p"] = p[inside]
        # Continuous until the one rounding: a 7.3 us residual is 7.3 us on average over
        # the edges (their fractional local times spread with the offset and drift).
        local = self.clocks[camera].to_local(t[inside]) + faults.trigger_residual_us.get(camera, 0.0)
        out["t"] = np.rint(local).astype(np.int64)
        out["id"] = self._camera(camera).trigger_channel
        return t[inside], out

    def _widths(self, numbers: np.ndarray) -> np.ndarray:
        """Pulse widths: the code's (coded train), or all alike (plain; pulse 0 twice as
        wide when it is a marker)."""
        if self.config.clock_source == "coded":
            return self.train.widths(int(numbers[0]), len(numbers)) if len(numbers) else numbers
        widths = np.full(len(numbers), self.train.width_us, np.int64)
        if self.config.plain_marker:
            widths[numbers == 0] *= 2
        return widths

    # -- truth -------------------------------------------------------------------
    @property
    def truth(self) -> ShotTruth:
        """What happened (and will happen) in this rig."""
        led = self.station.led
        return ShotTruth(
            station=self.station.to_toml_dict(), seed=self.config.seed,
            detonation_time_us=self._detonation_us, charge_kg=self.front.charge_kg,
            center_m=[float(c) for c in self.front.center], ground_z_m=self.front.ground_z_m,
            asymmetry=self.front.asymmetry, asymmetry_order=self.front.asymmetry_order,
            asymmetry_axis=list(self.front.asymmetry_axis), clocks=dict(self.clocks),
            trigger_residual_us=dict(self.config.faults.trigger_residual_us),
            led_position_m=None if led is None or not self.config.led else list(led.position_m),
            led_flicker_hz=None if led is None or not self.config.led else led.flicker_hz,
            led_epoch_us=self.led_epoch_us, pulse_period_us=self.train.period_us,
            pulse_width_us=self.train.width_us, pulse_epoch_us=self.config.pulse_epoch_us,
            config=self.config.model_dump(mode="json"))
