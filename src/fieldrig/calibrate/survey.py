"""The survey: surveyed marker points (CSV of RTK positions) and their marker pixels.

CSV, one row per marker, a header naming the columns (any order, more allowed)::

    name,x_m,y_m,z_m,start_s,end_s
    m01,3.12,-1.05,0.84,0.010,0.030

x/y/z in the station's world frame (metres, z up); the marker flickered alone from
``start_s`` to ``end_s`` on the recording's (master) timeline, in seconds. The LED
is driven by the pulse box, so its flicker is the station's ``[led] flicker_hz``.
The marker's pixel in each camera is Eq. 10-11 on that window's events, as the
sync check extracts it (fieldrig.sync.led), searched over the whole frame.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fieldrig.errors import FieldrigError
from fieldrig.station import Camera
from fieldrig.sync.led import LedMarker, find_led_marker

COLUMNS = ("name", "x_m", "y_m", "z_m", "start_s", "end_s")
MIN_MARKER_WEIGHT = 10.0
"""Sum of min(D+, D-) over the centroid window below which no marker is seen."""


class SurveyError(FieldrigError):
    """A survey file that cannot be used; the message names the file, line and column."""


@dataclass(frozen=True)
class SurveyPoint:
    name: str
    position_m: tuple[float, float, float]
    start_us: float
    end_us: float


def read_survey(path: str | Path) -> list[SurveyPoint]:
    """Parse a survey CSV; errors name the file, the line and the column."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise SurveyError(f"{path}: cannot read survey: {error.strerror}") from None
    reader = csv.DictReader(text.splitlines())
    missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
    if missing:
        raise SurveyError(f"{path}: line 1: missing column(s) {', '.join(missing)} "
                          f"(need {', '.join(COLUMNS)})")
    points: list[SurveyPoint] = []
    names: set[str] = set()
    for line, row in enumerate(reader, start=2):
        values = {}
        for column in COLUMNS[1:]:
            try:
                values[column] = float(row[column])
            except (TypeError, ValueError):
                raise SurveyError(f"{path}: line {line}: column {column}: {row[column]!r} is "
                                  f"not a number") from None
            if not np.isfinite(values[column]):
                raise SurveyError(f"{path}: line {line}: column {column}: not finite")
        name = (row["name"] or "").strip()
        if not name:
            raise SurveyError(f"{path}: line {line}: column name: empty")
        if name in names:
            raise SurveyError(f"{path}: line {line}: column name: {name!r} given twice")
        if values["end_s"] <= values["start_s"]:
            raise SurveyError(f"{path}: line {line}: end_s {values['end_s']} is not after "
                              f"start_s {values['start_s']}")
        names.add(name)
        points.append(SurveyPoint(name, (values["x_m"], values["y_m"], values["z_m"]),
                                  values["start_s"] * 1e6, values["end_s"] * 1e6))
    if not points:
        raise SurveyError(f"{path}: no survey points")
    return points


def write_survey(path: str | Path, points: list[SurveyPoint]) -> Path:
    """The CSV :func:`read_survey` reads."""
    path = Path(path)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(COLUMNS)
        for p in points:
            writer.writerow([p.name, *(f"{c:.4f}" for c in p.position_m),
                             f"{p.start_us / 1e6:.6f}", f"{p.end_us / 1e6:.6f}"])
    return path


def find_markers(events: np.ndarray, camera: Camera, points: list[SurveyPoint],
                 flicker_hz: float) -> dict[str, LedMarker]:
    """Each survey point's marker in this camera's (time-ordered) events; points the
    camera does not see (out of frame, too few events) are left out."""
    found = {}
    t = events["t"]
    for point in points:
        lo, hi = np.searchsorted(t, [point.start_us, point.end_us])
        marker = find_led_marker(events[lo:hi], camera.width, camera.height, 1e6 / flicker_hz)
        if marker is not None and marker.weight >= MIN_MARKER_WEIGHT:
            found[point.name] = marker
    return found
