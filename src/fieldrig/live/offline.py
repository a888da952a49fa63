"""The offline pass at the end of a shot: measure's analysis of the closed file.

The full result goes beside the file (``<shot_id>.analysis.json``, the format of
``fieldrig analyze --json``); the summary keeps the headline numbers.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def analyze_shot_file(path: Path) -> dict[str, Any]:
    """Analyse a shot file; the summary's ``offline`` block."""
    from fieldrig.measure.analysis import analyze
    from fieldrig.recording import ShotReader

    with ShotReader(path) as reader:
        station = reader.station
        events = {camera: reader.events(camera) for camera in reader.cameras}
        fire_us = reader.fire_time_us
    result = analyze(station, events, detonation_hint_us=fire_us, motion_field=False).result
    full = result.model_dump(mode="json")
    path.with_suffix(".analysis.json").write_text(json.dumps(full, indent=1))
    return {
        "analysis_file": path.with_suffix(".analysis.json").name,
        "detonation_us": result.detonation_us,
        "detonation_source": result.detonation_source,
        "velocity_at": [row.model_dump(mode="json") for row in result.velocity_at],
        "charge_equivalent": [row.model_dump(mode="json") for row in result.charge_equivalent],
        "charge_combined": result.charge_combined.model_dump(mode="json"),
        "cameras": {name: {"events": cam.events, "sectors": len(cam.angles),
                           "sectors_ok": sum(1 for a in cam.angles if a.status == "ok")}
                    for name, cam in result.cameras.items()},
    }
