"""Coverage of the statistical 95 % intervals over simulated shots with ground truth.

Each shot draws a scene (seed, charge, texture, latency jitter, events per pixel,
band width, background) so the intervals are tried on more than the code path they
were tuned on; every shot's velocity interval at each distance, charge interval at
each distance and combined charge interval either holds the truth or not.
``fieldrig coverage`` runs it (docs/measurement.md records a run); the test suite
runs a few small shots.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from fieldrig import physics
from fieldrig.measure import analyze
from fieldrig.measure.result import AnalysisResult
from fieldrig.station import Station

from .config import SimConfig
from .record import fit_shot_clocks
from .shot import simulate_shot

DURATION_MS = 32.0
"""The front passes 11.5 m by 29 ms after detonation for the smallest drawn charge."""


def draw_scene(index: int) -> dict:
    """SimConfig settings of coverage shot ``index`` (deterministic in it)."""
    rng = np.random.default_rng(1000 + index)
    return {
        "seed": 100 + index,
        "charge_kg": round(float(rng.uniform(0.5, 0.75)), 3),
        "texture_contrast": round(float(rng.uniform(0.5, 0.9)), 2),
        "latency_jitter_us": round(float(rng.uniform(4.0, 12.0)), 1),
        "front_events_per_pixel": round(float(rng.uniform(4.0, 8.0)), 1),
        "band_px": round(float(rng.uniform(1.5, 3.0)), 2),
        "background_hz": round(float(rng.uniform(0.2, 2.0)), 2),
    }


@dataclass
class ShotCoverage:
    """One shot's intervals against its truth."""

    scene: dict
    rows: list[dict] = field(default_factory=list)
    """One per quantity: name, truth, estimate, low, high, inside."""


def shot_coverage(station: Station, scene: dict, distances_m: Sequence[float] = (4.0, 6.0, 8.0),
                  duration_ms: float = DURATION_MS) -> ShotCoverage:
    """Simulate one scene, analyse it, and compare every interval with the truth."""
    shot = simulate_shot(station, SimConfig(**scene), duration_ms=duration_ms)
    clocks, _ = fit_shot_clocks(shot)
    events = {}
    for name, camera_events in shot.events.items():
        moved = camera_events.copy()
        moved["t"] = clocks[name].to_master(moved["t"])
        events[name] = moved
    result = analyze(station, events, detonation_hint_us=shot.truth.detonation_time_us,
                     distances_m=distances_m, motion_field=False).result
    return ShotCoverage(scene=scene, rows=coverage_rows(result, shot.truth.charge_kg))


def coverage_rows(result: AnalysisResult, charge_kg: float) -> list[dict]:
    """Every interval of ``result`` against a symmetric front of ``charge_kg``."""
    rows = []

    def add(name: str, truth: float, estimate: float | None, low: float | None,
            high: float | None) -> None:
        if estimate is None or low is None or high is None:
            rows.append({"quantity": name, "truth": truth, "estimate": estimate,
                         "low": low, "high": high, "inside": None})
            return
        rows.append({"quantity": name, "truth": truth, "estimate": estimate, "low": low,
                     "high": high, "inside": bool(low <= truth <= high)})

    for row in result.velocity_at:
        add(f"velocity {row.distance_m:g} m", float(physics.empirical_velocity(row.distance_m, charge_kg)),
            row.velocity_mps, row.ci95_low_mps, row.ci95_high_mps)
    for charge in result.charge_equivalent:
        add(f"charge {charge.distance_m:g} m", charge_kg, charge.charge_kg, charge.ci95_low_kg,
            charge.ci95_high_kg)
    combined = result.charge_combined
    add("charge combined", charge_kg, combined.charge_kg, combined.ci95_low_kg, combined.ci95_high_kg)
    return rows


def summarise(shots: Sequence[ShotCoverage]) -> dict:
    """Coverage and median relative half-width per quantity and pooled."""
    by_quantity: dict[str, list[dict]] = {}
    for shot in shots:
        for row in shot.rows:
            by_quantity.setdefault(row["quantity"], []).append(row)
    summary = {}
    pooled = []
    for quantity, rows in by_quantity.items():
        judged = [r for r in rows if r["inside"] is not None]
        pooled += judged
        half = [0.5 * (r["high"] - r["low"]) / r["truth"] for r in judged]
        error = [(r["estimate"] - r["truth"]) / r["truth"] for r in judged]
        summary[quantity] = {
            "cases": len(judged), "missing": len(rows) - len(judged),
            "coverage": float(np.mean([r["inside"] for r in judged])) if judged else None,
            "median_half_width_rel": float(np.median(half)) if half else None,
            "rms_error_rel": float(np.sqrt(np.mean(np.square(error)))) if error else None,
            "mean_error_rel": float(np.mean(error)) if error else None,
        }
    summary["pooled"] = {"cases": len(pooled),
                         "coverage": float(np.mean([r["inside"] for r in pooled])) if pooled else None}
    return summary


def run_coverage(station: Station, shots: int, first: int = 0,
                 progress: Callable[[int, ShotCoverage], None] | None = None) -> list[ShotCoverage]:
    """``shots`` scenes from :func:`draw_scene` (indices ``first``...)."""
    out = []
    for index in range(first, first + shots):
        shot = shot_coverage(station, draw_scene(index))
        out.append(shot)
        if progress is not None:
            progress(index, shot)
    return out
