"""The LED sync check (paper III.A, IV.A): is every slave within the threshold of the master?

After clock sync every camera's events are on the master timeline, so the LED's
flicker transitions must show at the same master time in every view. Per camera:
the marker (Eq. 10-11), its ON and OFF edges, the flicker period; per slave, the
mean difference of its edges from the master's same edges, with the standard
error of that mean. A slave PASSes only when ``|offset| + 2 * uncertainty`` stays
below the threshold (the paper's rig: 10 us), so an offset at the threshold FAILs
even when noise happens to pull the estimate under it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

from fieldrig.clock import ClockModel
from fieldrig.errors import FieldrigError
from fieldrig.station import Camera, Station
from fieldrig.sync.clock_fit import ClockFit
from fieldrig.sync.led import (
    DEFAULT_HALF_WINDOW,
    FlickerEdges,
    LedMarker,
    find_led_marker,
    fit_period,
    flicker_edges,
    marker_events,
)

DEFAULT_THRESHOLD_US = 10.0
COVERAGE = 2.0
"""Uncertainties count this many standard errors against the threshold (about 95 %)."""
SEARCH_RADIUS_PX = 40.0
"""The marker is searched this far from where the station puts the LED."""
PERIOD_TOLERANCE = 0.01
"""A flicker period off the LED's by more than this fraction is not the LED (or a bad clock)."""
MIN_EDGES = 10
"""Fewest flicker edges matched with the master for an offset."""


class CameraSync(BaseModel):
    """The sync check of one camera."""

    model_config = ConfigDict(frozen=True)

    camera: str
    role: Literal["master", "slave"]
    status: Literal["PASS", "FAIL"]
    reason: str = ""
    led_px: tuple[float, float] | None = None
    """LED marker found (sub-pixel, Eq. 11)."""
    expected_px: tuple[float, float] | None = None
    """Where the station's LED position projects."""
    led_events: int = 0
    flicker_period_us: float | None = None
    flicker_period_error_pct: float | None = None
    """Measured minus nominal period, in percent of nominal."""
    edges: int = 0
    """Flicker edges (ON and OFF) matched with the master."""
    offset_us: float | None = None
    """Slave edges minus master edges, mean (master: 0)."""
    uncertainty_us: float | None = None
    """Standard error of the offset."""
    bound_us: float | None = None
    """The 95 % bound the rule holds against the threshold: |offset| + 2 * uncertainty."""
    clock_method: str | None = None
    clock_residual_rms_us: float | None = None


class SyncReport(BaseModel):
    """The sync check of a station: one row per camera, PASS only if every camera passes."""

    model_config = ConfigDict(frozen=True)

    master: str
    threshold_us: float
    flicker_hz: float
    window_us: tuple[int, int]
    cameras: dict[str, CameraSync]

    @property
    def passed(self) -> bool:
        return all(c.status == "PASS" for c in self.cameras.values())

    @property
    def status(self) -> Literal["PASS", "FAIL"]:
        return "PASS" if self.passed else "FAIL"

    @property
    def rule(self) -> str:
        return (f"PASS when |offset| + {COVERAGE:g} sigma (the 95 % bound) < "
                f"{self.threshold_us:g} us, for every slave")

    def to_json_dict(self) -> dict:
        return {"status": self.status, "rule": self.rule, **self.model_dump(mode="json")}

    def table(self) -> str:
        """The report as text for a terminal."""
        head = (f"{'camera':<10} {'role':<6} {'LED x':>8} {'LED y':>8} {'period us':>10} "
                f"{'offset us':>10} {'+-':>6} {'95% bnd':>8} {'clock rms':>9}  status")
        lines = [head, "-" * len(head)]
        for c in self.cameras.values():
            x, y = c.led_px if c.led_px else (None, None)
            lines.append(
                f"{c.camera:<10} {c.role:<6} {_num(x, 2):>8} {_num(y, 2):>8} "
                f"{_num(c.flicker_period_us, 3):>10} {_num(c.offset_us, 2):>10} "
                f"{_num(c.uncertainty_us, 2):>6} {_num(c.bound_us, 2):>8} "
                f"{_num(c.clock_residual_rms_us, 2):>9}  "
                f"{c.status}{': ' + c.reason if c.reason else ''}")
        lines.append(f"rule: {self.rule}")
        lines.append(f"sync check {self.status} (threshold {self.threshold_us:g} us, "
                     f"LED {self.flicker_hz:g} Hz, master {self.master!r})")
        return "\n".join(lines)


def _num(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


class _View:
    """What one camera's events show of the LED."""

    def __init__(self, marker: LedMarker | None, on: FlickerEdges | None, off: FlickerEdges | None,
                 period: tuple[float, float] | None, problem: str = "") -> None:
        self.marker, self.on, self.off, self.period, self.problem = marker, on, off, period, problem


def sync_check(station: Station, events: Mapping[str, np.ndarray], clocks: Mapping[str, ClockModel],
               threshold_us: float = DEFAULT_THRESHOLD_US, *, clock_fit: ClockFit | None = None,
               q: int = DEFAULT_HALF_WINDOW) -> SyncReport:
    """Check sync with the LED. ``events``: each camera's events on the master timeline.

    ``clocks`` are the models that put them there (reported per camera); a camera
    without one, or with a failed entry in ``clock_fit``, FAILs with that reason.
    """
    if station.led is None:
        raise FieldrigError(f"station {station.name!r} has no [led] table: the sync check needs the LED")
    period_nominal = 1e6 / station.led.flicker_hz
    master = station.master
    window = _window(events)
    t_ref = float(window[0])
    views = {cam.name: _view(cam, events.get(cam.name), station, period_nominal, t_ref, q)
             for cam in station.camera}
    # Slaves take the master's burst phases, wrapped to within half a period, so the
    # same LED transition gets the same period number in every view.
    master_view = views[master.name]
    for cam in station.camera:
        if cam.name != master.name:
            views[cam.name] = _align(views[cam.name], master_view, period_nominal)
    rows = {}
    for cam in station.camera:
        rows[cam.name] = _row(cam, views[cam.name], master_view, station, clocks, clock_fit,
                              threshold_us, period_nominal)
    return SyncReport(master=master.name, threshold_us=threshold_us,
                      flicker_hz=station.led.flicker_hz, window_us=window, cameras=rows)


def _window(events: Mapping[str, np.ndarray]) -> tuple[int, int]:
    starts = [int(e["t"][0]) for e in events.values() if len(e)]
    ends = [int(e["t"][-1]) for e in events.values() if len(e)]
    return (min(starts), max(ends)) if starts else (0, 0)


def _expected(cam: Camera, station: Station) -> tuple[float, float] | None:
    u, v, z = cam.project(np.asarray(station.led.position_m))
    if z <= 0 or not cam.in_frame(u, v):
        return None
    return float(u), float(v)


def _view(cam: Camera, events: np.ndarray | None, station: Station, period_us: float,
          t_ref: float, q: int) -> _View:
    expected = _expected(cam, station)
    if expected is None:
        return _View(None, None, None, None, "the LED is not in view of this camera")
    if events is None or len(events) == 0:
        return _View(None, None, None, None, "no events in the check window")
    marker = find_led_marker(events, cam.width, cam.height, period_us, q,
                             search=(*expected, SEARCH_RADIUS_PX))
    if marker is None:
        return _View(None, None, None, None,
                     f"no flickering LED within {SEARCH_RADIUS_PX:g} px of its expected position "
                     f"({expected[0]:.1f}, {expected[1]:.1f})")
    near = marker_events(events, marker, q)
    on = flicker_edges(near, 1, t_ref, period_us)
    off = flicker_edges(near, 0, t_ref, period_us)
    period = fit_period(on if len(on.k) >= len(off.k) else off)
    return _View(marker, on, off, period)


def _align(view: _View, master: _View, period_us: float) -> _View:
    if view.on is None or master.on is None or master.off is None:
        return view
    aligned = []
    for mine, theirs in ((view.on, master.on), (view.off, master.off)):
        if not np.isfinite(mine.phase_us) or not np.isfinite(theirs.phase_us):
            aligned.append(mine)
            continue
        shift = (mine.phase_us - theirs.phase_us + period_us / 2) % period_us - period_us / 2
        phase = theirs.phase_us + shift
        aligned.append(FlickerEdges(mine.polarity, mine.k + _cycle_shift(mine.phase_us, phase, period_us),
                                    mine.t, phase))
    return _View(view.marker, aligned[0], aligned[1], view.period, view.problem)


def _cycle_shift(phase: float, aligned_phase: float, period_us: float) -> int:
    """Whole periods between a burst numbered at ``phase`` and at ``aligned_phase``."""
    return int(np.rint((phase - aligned_phase) / period_us))


def _row(cam: Camera, view: _View, master_view: _View, station: Station,
         clocks: Mapping[str, ClockModel], clock_fit: ClockFit | None, threshold_us: float,
         period_nominal: float) -> CameraSync:
    clock = clocks.get(cam.name)
    fields: dict = {"camera": cam.name, "role": cam.role, "expected_px": _expected(cam, station),
                    "clock_method": clock.method if clock else None,
                    "clock_residual_rms_us": clock.residual_rms_us if clock else None}
    if view.marker is not None:
        fields.update(led_px=(view.marker.x, view.marker.y), led_events=view.marker.events)
    if view.period is not None:
        fields.update(flicker_period_us=view.period[0],
                      flicker_period_error_pct=100 * (view.period[0] - period_nominal) / period_nominal)

    def fail(reason: str) -> CameraSync:
        return CameraSync(status="FAIL", reason=reason, **fields)

    fit = clock_fit.cameras.get(cam.name) if clock_fit else None
    if fit is not None and not fit.ok:
        return fail(f"clock sync failed: {fit.reason}")
    if clock is None:
        return fail("no clock model for this camera")
    if view.problem:
        return fail(view.problem)
    if view.period is None:
        return fail("too few flicker edges to measure the LED period")
    error = abs(view.period[0] - period_nominal) / period_nominal
    if error > PERIOD_TOLERANCE:
        return fail(f"flicker period {view.period[0]:.2f} us is {100 * error:.2f} % off the LED's "
                    f"{period_nominal:.2f} us: not the LED, or a wrong clock model")
    if cam.role == "master":
        return CameraSync(status="PASS", offset_us=0.0, uncertainty_us=0.0, bound_us=0.0,
                          edges=len(view.on.k) + len(view.off.k), **fields)
    if master_view.problem or master_view.on is None:
        return fail(f"no reference: master {station.master.name!r}: {master_view.problem or 'no LED edges'}")
    differences = np.concatenate([_matched(view.on, master_view.on), _matched(view.off, master_view.off)])
    fields["edges"] = len(differences)
    if len(differences) < MIN_EDGES:
        return fail(f"only {len(differences)} flicker edges match the master's (need {MIN_EDGES})")
    offset = float(differences.mean())
    uncertainty = float(differences.std(ddof=1) / np.sqrt(len(differences)))
    bound = abs(offset) + COVERAGE * uncertainty
    fields.update(offset_us=offset, uncertainty_us=uncertainty, bound_us=bound)
    if bound >= threshold_us:
        return fail(f"offset {offset:+.2f} +- {uncertainty:.2f} us from master "
                    f"{station.master.name!r}: |offset| + {COVERAGE:g} sigma = {bound:.2f} us "
                    f"reaches the {threshold_us:g} us threshold")
    return CameraSync(status="PASS", **fields)


def _matched(mine: FlickerEdges, master: FlickerEdges) -> np.ndarray:
    _, i, j = np.intersect1d(mine.k, master.k, assume_unique=True, return_indices=True)
    return mine.t[i] - master.t[j]
