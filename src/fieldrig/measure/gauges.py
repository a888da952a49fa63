"""Free-field pressure gauges: records, time of arrival, peak overpressure, comparison.

A gauge record is time (s, from the fire pulse that triggers the recorder) against
overpressure (kPa), and the gauge's world position. Two files are read:

- CSV: ``# key: value`` header lines (``name``, ``position_m`` as ``x, y, z``), then
  a header row with ``time_s`` and ``overpressure_kpa`` columns;
- HDF5: one group per gauge (or the root) with datasets ``time_s`` and
  ``overpressure_kpa`` and attributes ``position_m`` (and ``name``, else the group's).

:func:`pick` finds the front robustly: the baseline and its noise from the record
before the shock; the time of arrival where the leading edge, followed back from
where it rises clear of the noise, leaves the noise (interpolated between samples,
so neither a finite rise time nor the ringing's overshoot moves it); the peak overpressure from a Friedlander fit to the
decay after the front, extrapolated back to the arrival, so the gauge's ringing
and the noise at the front do not enter it. :func:`compare` sets each gauge
beside the optical measurement where the front passes it (Table II).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import least_squares

from fieldrig import physics
from fieldrig.errors import FieldrigError
from fieldrig.measure.result import GaugeComparison

if TYPE_CHECKING:
    from fieldrig.measure.analysis import Measurement

RING_SKIP_US = 150.0
"""The decay fit starts this long after the arrival: the gauge's ringing has died."""
FIT_SPAN_US = 1500.0
"""...and spans this long (well inside the positive phase at 4-8 m for 0.6 kg)."""
TRIGGER_SIGMAS = 8.0
"""The shock is the first rise this many noise sigmas above the baseline..."""
TRIGGER_FRACTION = 0.3
"""...and above this fraction of the record's maximum."""
ONSET_SIGMAS = 3.0
"""The arrival is where the leading edge, followed back from the trigger, leaves the
noise: this many sigmas above the baseline (a bias of 3 sigma over the edge's slope,
about 0.1 us at 4-8 m; neither the rise time nor the ringing's overshoot moves it)."""
NEAR_DEG = 20.0
"""Sectors whose limb point at the gauge's distance is within this angle of it."""


class GaugeError(FieldrigError):
    """A gauge record that cannot be used; the message names the file and what is wrong."""


@dataclass(frozen=True)
class GaugeRecord:
    name: str
    position_m: tuple[float, float, float]
    time_s: np.ndarray
    overpressure_kpa: np.ndarray
    source: str = ""


@dataclass(frozen=True)
class GaugePick:
    arrival_s: float
    peak_kpa: float
    """Friedlander fit's overpressure at the arrival."""
    raw_peak_kpa: float
    """The record's largest sample (ringing included)."""
    rise_s: float
    """10-90 % rise time of the leading edge."""
    noise_kpa: float
    baseline_kpa: float
    decay_s: float
    """Friedlander positive-phase duration T+ of the fit."""
    decay_b: float
    """Friedlander decay constant b of the fit."""
    fit_rms_kpa: float


def _validate(name: str, position: Sequence[float], t: np.ndarray, p: np.ndarray,
              source: str) -> GaugeRecord:
    position = tuple(float(x) for x in position)
    if len(position) != 3 or not all(np.isfinite(position)):
        raise GaugeError(f"{source}: position_m must be three finite numbers, got {position}")
    t = np.asarray(t, float)
    p = np.asarray(p, float)
    if t.ndim != 1 or t.shape != p.shape:
        raise GaugeError(f"{source}: time_s and overpressure_kpa must be 1-D and the same "
                         f"length (got {t.shape} and {p.shape})")
    if t.size < 100:
        raise GaugeError(f"{source}: only {t.size} samples (need at least 100)")
    bad = np.flatnonzero(~np.isfinite(t) | ~np.isfinite(p))
    if bad.size:
        raise GaugeError(f"{source}: sample {bad[0]} is not finite")
    steps = np.diff(t)
    if np.any(steps <= 0):
        raise GaugeError(f"{source}: time_s does not increase at sample {int(np.argmax(steps <= 0)) + 1}")
    return GaugeRecord(name, position, t, p, source)


def read_gauge_csv(path: str | Path) -> GaugeRecord:
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as error:
        raise GaugeError(f"{path}: cannot read gauge record: {error.strerror}") from None
    meta: dict[str, str] = {}
    body = 0
    while body < len(lines) and lines[body].startswith("#"):
        key, sep, value = lines[body][1:].partition(":")
        if sep:
            meta[key.strip()] = value.strip()
        body += 1
    if "position_m" not in meta:
        raise GaugeError(f"{path}: no '# position_m: x, y, z' header line")
    try:
        position = [float(x) for x in meta["position_m"].replace(",", " ").split()]
    except ValueError:
        raise GaugeError(f"{path}: position_m {meta['position_m']!r} is not three numbers") from None
    if len(position) != 3:
        raise GaugeError(f"{path}: position_m must be three finite numbers, got {position}")
    if body >= len(lines):
        raise GaugeError(f"{path}: no column header after the '#' lines")
    columns = [c.strip() for c in lines[body].split(",")]
    for needed in ("time_s", "overpressure_kpa"):
        if needed not in columns:
            raise GaugeError(f"{path}: line {body + 1}: no {needed!r} column (found {columns})")
    if not any(line.strip() for line in lines[body + 1:]):
        raise GaugeError(f"{path}: no data rows after the column header")
    try:
        data = np.loadtxt(lines[body + 1:], delimiter=",", ndmin=2)
    except ValueError as error:
        raise GaugeError(f"{path}: a data line is not numbers: {error}") from None
    if data.ndim != 2 or data.shape[1] != len(columns):
        raise GaugeError(f"{path}: rows have {data.shape[1] if data.ndim == 2 else '?'} values, "
                         f"the header {len(columns)}")
    return _validate(meta.get("name", path.stem), position, data[:, columns.index("time_s")],
                     data[:, columns.index("overpressure_kpa")], str(path))


def read_gauge_hdf5(path: str | Path) -> list[GaugeRecord]:
    import h5py

    path = Path(path)
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise GaugeError(f"{path}: cannot open as HDF5: {error}") from None
    records = []
    with handle:
        groups = [handle] if "time_s" in handle else [g for g in handle.values()
                                                      if isinstance(g, h5py.Group)]
        for group in groups:
            where = f"{path}:{group.name}"
            for needed in ("time_s", "overpressure_kpa"):
                if needed not in group:
                    raise GaugeError(f"{where}: no dataset {needed!r}")
            if "position_m" not in group.attrs:
                raise GaugeError(f"{where}: no attribute 'position_m'")
            name = group.attrs.get("name", group.name.strip("/") or path.stem)
            name = name.decode() if isinstance(name, bytes) else str(name)
            records.append(_validate(name, group.attrs["position_m"], group["time_s"][()],
                                     group["overpressure_kpa"][()], where))
    if not records:
        raise GaugeError(f"{path}: no gauge group (datasets time_s and overpressure_kpa)")
    return records


def read_gauges(paths: Sequence[str | Path]) -> list[GaugeRecord]:
    """Every record of the given CSV and HDF5 files (by suffix)."""
    records: list[GaugeRecord] = []
    for path in paths:
        suffix = Path(path).suffix.lower()
        if suffix in (".h5", ".hdf5"):
            records += read_gauge_hdf5(path)
        elif suffix == ".csv":
            records.append(read_gauge_csv(path))
        else:
            raise GaugeError(f"{path}: unknown gauge file type {suffix!r} (.csv, .h5, .hdf5)")
    names = [r.name for r in records]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise GaugeError(f"gauge name(s) {twice} given twice")
    return records


def friedlander(tau_s: np.ndarray, peak: float, duration_s: float, decay: float) -> np.ndarray:
    """p(tau) = Ps (1 - tau / T+) exp(-b tau / T+)."""
    x = tau_s / duration_s
    return peak * (1 - x) * np.exp(-decay * x)


def pick(record: GaugeRecord) -> GaugePick:
    """Time of arrival and peak overpressure of the shock in one record."""
    t, p = record.time_s, record.overpressure_kpa
    top = int(np.argmax(p))
    head = p[: max(top - 20, 50)]  # before the shock (the recorder is triggered early)
    baseline = float(np.median(head))
    noise = float(1.4826 * np.median(np.abs(head - baseline))) or 1e-9
    threshold = baseline + max(TRIGGER_SIGMAS * noise, TRIGGER_FRACTION * (p[top] - baseline))
    above = np.flatnonzero(p[: top + 1] >= threshold)
    if above.size == 0:
        raise GaugeError(f"{record.source or record.name}: no shock above the noise")
    first = int(above[0])

    def crossing(level: float) -> float:
        k = first
        while k > 0 and p[k - 1] - baseline >= level:
            k -= 1
        while k < len(p) - 1 and p[k] - baseline < level:
            k += 1
        if k == 0:
            return float(t[0])
        lo, hi = p[k - 1] - baseline, p[k] - baseline
        return float(t[k - 1] + (level - lo) / (hi - lo) * (t[k] - t[k - 1])) if hi > lo else float(t[k])

    arrival = crossing(ONSET_SIGMAS * noise)
    window = (t >= arrival + RING_SKIP_US * 1e-6) & (t <= arrival + (RING_SKIP_US + FIT_SPAN_US) * 1e-6)
    if np.count_nonzero(window) < 20:
        raise GaugeError(f"{record.source or record.name}: the record ends before the decay "
                         f"can be fitted ({FIT_SPAN_US:.0f} us after the arrival)")
    tau, y = t[window] - arrival, p[window] - baseline

    def residual(params: np.ndarray) -> np.ndarray:
        return friedlander(tau, *params) - y

    start = np.array([max(float(p[top] - baseline), 1e-3), 4 * FIT_SPAN_US * 1e-6, 1.0])
    fit = least_squares(residual, start, bounds=([0, 1.5 * RING_SKIP_US * 1e-6, 0.0], [np.inf, 1.0, 20.0]),
                        loss="soft_l1", f_scale=3 * noise)
    peak, duration, decay = fit.x
    rise = crossing(0.9 * peak) - crossing(0.1 * peak)
    return GaugePick(arrival_s=arrival, peak_kpa=float(peak), raw_peak_kpa=float(p[top] - baseline),
                     rise_s=float(rise), noise_kpa=noise, baseline_kpa=baseline,
                     decay_s=float(duration), decay_b=float(decay), fit_rms_kpa=float(np.sqrt(np.mean(residual(fit.x) ** 2))))


def compare(measurement: Measurement, records: Sequence[GaugeRecord]) -> list[GaugeComparison]:
    """Each gauge beside the optical velocity where the front passes it and Eq. 19-20.

    The optical value is the median over the sectors (any view) whose limb point at
    the gauge's distance lies within NEAR_DEG of the gauge's direction from the
    charge, each sector's local Psi evaluated at that distance (Table II's "Ours*");
    the arrival is that Psi's time there minus the detonation time. Only the views
    the analysis combined (clocks on the master timeline) take part.
    """
    from fieldrig.measure.field3d import limb_points
    from fieldrig.measure.fit import velocity_at

    config = measurement.config
    centre = measurement.station.blast.center
    nominal = measurement.station.blast.charge_kg
    detonation = measurement.result.detonation_us
    combined = {n for row in measurement.result.velocity_at for n in row.combined_cameras}
    out = []
    for record in records:
        found = pick(record)
        offset = np.asarray(record.position_m) - centre
        distance = float(np.linalg.norm(offset))
        direction = offset / distance
        velocities, arrivals, angles = [], [], []
        for name, fits in measurement.fits.items():
            if name not in combined:
                continue
            polar = measurement.fronts[name].polar
            for fit in fits:
                point = limb_points(polar, np.array([fit.front.sector]), np.array([distance]))[0]
                if not np.all(np.isfinite(point)):
                    continue
                n = (point - centre) / np.linalg.norm(point - centre)
                angle = float(np.degrees(np.arccos(np.clip(n @ direction, -1, 1))))
                if angle > NEAR_DEG:
                    continue
                value = velocity_at(fit.psi, fit.t_us, fit.r_m, distance, config.local_degree,
                                    config.local_half_width_m, config.outlier_sigma,
                                    quantile=config.front_quantile,
                                    quantile_iterations=config.quantile_iterations)
                if value is not None:
                    velocities.append(value[0])
                    arrivals.append(value[1])
                    angles.append(angle)
        gauge_velocity = float(physics.velocity_from_overpressure(found.peak_kpa))
        optical = float(np.median(velocities)) if velocities else None
        optical_arrival = (float(np.median(arrivals)) - detonation) * 1e-6 \
            if arrivals and detonation is not None else None
        out.append(GaugeComparison(
            name=record.name, position_m=record.position_m, distance_m=distance,
            arrival_s=found.arrival_s, rise_us=found.rise_s * 1e6, peak_kpa=found.peak_kpa,
            raw_peak_kpa=found.raw_peak_kpa, noise_kpa=found.noise_kpa,
            gauge_velocity_mps=gauge_velocity,
            gauge_charge_kg=float(physics.charge_from_velocity(distance, gauge_velocity)),
            optical_velocity_mps=optical, optical_sectors=len(velocities),
            optical_angle_deg=float(np.median(angles)) if angles else None,
            optical_arrival_s=optical_arrival,
            empirical_velocity_mps=None if nominal is None
            else float(physics.empirical_velocity(distance, nominal)),
            empirical_kpa=None if nominal is None
            else float(physics.empirical_overpressure(distance, nominal))))
    return out


def write_gauge_csv(record: GaugeRecord, path: str | Path) -> Path:
    """The CSV :func:`read_gauge_csv` reads."""
    path = Path(path)
    lines = [f"# name: {record.name}",
             "# position_m: " + ", ".join(f"{x:.4f}" for x in record.position_m),
             "time_s,overpressure_kpa"]
    lines += [f"{t:.9f},{p:.5f}" for t, p in zip(record.time_s, record.overpressure_kpa, strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_gauge_hdf5(records: Sequence[GaugeRecord], path: str | Path) -> Path:
    """One group per record, as :func:`read_gauge_hdf5` reads."""
    import h5py

    path = Path(path)
    with h5py.File(path, "w") as handle:
        for record in records:
            group = handle.create_group(record.name)
            group.attrs["name"] = record.name
            group.attrs["position_m"] = np.asarray(record.position_m, float)
            group.create_dataset("time_s", data=record.time_s)
            group.create_dataset("overpressure_kpa", data=record.overpressure_kpa)
    return path
