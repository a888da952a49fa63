"""fieldrig sync-check: verify the cameras' sync on a shot file with the LED marker."""

from __future__ import annotations

import argparse

NAME = "sync-check"
HELP = "Check camera sync on a shot file with the LED marker: table, JSON, exit 1 on FAIL."

DEFAULT_WINDOW_MS = 200.0
FIRE_MARGIN_US = 5_000
"""The default window ends this long before the fire time: the flash drowns the LED."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("shot", metavar="SHOT.h5", help="shot file (complete or being written)")
    parser.add_argument("--json", metavar="OUT.json", help="also write the report as JSON")
    parser.add_argument("--threshold-us", type=float, default=10.0,
                        help="largest offset from the master that passes (default 10 us)")
    parser.add_argument("--window-ms", type=float, default=DEFAULT_WINDOW_MS,
                        help=f"length of the LED window (default {DEFAULT_WINDOW_MS:g} ms)")
    parser.add_argument("--t0-us", type=int, default=None,
                        help="master time the LED window starts (default: the window ending "
                             "5 ms before the fire time, else the start of the recording)")


def choose_window(start_us: int, end_us: int, fire_us: int | None, window_us: int,
                  t0_us: int | None) -> tuple[int, int]:
    """The LED window: given, else just before the fire, else from the start."""
    if t0_us is not None:
        return t0_us, t0_us + window_us
    if fire_us is not None and fire_us - FIRE_MARGIN_US - window_us >= start_us:
        return fire_us - FIRE_MARGIN_US - window_us, fire_us - FIRE_MARGIN_US
    return start_us, min(end_us, start_us + window_us)


def run(args: argparse.Namespace) -> int:
    from fieldrig.recording.superblock import check_intact

    check_intact(args.shot)  # a truncated file is named before the slow imports

    import json

    from fieldrig.errors import FieldrigError
    from fieldrig.recording import ShotReader
    from fieldrig.sync import fit_clock_report, sync_check

    with ShotReader(args.shot) as reader:
        station = reader.station
        master = station.master.name
        span = reader.info()["cameras"][master]
        if not span["events"]:
            raise FieldrigError(f"{args.shot}: master camera {master!r} recorded no events")
        start, end = span["t_first_us"], span["t_last_us"]
        t0, t1 = choose_window(start, end, reader.fire_time_us, round(args.window_ms * 1000),
                               args.t0_us)
        events = {cam: reader.events(cam, t0, t1) for cam in reader.cameras}
        clocks = {cam: reader.clock(cam) for cam in reader.cameras}
        # Refitting the recorded edges (master timeline, docs/recording.md) names the
        # cameras with no or too few pulses, whatever clock the recorder applied.
        clock_fit = fit_clock_report(station, {cam: reader.triggers(cam) for cam in reader.cameras})
    report = sync_check(station, events, clocks, threshold_us=args.threshold_us,
                        clock_fit=clock_fit)
    print(report.table())
    if args.json:
        with open(args.json, "w") as f:
            json.dump({**report.to_json_dict(), "clock_fit": clock_fit.model_dump(mode="json")},
                      f, indent=2)
    return 0 if report.passed else 1
