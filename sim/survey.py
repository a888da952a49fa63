"""A simulated calibration survey: LED markers lit one after another at surveyed points.

The markers stand in the blast field (poles 0.3-4 m high, where the paper's RTK
survey put them); each flickers alone for ``dwell_ms`` at the station's LED rate
with the simulator's marker model (blob, Poisson events per edge, latency jitter),
over the cameras' background activity and hot pixels. The survey CSV holds the
points with RTK noise (default 1 cm per horizontal axis, 2 cm vertical: a typical
RTK fix) and the marker windows; the truth is the noise-free station.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fieldrig.calibrate.survey import SurveyPoint
from fieldrig.clock import ClockModel
from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE
from fieldrig.recording import ShotWriter
from fieldrig.station import Station

from . import _kernels
from .config import SimConfig
from .rig import SimRig
from .sensor import LED_ON_WIDTH_US, led_blob

RTK_SIGMA_M = (0.0115, 0.0115, 0.0115)
"""Per-axis standard deviation of the surveyed positions (x, y horizontal; z vertical)."""
_LED_STREAM = 0x5EED_1ED


@dataclass(frozen=True)
class SimulatedSurvey:
    station: Station
    """The true station (what the calibration should find)."""
    events: dict[str, np.ndarray]
    """Camera -> events on the master timeline, sorted."""
    points: list[SurveyPoint]
    """As surveyed: positions with RTK noise."""
    true_positions_m: np.ndarray
    """(points, 3): where the markers really stood."""


def survey_layout(station: Station, count: int = 24, seed: int = 1, margin_px: float = 40.0
                  ) -> np.ndarray:
    """``count`` marker positions around the charge, in view of every camera."""
    rng = np.random.default_rng([seed, 0x5A])
    centre = station.blast.center
    points: list[np.ndarray] = []
    for _ in range(100 * count):
        if len(points) == count:
            break
        candidate = np.array([centre[0] + rng.uniform(-14.0, 14.0), centre[1] + rng.uniform(-8.0, 18.0),
                              station.blast.ground_z_m + rng.uniform(0.3, 8.0)])
        seen = True
        for camera in station.camera:
            u, v, z = camera.project(candidate)
            seen &= bool(z > 0 and margin_px <= u <= camera.width - 1 - margin_px
                         and margin_px <= v <= camera.height - 1 - margin_px)
        if seen:
            points.append(candidate)
    if len(points) < count:
        raise ValueError(f"only {len(points)} of {count} marker positions are in every view")
    return np.array(points)


def simulate_survey(station: Station, positions_m: np.ndarray, config: SimConfig | None = None,
                    dwell_ms: float = 10.0, gap_ms: float = 2.0,
                    rtk_sigma_m: tuple[float, float, float] = RTK_SIGMA_M,
                    cameras: list[str] | None = None) -> SimulatedSurvey:
    """Every camera's (or only ``cameras``') events while the markers at
    ``positions_m`` flicker in turn."""
    config = (config or SimConfig()).model_copy(update={"flash": False, "cloud": False, "led": False})
    if station.led is None:
        raise ValueError("the station needs an [led] table (the flicker rate)")
    half_period = 0.5e6 / station.led.flicker_hz
    rig = SimRig(station, config)  # never detonated: background and hot pixels only
    rng = np.random.default_rng([config.seed, 0x27C])
    start_us = 1000.0
    windows = [(start_us + k * (dwell_ms + gap_ms) * 1e3, start_us + (k * (dwell_ms + gap_ms) + dwell_ms) * 1e3)
               for k in range(len(positions_m))]
    t1 = int(windows[-1][1] + gap_ms * 1e3)
    events = {}
    for camera in station.camera:
        if cameras is not None and camera.name not in cameras:
            continue
        quiet = rig.sensor(camera.name).events(0, t1, None, 0.0, None)
        parts = [quiet]
        for k, (lo, hi) in enumerate(windows):
            pixels, means = led_blob(camera, positions_m[k], config.led_blob_px,
                                     config.led_events_per_edge)
            if len(means) == 0:
                continue
            e0, e1 = int(np.ceil(lo / half_period)), int(np.floor(hi / half_period))
            key = np.uint64((config.seed * 1_000_003 + k * 7919 + zlib.crc32(camera.name.encode())
                             + _LED_STREAM) & 0xFFFFFFFFFFFFFFFF)
            x, y, p, t = _kernels.led_events(pixels[:, 0], pixels[:, 1], means, key, 0.0, half_period,
                                             float(config.led_latency_us), LED_ON_WIDTH_US,
                                             float(config.latency_jitter_us), np.int64(e0),
                                             np.int64(e1), np.int64(int(lo)), np.int64(int(hi)))
            burst = np.empty(len(t), EVENT_DTYPE)
            burst["x"], burst["y"], burst["p"], burst["t"] = x, y, p, t
            parts.append(burst)
        merged = np.concatenate(parts)
        events[camera.name] = merged[np.argsort(merged["t"], kind="stable")]
    noisy = positions_m + rng.normal(0.0, 1.0, positions_m.shape) * np.asarray(rtk_sigma_m)
    points = [SurveyPoint(f"m{k + 1:02d}", tuple(map(float, noisy[k])), lo, hi)
              for k, (lo, hi) in enumerate(windows)]
    return SimulatedSurvey(station, events, points, np.asarray(positions_m, float))


def record_survey(survey: SimulatedSurvey, path: str | Path) -> Path:
    """The survey's events as a shot file (master timeline) for ``fieldrig calibrate``."""
    path = Path(path)
    clocks = {camera.name: ClockModel(method="truth") for camera in survey.station.camera}
    with ShotWriter(path, survey.station, shot_id=path.stem, label="simulated survey",
                    clocks=clocks) as writer:
        for camera in survey.station.camera:
            if camera.name not in survey.events:
                continue
            writer.append(camera.name, survey.events[camera.name], np.zeros(0, TRIGGER_DTYPE))
    return path


def calibration_effect(station: Station, events: dict[str, np.ndarray], fire_us: int | None,
                       survey_seeds: list[int], markers: int = 24,
                       distances_m: tuple[float, ...] = (4.0, 6.0, 8.0)) -> list[dict]:
    """How survey calibrations move the measurement of one shot (events on the master
    timeline): per survey seed, velocity and charge with the calibrated station minus
    with the true one."""
    from fieldrig.calibrate import calibrate_station
    from fieldrig.measure import analyze

    def measure(which: Station) -> dict:
        result = analyze(which, events, detonation_hint_us=fire_us, distances_m=distances_m,
                         motion_field=False).result
        return {"velocity": {r.distance_m: r.velocity_mps for r in result.velocity_at},
                "charge": {c.distance_m: c.charge_kg for c in result.charge_equivalent},
                "combined": result.charge_combined.charge_kg}

    reference = measure(station)
    rows = []
    for seed in survey_seeds:
        survey = simulate_survey(station, survey_layout(station, markers, seed), SimConfig(seed=seed))
        calibrated, results = calibrate_station(station, survey.events, survey.points)
        found = measure(calibrated)
        rows.append({
            "seed": seed,
            "reprojection_mean_px": {n: float(r.solution.reprojection_px.mean()) for n, r in results.items()},
            "focal_error_px": {n: r.solution.focal_px - station.cameras[n].focal_px
                               for n, r in results.items()},
            "velocity_change_rel": {d: found["velocity"][d] / reference["velocity"][d] - 1
                                    for d in distances_m},
            "charge_change_rel": {d: found["charge"][d] / reference["charge"][d] - 1 for d in distances_m},
            "combined_change_rel": found["combined"] / reference["combined"] - 1})
    return rows
