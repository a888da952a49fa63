"""The pre-trigger ring buffer: the last few tens of milliseconds of every camera, in memory.

While armed, the recorder keeps each camera's newest packets spanning at least
``span_us`` of master time; when the fire pulse comes, the part from
``fire - pre_trigger`` onwards goes into the shot file. The span includes a margin
beyond the pre-trigger window because the fire notification arrives after the
cameras have already streamed past the fire time. The live extractor holds what came
while armed the same way, to start its shot at the fire, not at the notice.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Generic, TypeVar

from fieldrig.events import Packet

Entry = TypeVar("Entry")


def _the_packet(entry: Packet) -> Packet:
    return entry


class PreTriggerRing(Generic[Entry]):
    """Per-camera packets covering the newest ``span_us`` of master time.

    It holds packets, or entries that carry one (``packet_of``: the live extractor keeps
    each packet's arrival time with it).
    """

    def __init__(self, span_us: int, packet_of: Callable[[Entry], Packet] = _the_packet,
                 on_discard: Callable[[Packet], None] | None = None) -> None:
        if span_us < 0:
            raise ValueError("span_us must be >= 0")
        self.span_us = span_us
        self.packet_of = packet_of
        self.on_discard = on_discard
        """Called with each packet let go (the recorder counts those of a shot's window)."""
        self._entries: dict[str, deque[Entry]] = {}
        self.events = 0
        self.discarded_events = 0

    def push(self, entry: Entry) -> None:
        packet = self.packet_of(entry)
        queue = self._entries.setdefault(packet.camera, deque())
        queue.append(entry)
        self.events += len(packet.events)
        horizon = packet.t_end - self.span_us
        while len(queue) > 1 and self.packet_of(queue[0]).t_end <= horizon:
            old = self.packet_of(queue.popleft())
            self.events -= len(old.events)
            self.discarded_events += len(old.events)
            if self.on_discard is not None:
                self.on_discard(old)

    def since(self, t_us: int) -> dict[str, list[Entry]]:
        """Per camera, the entries whose packets reach past ``t_us`` (callers clip the first)."""
        return {camera: [e for e in queue if self.packet_of(e).t_end > t_us]
                for camera, queue in self._entries.items()}

    def oldest_us(self) -> dict[str, int]:
        return {camera: self.packet_of(queue[0]).t_start
                for camera, queue in self._entries.items() if queue}

    def clear(self) -> None:
        self._entries.clear()
        self.events = 0
