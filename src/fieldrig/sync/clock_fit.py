"""Fit each camera's local clock to the master timeline from its trigger edges.

Every camera records the controller's pulse train on its trigger input. Pulses
are named from their coded widths (fieldrig.sync.pulses), matched with the
master's by number, and a robust straight line local -> master gives the offset
and drift of a :class:`~fieldrig.clock.ClockModel`. Cameras locked by a sync
cable keep the identity model; their edges are checked against the master's
the same way, so a loose cable shows.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from pydantic import BaseModel, ConfigDict

from fieldrig.clock import ClockModel
from fieldrig.errors import FieldrigError
from fieldrig.pulsebox.train import CODE_PERIOD, PulseTrain
from fieldrig.station import Station
from fieldrig.sync.pulses import NumberedPulses, number_pulses

MIN_MATCHED = 20
"""Fewest pulses shared with the master for a fit (one code window's worth)."""
OUTLIER_FLOOR_US = 3.0
"""Residuals below this are never outliers: a few us is edge jitter, not a wrong match."""
MAX_RESIDUAL_RMS_US = 2.0
"""A fit whose residual rms exceeds this is reported as failed (the issue's 2 us budget)."""
CABLE_TOLERANCE_US = 2.0
"""A cable-locked camera's edges may differ from the master's by this much (mean or rms)."""


class SyncError(FieldrigError):
    """Clock sync failed for one or more cameras; the message names each and why."""


class CameraClockFit(BaseModel):
    """The clock fit of one camera, with what went into it."""

    model_config = ConfigDict(frozen=True)

    camera: str
    ok: bool
    model: ClockModel | None = None
    reason: str = ""
    """Why the fit failed (or a warning when ``ok``)."""
    edges: int = 0
    pulses_numbered: int = 0
    pulses_matched: int = 0
    missing_pulses: int = 0
    rejected_edges: int = 0
    wrap_corrections: int = 0
    residual_rms_us: float | None = None
    residual_max_us: float | None = None


class ClockFit(BaseModel):
    """Clock fits of every camera of a station."""

    model_config = ConfigDict(frozen=True)

    master: str
    cameras: dict[str, CameraClockFit]

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.cameras.values())

    @property
    def models(self) -> dict[str, ClockModel]:
        return {name: c.model for name, c in self.cameras.items() if c.model is not None}

    @property
    def failures(self) -> dict[str, str]:
        return {name: c.reason for name, c in self.cameras.items() if not c.ok}


def fit_clocks(station: Station, triggers: Mapping[str, np.ndarray]) -> dict[str, ClockModel]:
    """Clock model per camera (master: identity). Raises :class:`SyncError` naming failures."""
    fit = fit_clock_report(station, triggers)
    if not fit.ok:
        raise SyncError("clock sync failed: " + "; ".join(
            f"camera {name!r}: {reason}" for name, reason in fit.failures.items()))
    return fit.models


def fit_clock_report(station: Station, triggers: Mapping[str, np.ndarray]) -> ClockFit:
    """Clock fit of every station camera from its local trigger edges, failures included."""
    train = PulseTrain(station.controller.pulse_period_us, station.controller.pulse_width_us)
    master = station.master
    numbered = {cam.name: number_pulses(triggers[cam.name], train, cam.trigger_channel)
                for cam in station.camera if cam.name in triggers}
    results = {}
    master_pulses = numbered.get(master.name)
    for cam in station.camera:
        pulses = numbered.get(cam.name)
        if cam.name == master.name:
            results[cam.name] = _master_result(cam.name, pulses)
        else:
            results[cam.name] = _slave_result(cam.name, cam.sync, pulses, master.name, master_pulses)
    return ClockFit(master=master.name, cameras=results)


def _counts(pulses: NumberedPulses) -> dict[str, int]:
    return {"edges": pulses.edges, "pulses_numbered": len(pulses.number),
            "missing_pulses": pulses.missing, "rejected_edges": pulses.rejected,
            "wrap_corrections": pulses.wrap_corrections}


def _no_pulses_reason(pulses: NumberedPulses | None) -> str | None:
    if pulses is None:
        return "no trigger edges given"
    if pulses.edges == 0:
        return "no trigger edges on its trigger input (disconnected?)"
    if len(pulses.number) < MIN_MATCHED:
        return (f"only {len(pulses.number)} of {pulses.rising} pulses could be numbered "
                f"(the code needs 20 clean consecutive pulses; {pulses.rejected} edges rejected)")
    return None


def _master_result(name: str, pulses: NumberedPulses | None) -> CameraClockFit:
    reason = _no_pulses_reason(pulses)
    counts = _counts(pulses) if pulses is not None else {}
    # The master's clock is the timeline whatever its edges show; without them no
    # slave can be fitted, which the slaves' results say.
    return CameraClockFit(camera=name, ok=True, model=ClockModel(method="identity"),
                          reason=f"warning: {reason}" if reason else "", **counts)


def _slave_result(name: str, sync: str, pulses: NumberedPulses | None, master_name: str,
                  master: NumberedPulses | None) -> CameraClockFit:
    reason = _no_pulses_reason(pulses)
    counts = _counts(pulses) if pulses is not None else {}
    if reason is None and _no_pulses_reason(master) is not None:
        reason = f"master {master_name!r} has no usable pulses: {_no_pulses_reason(master)}"
    if reason is not None:
        if sync == "cable":  # timestamps are common by hardware; unverified here
            return CameraClockFit(camera=name, ok=True, model=ClockModel(method="cable"),
                                  reason=f"warning: not verified by the train: {reason}", **counts)
        return CameraClockFit(camera=name, ok=False, reason=reason, **counts)
    t_slave, t_master = match_pulses(pulses, master)
    counts["pulses_matched"] = len(t_slave)
    if len(t_slave) < MIN_MATCHED:
        return CameraClockFit(camera=name, ok=False, **counts, reason=(
            f"only {len(t_slave)} pulses in common with the master {master_name!r} "
            f"(need {MIN_MATCHED}): the recordings do not overlap in time"))
    if sync == "cable":
        return _verify_cable(name, t_slave, t_master, counts)
    model, residuals = robust_line_fit(t_slave, t_master)
    rms = float(np.sqrt(np.mean(residuals**2)))
    fit = CameraClockFit(camera=name, ok=rms <= MAX_RESIDUAL_RMS_US, model=model,
                         residual_rms_us=rms, residual_max_us=float(np.abs(residuals).max()),
                         **counts)
    if not fit.ok:
        fit = fit.model_copy(update={"reason": (
            f"clock fit residual {rms:.2f} us rms exceeds {MAX_RESIDUAL_RMS_US} us: "
            f"the trigger edges jitter or the clock is not linear")})
    return fit


def _verify_cable(name: str, t_slave: np.ndarray, t_master: np.ndarray,
                  counts: dict[str, int]) -> CameraClockFit:
    difference = (t_master - t_slave).astype(float)
    mean, rms = float(difference.mean()), float(np.sqrt(np.mean(difference**2)))
    ok = abs(mean) <= CABLE_TOLERANCE_US and rms <= CABLE_TOLERANCE_US
    reason = "" if ok else (
        f"sync cable not locking: trigger edges differ from the master by {mean:.1f} us "
        f"on average ({rms:.1f} us rms), tolerance {CABLE_TOLERANCE_US} us")
    model = ClockModel(method="cable", residual_rms_us=rms, edges_used=len(t_slave))
    return CameraClockFit(camera=name, ok=ok, model=model, reason=reason, residual_rms_us=rms,
                          residual_max_us=float(np.abs(difference).max()), **counts)


def match_pulses(slave: NumberedPulses, master: NumberedPulses) -> tuple[np.ndarray, np.ndarray]:
    """Local rising times of the pulses both cameras named: ``(t_slave, t_master)``.

    Each camera unwraps the code's 2^20 - 1 cycle from its own first pulse, so the
    numbers may differ by whole cycles; the shift with the most common pulses wins.
    """
    base = int(np.rint((np.median(master.number) - np.median(slave.number)) / CODE_PERIOD))
    best: tuple[np.ndarray, np.ndarray] = (np.empty(0, np.int64), np.empty(0, np.int64))
    for cycles in (base - 1, base, base + 1):
        shifted = slave.number + cycles * CODE_PERIOD
        _, i_slave, i_master = np.intersect1d(shifted, master.number, assume_unique=True,
                                              return_indices=True)
        if len(i_slave) > len(best[0]):
            best = (slave.t_local[i_slave], master.t_local[i_master])
    return best


def robust_line_fit(t_local: np.ndarray, t_master: np.ndarray,
                    rounds: int = 4) -> tuple[ClockModel, np.ndarray]:
    """Least-squares ``t_master - t_local = offset + drift * (t_local - reference)``.

    Outliers (a pulse matched to a wrong edge) are dropped over a few rounds: beyond
    5 robust sigmas, never below OUTLIER_FLOOR_US. Returns the model and the
    residuals of the pulses kept.
    """
    x = np.asarray(t_local, dtype=np.int64)
    y = (np.asarray(t_master, dtype=np.int64) - x).astype(float)
    reference = float(x[len(x) // 2])
    dx = (x - reference).astype(float)
    keep = np.ones(len(x), bool)
    for _ in range(rounds):
        slope, intercept = np.polyfit(dx[keep], y[keep], 1)
        residuals = y - (intercept + slope * dx)
        sigma = 1.4826 * np.median(np.abs(residuals[keep] - np.median(residuals[keep])))
        new_keep = np.abs(residuals) <= max(5.0 * sigma, OUTLIER_FLOOR_US)
        if (new_keep == keep).all():
            break
        keep = new_keep
    slope, intercept = np.polyfit(dx[keep], y[keep], 1)
    residuals = y[keep] - (intercept + slope * dx[keep])
    model = ClockModel(offset_us=float(intercept), drift_ppm=float(slope * 1e6),
                       reference_us=reference, method="pulse",
                       residual_rms_us=float(np.sqrt(np.mean(residuals**2))),
                       edges_used=int(keep.sum()))
    return model, residuals
