"""fieldrig analyze: the full measurement of a shot (DESIGN.md, "Analysis")."""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

    from fieldrig.clock import ClockPlacement
    from fieldrig.measure import MeasureConfig
    from fieldrig.station import Station

NAME = "analyze"
HELP = "Measure a shot: front radius and velocity per angle and view, 3D field, charge equivalent."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("shot", nargs="?", metavar="SHOT.h5", help="a fieldrig shot file")
    parser.add_argument("--station", metavar="STATION.toml",
                        help="station file, for the --raw form")
    parser.add_argument("--raw", action="append", default=[], metavar="NAME=FILE.raw",
                        help="one Prophesee EVT3/EVT2 recording per camera (repeat)")
    parser.add_argument("--json", metavar="OUT.json", help="write the result here")
    parser.add_argument("--report", metavar="DIR",
                        help="also write the report here: report.html beside its PNG plots")
    parser.add_argument("--at", nargs="+", type=float, default=[4.0, 6.0, 8.0], metavar="M",
                        help="distances (m) for velocity and charge (default: 4 6 8)")
    parser.add_argument("--config", metavar="PARAMS.toml",
                        help="measurement parameters (MeasureConfig fields) to override")
    parser.add_argument("--no-motion-field", action="store_true",
                        help="skip the 3D reconstruction")
    parser.add_argument("--strict-sync", action="store_true",
                        help="refuse (exit 1) when a camera's clock cannot be placed on the "
                             "master timeline, instead of measuring it per view only")
    parser.add_argument("--gauge", action="append", default=[], metavar="FILE",
                        help="pressure-gauge record(s), .csv or .h5 (repeat): compared with "
                             "the optical velocity where the front passes each (Table II)")


def load_config(path: str | None) -> MeasureConfig:
    from pydantic import ValidationError

    from fieldrig.errors import FieldrigError
    from fieldrig.measure import MeasureConfig

    if path is None:
        return MeasureConfig()
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as error:
        raise FieldrigError(f"{path}: cannot read parameters: {error.strerror}") from None
    except tomllib.TOMLDecodeError as error:
        raise FieldrigError(f"{path}: not valid TOML: {error}") from None
    try:
        return MeasureConfig.model_validate(data.get("measure", data))
    except ValidationError as error:
        problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in error.errors())
        raise FieldrigError(f"{path}: {problems}") from None


def load_shot(path: str) -> tuple[Station, dict[str, np.ndarray], int | None]:
    """Station, events per camera (master timeline) and fire time of a shot file."""
    from fieldrig.recording import ShotReader

    with ShotReader(path) as reader:
        events = {camera: reader.events(camera) for camera in reader.cameras}
        return reader.station, events, reader.fire_time_us


def shot_clocks(path: str) -> dict[str, ClockPlacement]:
    """How the recorder placed each camera of a shot file (its stored clock models)."""
    from fieldrig.recording import ShotReader
    from fieldrig.sync.sources import placement_of_model

    with ShotReader(path) as reader:
        return {camera: placement_of_model(reader.clock(camera), reader.station.cameras[camera])
                for camera in reader.cameras}


def load_raw(station_path: str, raw: list[str], strict: bool = False
             ) -> tuple[Station, dict[str, np.ndarray], dict[str, ClockPlacement]]:
    """Station, events per camera and clock placements from .raw files. Each camera's
    clock is placed by its station ``sync`` source (fieldrig.sync.sources); the events of
    a camera that could not be placed stay on its own clock (per-view results only),
    unless ``strict``, which raises SyncError naming it."""
    from fieldrig.errors import FieldrigError
    from fieldrig.formats import read_raw
    from fieldrig.station import load_station
    from fieldrig.sync.sources import Recording, place_clocks, verify_cable_by_led

    station = load_station(station_path)
    files: dict[str, str] = {}
    for item in raw:
        name, sep, file = item.partition("=")
        if not sep or not name or not file:
            raise FieldrigError(f"--raw {item!r}: expected NAME=FILE.raw")
        if name not in station.cameras:
            raise FieldrigError(f"--raw {item!r}: no camera {name!r} in {station_path} "
                                f"(it has {', '.join(station.cameras)})")
        if name in files:
            raise FieldrigError(f"--raw: camera {name!r} given twice")
        files[name] = file
    missing = [name for name in station.cameras if name not in files]
    if missing:
        raise FieldrigError(f"--raw: no file for camera(s) {', '.join(missing)} of "
                            f"{station_path}: give one NAME=FILE.raw per camera")
    recordings = {name: read_raw(file) for name, file in files.items()}
    placements = place_clocks(station, {name: Recording(rec.events, rec.triggers)
                                        for name, rec in recordings.items()})
    if strict:
        placements.raise_if_unplaced()
    events = {}
    for name, rec in recordings.items():
        model = placements[name].model
        if model is not None:
            rec.events["t"] = model.to_master(rec.events["t"])
        events[name] = rec.events
    placements = verify_cable_by_led(station, placements, events)
    if strict:
        placements.raise_if_unplaced()
    return station, events, dict(placements)


def clock_warnings(clocks: dict[str, ClockPlacement]) -> list[str]:
    """Each camera's clock in one line, then one per camera unplaced or placed with a note."""
    lines = []
    for name, clock in clocks.items():
        if clock.ok:
            spread = "" if clock.uncertainty_us is None else f" +- {clock.uncertainty_us:.2f}"
            lines.append(f"clock {name:<10} {clock.source:<8} offset {clock.offset_us:+.2f}{spread} us")
        else:
            lines.append(f"clock {name:<10} unplaced")
    for name, clock in clocks.items():
        if not clock.ok:
            lines.append(f"warning: camera {name!r}: clock not placed on the master timeline "
                         f"({clock.reason}); measured per view only")
        elif clock.reason:
            lines.append(f"note: camera {name!r}: clock by {clock.source}: {clock.reason}")
    return lines


def run(args: argparse.Namespace) -> int:
    import time

    from fieldrig.recording.superblock import check_intact

    if args.shot:  # a truncated file is named before the slow imports
        check_intact(args.shot)

    from fieldrig.errors import FieldrigError
    from fieldrig.measure import analyze, summary_table

    start = time.perf_counter()
    if args.shot and (args.raw or args.station):
        raise FieldrigError("give either SHOT.h5 or --station with --raw, not both")
    if args.shot:
        station, events, fire = load_shot(args.shot)
        clocks = shot_clocks(args.shot)
    elif args.station and args.raw:
        station, events, clocks = load_raw(args.station, args.raw, strict=args.strict_sync)
        fire = None
    else:
        raise FieldrigError("nothing to analyse: give SHOT.h5, or --station S.toml with "
                            "--raw NAME=FILE.raw per camera")
    gauges = []
    if args.gauge:
        from fieldrig.measure.gauges import read_gauges

        gauges = read_gauges(args.gauge)
    loaded = time.perf_counter()
    config = load_config(args.config)
    measurement = analyze(station, events, detonation_hint_us=fire, distances_m=args.at,
                          config=config, motion_field=not args.no_motion_field, clocks=clocks)
    result = measurement.result
    if gauges:
        from fieldrig.measure.gauges import compare
        from fieldrig.measure.summary import gauge_table

        result.gauges = compare(measurement, gauges)
    result.timings_s["load"] = loaded - start
    result.timings_s["total"] = time.perf_counter() - start
    print(summary_table(result))
    for line in clock_warnings(clocks):
        print(line)
    if result.gauges:
        print(gauge_table(result))
    if args.json:
        Path(args.json).write_text(result.model_dump_json(indent=1))
        print(f"wrote {args.json}")
    if args.report:
        from fieldrig.measure.page import write_page

        print(f"wrote {write_page(measurement, args.report, gauges)} and its plots")
    n = sum(len(e) for e in events.values())
    print(f"{n / 1e6:.1f} M events in {result.timings_s['total']:.2f} s "
          f"({n / 1e6 / max(result.timings_s['total'], 1e-9):.1f} M events/s)")
    return 0
