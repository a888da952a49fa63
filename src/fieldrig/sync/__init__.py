"""Clock sync from the controller's coded pulse train, and the LED sync check.

docs/sync.md describes the method. What other modules call:
- :func:`fit_clocks` / :func:`fit_clock_report`: trigger edges (local) -> ClockModel per camera;
- :func:`place_clocks`: a recording per camera -> its ClockPlacement by the station's
  ``sync`` source (coded or plain train, cable, flash, auto), never raising;
- :class:`ClockTracker`: the same while packets stream;
- :func:`sync_check`: events on the master timeline -> :class:`SyncReport` (PASS/FAIL).
"""

from fieldrig.sync.check import CameraSync, SyncReport, sync_check
from fieldrig.sync.clock_fit import (
    CameraClockFit,
    ClockFit,
    SyncError,
    fit_clock_report,
    fit_clocks,
)
from fieldrig.sync.led import LedMarker, find_led_marker
from fieldrig.sync.sources import ClockPlacements, Recording, place_clocks
from fieldrig.sync.tracker import ClockTracker

__all__ = [
    "CameraClockFit",
    "CameraSync",
    "ClockFit",
    "ClockPlacements",
    "ClockTracker",
    "LedMarker",
    "Recording",
    "SyncError",
    "SyncReport",
    "find_led_marker",
    "fit_clock_report",
    "fit_clocks",
    "place_clocks",
    "sync_check",
]
