"""Clock sync while the cameras stream: the same fit as files, over a sliding window.

:class:`ClockTracker` is fed each camera's trigger edges as packets arrive, keeps
the last ``window_s`` seconds of them, and refits a camera's clock when enough new
pulses came in (from either that camera or the master). Between refits the last
model is used, so converting a packet's events costs one multiply-add per event.
"""

from __future__ import annotations

import threading

import numpy as np

from fieldrig.clock import ClockModel
from fieldrig.events import TRIGGER_DTYPE, Packet
from fieldrig.station import Station
from fieldrig.sync.clock_fit import CameraClockFit, ClockFit, fit_clock_report


class _EdgeWindow:
    """One camera's trigger edges of the last ``window_us``, appended in place.

    A packet brings a few edges and the window holds tens of thousands: copying the
    window per packet cost a camera thread ~0.1 ms per 1 ms packet.
    """

    def __init__(self, window_us: int) -> None:
        self.window_us = window_us
        self._buffer = np.empty(4096, TRIGGER_DTYPE)
        self._start = 0
        self._end = 0
        self._newest = np.iinfo(np.int64).min

    def append(self, edges: np.ndarray) -> None:
        n = len(edges)
        if self._end + n > len(self._buffer):
            held = self._end - self._start
            size = len(self._buffer) * (2 if 2 * (held + n) > len(self._buffer) else 1)
            buffer = np.empty(max(size, 2 * (held + n)), TRIGGER_DTYPE)
            buffer[:held] = self._buffer[self._start:self._end]
            self._buffer, self._start, self._end = buffer, 0, held
        self._buffer[self._end:self._end + n] = edges
        self._end += n
        self._newest = max(self._newest, int(edges["t"].max()))
        # Edges come in time order: the ones out of the window are at the front.
        cutoff = self._newest - self.window_us
        t = self._buffer["t"]
        while self._start < self._end and t[self._start] < cutoff:
            self._start += 1

    def edges(self) -> np.ndarray:
        return self._buffer[self._start:self._end]


class ClockTracker:
    """Current local -> master clock model of every camera, from streamed trigger edges."""

    def __init__(self, station: Station, *, window_s: float = 20.0, refit_pulses: int = 500) -> None:
        self.station = station
        self.window_us = int(window_s * 1e6)
        self.refit_edges = 2 * refit_pulses
        """A camera is refitted once this many new edges (two per pulse) arrived."""
        self._edges = {cam.name: _EdgeWindow(self.window_us) for cam in station.camera}
        self._new_edges = dict.fromkeys(self._edges, 0)
        self._fits: dict[str, CameraClockFit] = {}
        self._lock = threading.Lock()

    def feed(self, camera: str, triggers_local: np.ndarray) -> None:
        """Add a packet's trigger edges (local clock) of ``camera``."""
        if camera not in self._edges:
            raise KeyError(f"camera {camera!r} is not in station {self.station.name!r}")
        if len(triggers_local) == 0:
            return
        with self._lock:
            self._edges[camera].append(triggers_local)
            self._new_edges[camera] += len(triggers_local)

    def feed_packet(self, packet: Packet) -> None:
        self.feed(packet.camera, packet.triggers)

    def _refit_if_due(self) -> None:
        master = self.station.master.name
        due = [name for name, n in self._new_edges.items()
               if name not in self._fits or n >= self.refit_edges or
               self._new_edges[master] >= self.refit_edges]
        if not due:
            return
        report = fit_clock_report(self.station, {name: window.edges()
                                                 for name, window in self._edges.items()})
        for name in due:
            candidate = report.cameras[name]
            previous = self._fits.get(name)
            # A failed refit (a gap in the edges, a camera that lost its trigger cable)
            # keeps the last good model but reports the failure.
            if not candidate.ok and previous is not None and previous.model is not None:
                candidate = candidate.model_copy(update={"model": previous.model})
            self._fits[name] = candidate
            self._new_edges[name] = 0
        self._new_edges[master] = 0

    def report(self) -> ClockFit:
        """The latest fit of every camera (refitting those that are due)."""
        with self._lock:
            self._refit_if_due()
            return ClockFit(master=self.station.master.name, cameras=dict(self._fits))

    def model(self, camera: str) -> ClockModel | None:
        """The camera's current clock model, or None until one could be fitted."""
        with self._lock:  # asked once per packet: no ClockFit built for it
            self._refit_if_due()
            fit = self._fits.get(camera)
        return None if fit is None else fit.model

    def to_master(self, camera: str, events: np.ndarray) -> np.ndarray | None:
        """A copy of ``events`` with times on the master timeline (None without a model)."""
        model = self.model(camera)
        if model is None:
            return None
        out = events.copy()
        out["t"] = model.to_master(events["t"])
        return out
