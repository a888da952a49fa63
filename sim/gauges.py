"""Pressure-gauge records of a simulated shot, with their ground truth.

Each gauge sees the front when it reaches the gauge's distance in its direction
(the asymmetric speed factor included); the peak overpressure is Rankine-Hugoniot
(Eq. 19) of the local front velocity, so a perfect gauge and a perfect optical
measurement agree. The record is a Friedlander pulse (positive phase scaled with
the cube root of the charge) behind a linear rise of ``rise_us``, with the gauge's
ringing (a damped sine excited by the front) and the recorder's noise. Times are
seconds from the fire pulse (detonation), as a triggered recorder gives them.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fieldrig import physics
from fieldrig.measure.gauges import GaugeRecord, friedlander, write_gauge_csv, write_gauge_hdf5

from .config import Gauge, GaugeSettings
from .truth import ShotTruth

DECAY = 1.3
"""Friedlander's decay constant b of the simulated pulses."""


@dataclass(frozen=True)
class GaugeTruth:
    name: str
    distance_m: float
    arrival_s: float
    """After detonation."""
    peak_kpa: float
    velocity_mps: float
    duration_s: float
    """Friedlander positive phase T+."""


def gauge_truth(truth: ShotTruth, gauge: Gauge) -> GaugeTruth:
    front = truth.front
    offset = np.asarray(gauge.position_m, float) - front.center
    distance = float(np.linalg.norm(offset))
    factor = float(front.speed_factor(offset[None, :])[0])
    symmetric = distance / factor
    velocity = factor * float(physics.empirical_velocity(symmetric, front.charge_kg))
    w3 = float(np.cbrt(front.charge_kg))
    delta = symmetric / w3
    return GaugeTruth(name=gauge.name, distance_m=distance,
                      arrival_s=float(front.arrival_us(np.array([symmetric]))[0]) * 1e-6,
                      peak_kpa=float(physics.overpressure_from_velocity(velocity)),
                      velocity_mps=velocity, duration_s=w3 * (1.2e-3 + 0.18e-3 * delta))


def gauge_record(truth: ShotTruth, gauge: Gauge, settings: GaugeSettings) -> GaugeRecord:
    """The gauge's record (seconds from detonation, kPa)."""
    expected = gauge_truth(truth, gauge)
    rng = np.random.default_rng([truth.seed, zlib.crc32(gauge.name.encode()), 0x6A])
    t = np.arange(settings.record_ms[0] * 1e-3, settings.record_ms[1] * 1e-3, 1.0 / settings.sample_hz)
    tau = t - expected.arrival_s
    after = tau >= 0
    p = np.zeros_like(t)
    positive = after & (tau < expected.duration_s * 3)
    p[positive] = friedlander(tau[positive], expected.peak_kpa, expected.duration_s, DECAY)
    rise = settings.rise_us * 1e-6
    if rise > 0:
        p[after] *= np.minimum(tau[after] / rise, 1.0)
    p[after] += (settings.ring * expected.peak_kpa * np.exp(-tau[after] / (settings.ring_decay_us * 1e-6))
                 * np.sin(2 * np.pi * settings.ring_hz * tau[after]))
    p += rng.normal(0.0, settings.noise_kpa, t.size)
    return GaugeRecord(gauge.name, tuple(gauge.position_m), t, p, f"simulated gauge {gauge.name}")


def write_gauges(truth: ShotTruth, settings: GaugeSettings, directory: str | Path) -> list[Path]:
    """Every gauge's record as CSV (one file each) and all of them in one HDF5 file."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    records = [gauge_record(truth, g, settings) for g in settings.gauges]
    paths = [write_gauge_csv(r, out / f"{r.name}.csv") for r in records]
    paths.append(write_gauge_hdf5(records, out / "gauges.h5"))
    return paths
