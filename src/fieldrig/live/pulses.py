"""The fire pulse on the master timeline, from the master camera's own trigger edges.

The pulse controller reports a fire as ``pulse n, offset o us after its rising
edge``. The master camera sees every pulse of the train on its trigger-in, and the
train's width code names each pulse (fieldrig.sync.pulses), so the fire's master
time is the master's rising edge of pulse ``n`` plus ``o``: no host clock involved.
The edges of pulse ``n`` may reach the host after the controller's notification
(USB latency), so :meth:`MasterPulses.fire_time` waits for them a little.
"""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np

from fieldrig.events import empty_triggers
from fieldrig.pulsebox.train import CODE_PERIOD, PulseTrain


class MasterPulses:
    """The master camera's recent trigger edges (master timeline), numbered on demand."""

    def __init__(self, train: PulseTrain, channel: int = 0, keep_us: int = 3_000_000) -> None:
        self.train = train
        self.channel = channel
        self.keep_us = keep_us
        self._chunks: deque[np.ndarray] = deque()
        self._lock = threading.Lock()

    def add(self, triggers: np.ndarray) -> None:
        if not len(triggers):
            return
        with self._lock:
            self._chunks.append(triggers)
            newest = int(triggers["t"][-1])
            while self._chunks and int(self._chunks[0]["t"][-1]) < newest - self.keep_us:
                self._chunks.popleft()

    def _edges(self) -> np.ndarray:
        with self._lock:
            chunks = list(self._chunks)
        return np.concatenate(chunks) if chunks else empty_triggers()

    def rising_edge_of(self, pulse: int) -> int | None:
        """Master time of pulse ``pulse``'s rising edge, if the edges hold it."""
        from fieldrig.sync.pulses import number_pulses

        edges = self._edges()
        if not len(edges):
            return None
        numbered = number_pulses(edges, self.train, self.channel)
        match = np.flatnonzero(numbered.number % CODE_PERIOD == pulse % CODE_PERIOD)
        return int(numbered.t_local[match[-1]]) if match.size else None

    def fire_time(self, pulse: int, offset_us: int, timeout_s: float = 1.0) -> int | None:
        """Master time of a fire ``offset_us`` after pulse ``pulse``; None if not seen in time."""
        deadline = time.monotonic() + timeout_s
        while True:
            edge = self.rising_edge_of(pulse)
            if edge is not None:
                return edge + int(offset_us)
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.01)
