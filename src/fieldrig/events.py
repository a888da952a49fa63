"""The one event vocabulary of fieldrig.

Every packet, file and kernel uses these dtypes (DESIGN.md, "Events in memory"):
Prophesee's CD layout for change-detection events and a small record for trigger
edges. Times are integer microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

EVENT_DTYPE = np.dtype([("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
"""CD events: pixel column, pixel row, polarity (1 ON, 0 OFF), time in microseconds."""

TRIGGER_DTYPE = np.dtype([("p", "<i2"), ("t", "<i8"), ("id", "<i2")])
"""Trigger edges: polarity (1 rising, 0 falling), time in microseconds, trigger channel."""


def empty_events(n: int = 0) -> np.ndarray:
    """An events array of length ``n`` (uninitialised when ``n`` > 0)."""
    return np.empty(n, EVENT_DTYPE)


def empty_triggers(n: int = 0) -> np.ndarray:
    """A trigger-edge array of length ``n`` (uninitialised when ``n`` > 0)."""
    return np.empty(n, TRIGGER_DTYPE)


def as_events(array: np.ndarray) -> np.ndarray:
    """Check that ``array`` has the CD dtype, converting field-compatible arrays.

    Raises ``TypeError`` naming the missing field when a field is absent.
    """
    if array.dtype == EVENT_DTYPE:
        return array
    names = array.dtype.names or ()
    for name in EVENT_DTYPE.names:
        if name not in names:
            raise TypeError(f"events array lacks field {name!r} (has {names})")
    out = np.empty(len(array), EVENT_DTYPE)
    for name in EVENT_DTYPE.names:
        out[name] = array[name]
    return out


@dataclass(frozen=True)
class PacketStatus:
    """What travels with every packet: how far behind the source is, and what it lost."""

    backlog: int = 0
    """Events waiting in the source after this packet."""
    dropped: int = 0
    """Events the source lost before this packet (cumulative)."""
    temperature_c: float | None = None
    """Sensor temperature where the device reports it."""


@dataclass(frozen=True)
class Packet:
    """One packet from one camera: events and trigger edges over a time span.

    ``t_start``/``t_end`` bound the span this packet covers (end exclusive), so a
    consumer knows time advanced even when a packet holds no event.
    """

    camera: str
    events: np.ndarray
    triggers: np.ndarray
    t_start: int
    t_end: int
    status: PacketStatus = field(default_factory=PacketStatus)
