"""Place every camera's clock on the master timeline with the best source its recording holds.

Sources (docs/sync.md), per camera by its station ``sync`` key:
- ``pulse``: the pulse box's coded train (fieldrig.sync.clock_fit);
- ``plain``: a periodic train without a code, pulses numbered from a common start
  (a marker pulse, or the first pulse after a quiet lead-in) where that is
  unambiguous, then fitted like the coded train;
- ``cable``: timestamps already common (identity), checked against the master's
  edges when both have some;
- ``flash``: the offset between the cameras' firelight onsets (fieldrig.sync.flash);
- ``auto``: ``pulse``, else ``plain``, else ``flash``: the first that places the camera.

Nothing here raises for a camera that cannot be placed: it is ``unplaced`` with the
reason of every source tried, and the caller decides (``fieldrig analyze`` keeps its
per-view results; ``--strict-sync`` refuses).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from fieldrig.clock import ClockModel, ClockPlacement
from fieldrig.pulsebox.train import PulseTrain
from fieldrig.station import Camera, Station
from fieldrig.sync._kernels import assign_slots
from fieldrig.sync.clock_fit import (
    CABLE_TOLERANCE_US,
    MAX_RESIDUAL_RMS_US,
    MIN_MATCHED,
    ClockFit,
    SyncError,
    fit_clock_report,
    robust_line_fit,
)
from fieldrig.sync.flash import QUANTUM_US, FlashOnset, find_flash_onset
from fieldrig.sync.pulses import GRID_TOLERANCE, MAX_GAP_PULSES, NumberedPulses, rising_widths

AUTO_ORDER = ("pulse", "plain", "flash")
LEAD_IN_PERIODS = 1.2
"""A plain train's first pulse is pulse 0 only if the recording ran this many periods
before it: a pulse before it would have been recorded."""
FLASH_AGREEMENT_SIGMAS = 3.0
"""A plain train's placement must agree with the firelight's within this many of the
flash's uncertainties (when both are there): a pulse missed at the start shows."""


@dataclass(frozen=True)
class Recording:
    """What one camera recorded, on its own clock: events (time-sorted) and trigger edges."""

    events: np.ndarray | None
    triggers: np.ndarray


class ClockPlacements(dict[str, ClockPlacement]):
    """Camera -> its :class:`ClockPlacement`; the clock fit of the coded train alongside."""

    def __init__(self, master: str, placements: Mapping[str, ClockPlacement],
                 coded: ClockFit | None = None) -> None:
        super().__init__(placements)
        self.master = master
        self.coded = coded

    @property
    def placed(self) -> set[str]:
        return {name for name, p in self.items() if p.ok}

    @property
    def unplaced(self) -> dict[str, str]:
        return {name: p.reason for name, p in self.items() if not p.ok}

    @property
    def models(self) -> dict[str, ClockModel]:
        return {name: p.model for name, p in self.items() if p.model is not None}

    def raise_if_unplaced(self) -> None:
        """Today's refusal (``--strict-sync``): SyncError naming every unplaced camera."""
        if self.unplaced:
            raise SyncError("clock sync failed: " + "; ".join(
                f"camera {name!r}: {reason}" for name, reason in self.unplaced.items()))


def place_clocks(station: Station, recordings: Mapping[str, Recording]) -> ClockPlacements:
    """Each station camera's clock placement (cameras without a recording are skipped)."""
    context = _Context(station, recordings)
    master = station.master
    out: dict[str, ClockPlacement] = {}
    for cam in station.camera:
        if cam.name not in recordings:
            continue
        if cam.name == master.name:
            out[cam.name] = ClockPlacement(source="identity", status="ok", offset_us=0.0,
                                           uncertainty_us=0.0, drift_ppm=0.0, reference_us=0.0,
                                           requested=cam.sync, model=ClockModel(method="identity"))
        else:
            out[cam.name] = context.place(cam)
    return ClockPlacements(master.name, out, context.coded)


class _Context:
    """What the sources share: the master's pulses and flash, computed once when asked."""

    def __init__(self, station: Station, recordings: Mapping[str, Recording]) -> None:
        self.station = station
        self.recordings = recordings
        self.train = PulseTrain(station.controller.pulse_period_us, station.controller.pulse_width_us)
        self.master = station.master
        self._coded: ClockFit | None = None
        self._plain: dict[str, NumberedPulses | str] = {}
        self._flash: dict[str, FlashOnset | None] = {}

    @property
    def coded(self) -> ClockFit | None:
        return self._coded

    def coded_fit(self) -> ClockFit:
        if self._coded is None:
            self._coded = fit_clock_report(self.station, {
                name: rec.triggers for name, rec in self.recordings.items()})
        return self._coded

    def plain_pulses(self, cam: Camera) -> NumberedPulses | str:
        if cam.name not in self._plain:
            rec = self.recordings[cam.name]
            start = int(rec.events["t"][0]) if rec.events is not None and len(rec.events) else None
            self._plain[cam.name] = number_plain(rec.triggers, self.train, cam.trigger_channel, start)
        return self._plain[cam.name]

    def onset(self, name: str) -> FlashOnset | None:
        if name not in self._flash:
            events = self.recordings[name].events
            self._flash[name] = None if events is None else find_flash_onset(events["t"])
        return self._flash[name]

    # -- the sources -------------------------------------------------------------
    def place(self, cam: Camera) -> ClockPlacement:
        if cam.sync == "cable":
            return self.cable(cam)
        tried = AUTO_ORDER if cam.sync == "auto" else (cam.sync,)
        reasons = []
        for source in tried:
            placement = getattr(self, source)(cam)
            if placement.ok:
                if reasons:  # say what auto passed over
                    placement = placement.model_copy(update={"reason": "; ".join(reasons)})
                return placement
            reasons.append(f"{source}: {placement.reason}")
        return ClockPlacement(source=tried[-1], status="unplaced", requested=cam.sync,
                              reason="; ".join(reasons) if len(reasons) > 1 else
                              reasons[0].split(": ", 1)[1])

    def pulse(self, cam: Camera) -> ClockPlacement:
        fit = self.coded_fit().cameras[cam.name]
        return _from_fit("pulse", cam, fit.ok, fit.model, fit.reason, fit.residual_rms_us,
                         fit.pulses_matched)

    def plain(self, cam: Camera) -> ClockPlacement:
        mine, theirs = self.plain_pulses(cam), self.plain_pulses(self.master)
        if isinstance(mine, str):
            return _unplaced("plain", cam, mine)
        if isinstance(theirs, str):
            return _unplaced("plain", cam, f"master {self.master.name!r}: {theirs}")
        _, i, j = np.intersect1d(mine.number, theirs.number, assume_unique=True, return_indices=True)
        if len(i) < MIN_MATCHED:
            return _unplaced("plain", cam, f"only {len(i)} pulses numbered in common with the "
                                           f"master {self.master.name!r} (need {MIN_MATCHED})")
        model, residuals = robust_line_fit(mine.t_local[i], theirs.t_local[j])
        model = model.model_copy(update={"method": "plain"})
        rms = float(np.sqrt(np.mean(residuals**2)))
        if rms > MAX_RESIDUAL_RMS_US:
            return _unplaced("plain", cam, f"clock fit residual {rms:.2f} us rms exceeds "
                                           f"{MAX_RESIDUAL_RMS_US} us: the pulses do not line up")
        flash_mine, flash_master = self.onset(cam.name), self.onset(self.master.name)
        if flash_mine is not None and flash_master is not None:
            by_flash = flash_master.t_us - flash_mine.t_us
            by_train = float(model.to_master(np.array([round(flash_mine.t_us)]))[0]) - round(flash_mine.t_us)
            sigma = np.hypot(flash_mine.uncertainty_us, flash_master.uncertainty_us)
            if abs(by_train - by_flash) > FLASH_AGREEMENT_SIGMAS * sigma + 1.0:
                periods = (by_train - by_flash) / self.train.period_us
                return _unplaced("plain", cam, (
                    f"the numbered train disagrees with the firelight onsets by "
                    f"{by_train - by_flash:+.1f} us ({periods:+.2f} periods; flash +- {sigma:.1f} us): "
                    f"a pulse missed at the start?"))
        return _from_fit("plain", cam, True, model, "", rms, len(residuals))

    def cable(self, cam: Camera) -> ClockPlacement:
        model = ClockModel(method="cable")
        fields = {"source": "cable", "status": "ok", "offset_us": 0.0, "drift_ppm": 0.0,
                  "reference_us": 0.0, "requested": cam.sync, "model": model}
        mine = self.recordings[cam.name].triggers
        theirs = self.recordings[self.master.name].triggers
        t_mine = _rising(mine, cam.trigger_channel)
        t_master = _rising(theirs, self.master.trigger_channel)
        if len(t_mine) == 0 or len(t_master) == 0:
            return ClockPlacement(**fields, reason=(
                "timestamps taken as common (sync cable); no trigger edges on "
                f"{'this camera' if len(t_mine) == 0 else 'the master'} to check them by"))
        difference = _nearest_differences(t_mine, t_master, self.train.period_us / 2)
        if len(difference) < MIN_MATCHED:
            return _unplaced("cable", cam, f"only {len(difference)} trigger edges line up with the "
                                           f"master's within half a period: not locked by a cable")
        mean, rms = float(difference.mean()), float(np.sqrt(np.mean(difference**2)))
        if abs(mean) > CABLE_TOLERANCE_US or rms > CABLE_TOLERANCE_US:
            return _unplaced("cable", cam, (
                f"sync cable not locking: trigger edges differ from the master by {mean:+.1f} us "
                f"on average ({rms:.1f} us rms), tolerance {CABLE_TOLERANCE_US} us"))
        uncertainty = float(np.hypot(rms / np.sqrt(len(difference)), abs(mean)))
        return ClockPlacement(**{**fields, "model": model.model_copy(update={
            "residual_rms_us": rms, "edges_used": len(difference)})}, uncertainty_us=uncertainty)

    def flash(self, cam: Camera) -> ClockPlacement:
        mine, theirs = self.onset(cam.name), self.onset(self.master.name)
        if mine is None:
            return _unplaced("flash", cam, "no firelight flash found in its events")
        if theirs is None:
            return _unplaced("flash", cam, f"no firelight flash found in the master "
                                           f"{self.master.name!r}'s events")
        offset = theirs.t_us - mine.t_us
        uncertainty = float(np.hypot(mine.uncertainty_us, theirs.uncertainty_us))
        model = ClockModel(offset_us=offset, reference_us=mine.t_us, method="flash")
        return ClockPlacement(source="flash", status="ok", offset_us=offset, uncertainty_us=uncertainty,
                              drift_ppm=0.0, reference_us=mine.t_us, requested=cam.sync, model=model)


def _unplaced(source: str, cam: Camera, reason: str) -> ClockPlacement:
    return ClockPlacement(source=source, status="unplaced", reason=reason, requested=cam.sync)


def _from_fit(source: str, cam: Camera, ok: bool, model: ClockModel | None, reason: str,
              rms: float | None, matched: int) -> ClockPlacement:
    """A placement from a fitted line: the offset's uncertainty is its standard error, in
    quadrature with the stamping quantum (over a short recording the edges' fractions of
    a microsecond barely change, so rounding does not average out)."""
    if not ok or model is None:
        return _unplaced(source, cam, reason)
    uncertainty = None if rms is None or matched < 2 else float(np.hypot(rms / np.sqrt(matched),
                                                                         QUANTUM_US))
    return ClockPlacement(source=source, status="ok", offset_us=model.offset_us,
                          uncertainty_us=uncertainty, drift_ppm=model.drift_ppm,
                          reference_us=model.reference_us, requested=cam.sync, model=model,
                          reason=reason)


def _rising(triggers: np.ndarray, channel: int) -> np.ndarray:
    edges = triggers[(triggers["id"] == channel) & (triggers["p"] == 1)]
    return np.sort(edges["t"].astype(np.int64))


def _nearest_differences(t: np.ndarray, reference: np.ndarray, within: float) -> np.ndarray:
    """``t - nearest reference`` for each ``t`` with a reference edge within ``within``."""
    j = np.clip(np.searchsorted(reference, t), 1, len(reference) - 1) if len(reference) > 1 else \
        np.zeros(len(t), np.int64)
    candidates = np.stack([reference[np.maximum(j - 1, 0)], reference[j]])
    nearest = candidates[np.argmin(np.abs(candidates - t), axis=0), np.arange(len(t))]
    difference = (t - nearest).astype(float)
    return difference[np.abs(difference) <= within]


def number_plain(triggers: np.ndarray, train: PulseTrain, channel: int = 0,
                 recording_start_us: int | None = None) -> NumberedPulses | str:
    """Number a train without a code from its common start, or say why that is ambiguous.

    Pulse 0 is the one marker pulse (twice the width, among at least MIN_MATCHED alike),
    else the first pulse if the recording ran at least LEAD_IN_PERIODS before it; later pulses
    count periods on the grid (sync.pulses' walk). Only the first stretch of the grid
    is numbered: across a long hole the count of periods is not trusted.
    """
    t_rise, width, n_edges, wraps = rising_widths(triggers, channel)
    if n_edges == 0:
        return "no trigger edges on its trigger input (disconnected?)"
    bits = train.bits_from_widths(width)
    good = bits >= 0
    t_good, bits_good = t_rise[good], bits[good]
    if len(t_good) == 0:
        return f"none of its {len(t_rise)} rising edges has the train's pulse width"
    slot, segment = assign_slots(t_good, float(train.period_us), GRID_TOLERANCE, MAX_GAP_PULSES, 3)
    first_segment = segment == segment[segment >= 0].min()
    t_seg, bits_seg, slot_seg = t_good[first_segment], bits_good[first_segment], slot[first_segment]
    wide = np.flatnonzero(bits_seg == 1)
    # One wide pulse among enough narrow ones is the marker (a coded train's pulses are
    # half wide; only its first 20 hold a single one, and that one is pulse 0).
    if len(wide) == 1 and len(bits_seg) >= MIN_MATCHED:
        zero = int(slot_seg[wide[0]])
    else:
        no_marker = "no marker pulse" if len(wide) != 1 else "a marker among too few pulses"
        if recording_start_us is None:
            return f"{no_marker} and no recording start to tell the train's first pulse"
        if not good[0]:
            return ("its first rising edge is not a pulse of the train (width "
                    f"{int(width[0])} us): the first pulse cannot be told")
        lead_in = float(t_good[0] - recording_start_us)
        if lead_in < LEAD_IN_PERIODS * train.period_us:
            return (f"the train was already running when the recording started (first pulse "
                    f"{lead_in:.0f} us after its first event, less than {LEAD_IN_PERIODS:g} "
                    f"periods; {no_marker}): pulses cannot be numbered from a common start")
        zero = int(slot_seg[0])
    number = slot_seg - zero
    keep = number >= 0
    number, t_named = number[keep], t_seg[keep]
    missing = int(number[-1] - number[0] + 1 - len(number)) if len(number) else 0
    return NumberedPulses(number=number, t_local=t_named, edges=n_edges, rising=len(t_rise),
                          rejected=len(t_rise) - len(number), missing=missing,
                          wrap_corrections=wraps, unnamed_segments=int(len(np.unique(segment[segment >= 0])) - 1))


def placement_of_model(model: ClockModel, cam: Camera) -> ClockPlacement:
    """The placement a stored clock model stands for (a shot file's, placed by the recorder)."""
    if cam.role == "master":
        return ClockPlacement(source="identity", status="ok", offset_us=0.0, uncertainty_us=0.0,
                              drift_ppm=0.0, reference_us=0.0, requested=cam.sync, model=model)
    source = model.method if model.method in ("pulse", "plain", "cable", "flash") else "identity"
    reason = "the simulator's true clock (its fit failed)" if model.method == "truth" else ""
    uncertainty = (model.residual_rms_us / np.sqrt(model.edges_used)
                   if model.residual_rms_us is not None and model.edges_used > 1 else None)
    return ClockPlacement(source=source, status="ok", offset_us=model.offset_us,
                          uncertainty_us=uncertainty, drift_ppm=model.drift_ppm,
                          reference_us=model.reference_us, requested=cam.sync, model=model,
                          reason=reason)


LED_WINDOW_US = 200_000
LED_FLASH_MARGIN_US = 5_000
MIN_LED_PERIODS = 10


def verify_cable_by_led(station: Station, placements: ClockPlacements,
                        events: Mapping[str, np.ndarray]) -> ClockPlacements:
    """Check the cable-locked cameras with the LED where the recording allows it.

    ``events`` are on the master timeline. The window is the first 200 ms of the
    master's recording, ending 5 ms before its flash. A camera the check FAILs on a
    measured offset is unplaced (the cable does not lock); one it cannot measure keeps
    its placement with the reason; a PASS gives the offset's uncertainty.
    """
    cable = [n for n, p in placements.items() if p.ok and p.source == "cable" and n in events]
    master = placements.master
    if not cable or station.led is None or master not in events or len(events[master]) == 0:
        return placements
    t = events[master]["t"]
    flash = find_flash_onset(t)
    t0 = int(t[0])
    t1 = min(t0 + LED_WINDOW_US, int(t[-1]) + 1 if flash is None else
             int(flash.t_us) - LED_FLASH_MARGIN_US)
    periods = int(max(t1 - t0, 0) * station.led.flicker_hz // 1e6)
    updated = dict(placements)
    if periods < MIN_LED_PERIODS:
        for name in cable:
            updated[name] = _note(placements[name], f"not verified by the LED: only {periods} LED "
                                                    f"periods recorded before the flash")
        return ClockPlacements(master, updated, placements.coded)
    from fieldrig.sync.check import sync_check  # the check imports the clock fit, as we do

    window = {n: e[(e["t"] >= t0) & (e["t"] < t1)] for n, e in events.items() if n in (*cable, master)}
    report = sync_check(station, window, {n: placements[n].model for n in window})
    for name in cable:
        row, placement = report.cameras[name], placements[name]
        if row.offset_us is None:
            updated[name] = _note(placement, f"not verified by the LED: {row.reason}")
        elif row.status == "FAIL":
            updated[name] = _unplaced("cable", station.cameras[name],
                                      f"the LED check over {periods} periods FAILs: {row.reason}")
        else:
            spread = float(np.hypot(row.uncertainty_us, placement.uncertainty_us or 0.0))
            updated[name] = placement.model_copy(update={
                "uncertainty_us": spread,
                "reason": f"verified by the LED over {periods} periods: offset {row.offset_us:+.2f} "
                          f"+- {row.uncertainty_us:.2f} us"})
    return ClockPlacements(master, updated, placements.coded)


def _note(placement: ClockPlacement, note: str) -> ClockPlacement:
    reason = f"{placement.reason}; {note}" if placement.reason else note
    return placement.model_copy(update={"reason": reason})
