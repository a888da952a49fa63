"""The pre-trigger ring buffer: the last few tens of milliseconds of every camera, in memory.

While armed, the recorder keeps each camera's newest packets spanning at least
``span_us`` of master time; when the fire pulse comes, the part from
``fire - pre_trigger`` onwards goes into the shot file. The span includes a margin
beyond the pre-trigger window because the fire notification arrives after the
cameras have already streamed past the fire time.
"""

from __future__ import annotations

from collections import deque

from fieldrig.events import Packet


class PreTriggerRing:
    """Per-camera packets covering the newest ``span_us`` of master time."""

    def __init__(self, span_us: int) -> None:
        if span_us < 0:
            raise ValueError("span_us must be >= 0")
        self.span_us = span_us
        self._packets: dict[str, deque[Packet]] = {}
        self.events = 0
        self.discarded_events = 0

    def push(self, packet: Packet) -> None:
        queue = self._packets.setdefault(packet.camera, deque())
        queue.append(packet)
        self.events += len(packet.events)
        horizon = packet.t_end - self.span_us
        while len(queue) > 1 and queue[0].t_end <= horizon:
            old = queue.popleft()
            self.events -= len(old.events)
            self.discarded_events += len(old.events)

    def since(self, t_us: int) -> dict[str, list[Packet]]:
        """Per camera, the packets that reach past ``t_us`` (callers clip the first one)."""
        return {camera: [p for p in queue if p.t_end > t_us] for camera, queue in self._packets.items()}

    def oldest_us(self) -> dict[str, int]:
        return {camera: queue[0].t_start for camera, queue in self._packets.items() if queue}

    def clear(self) -> None:
        self._packets.clear()
        self.events = 0
