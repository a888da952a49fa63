"""Calibration of the cameras from LED markers at RTK-surveyed points (paper III.A, Table I).

:func:`calibrate_station` takes a station, each camera's events of the survey
recording and the survey; it returns the station with every camera's intrinsics and
extrinsics replaced by the fitted ones, and the per-point reprojection errors
(docs/calibration.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from fieldrig.calibrate.solve import CalibrationError, CameraSolution, project, solve_camera
from fieldrig.calibrate.survey import (
    SurveyError,
    SurveyPoint,
    find_markers,
    read_survey,
    write_survey,
)
from fieldrig.station import Station, parse_station


@dataclass(frozen=True)
class CameraCalibration:
    solution: CameraSolution
    points: list[str]
    """Names of the survey points used, in the order of the solution's residuals."""
    pixels: np.ndarray
    """Their marker pixels (n, 2)."""


def calibrate_station(station: Station, events: Mapping[str, np.ndarray],
                      points: list[SurveyPoint], flicker_hz: float | None = None
                      ) -> tuple[Station, dict[str, CameraCalibration]]:
    """Calibrate every camera that has events; the others (none, or an empty array)
    keep their parameters."""
    flicker = flicker_hz or (station.led.flicker_hz if station.led else None)
    if not flicker:
        raise CalibrationError("no flicker rate: give one, or an [led] table in the station")
    by_name = {p.name: p for p in points}
    data = station.to_toml_dict()
    results: dict[str, CameraCalibration] = {}
    for index, camera in enumerate(station.camera):
        if len(events.get(camera.name, ())) == 0:
            continue
        markers = find_markers(events[camera.name], camera, points, flicker)
        names = [p.name for p in points if p.name in markers]
        world = np.array([by_name[n].position_m for n in names], float).reshape(-1, 3)
        pixels = np.array([(markers[n].x, markers[n].y) for n in names], float).reshape(-1, 2)
        solution = solve_camera(world, pixels, camera.name)
        results[camera.name] = CameraCalibration(solution, names, pixels)
        data["camera"][index].update(
            focal_px=solution.focal_px, principal_px=list(solution.principal_px),
            position_m=solution.position_m.tolist(), rotation=solution.rotation.tolist())
    return parse_station(data, "calibrated station"), results


__all__ = [
    "CalibrationError",
    "CameraCalibration",
    "CameraSolution",
    "SurveyError",
    "SurveyPoint",
    "calibrate_station",
    "find_markers",
    "project",
    "read_survey",
    "solve_camera",
    "write_survey",
]
