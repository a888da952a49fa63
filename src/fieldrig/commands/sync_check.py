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


INCOMPLETE_EXIT = 3
"""Exit status when the file holds too few LED periods for a verdict (not a sync FAIL)."""


def run(args: argparse.Namespace) -> int:
    from fieldrig.recording.superblock import check_intact

    check_intact(args.shot)  # a truncated file is named before the slow imports

    import json

    import numpy as np

    from fieldrig.errors import FieldrigError
    from fieldrig.recording import ShotReader
    from fieldrig.sync import fit_clock_report, sync_check
    from fieldrig.sync.stored import load_check

    window_us = round(args.window_ms * 1000)
    with ShotReader(args.shot) as reader:  # first: it names a missing or damaged file
        stored = load_check(reader) if args.t0_us is None else None
        station = reader.station
        if station.led is None:
            raise FieldrigError(f"{args.shot}: station {station.name!r} has no [led] table: "
                                "the sync check needs the LED")
        master = station.master.name
        clocks = {cam: reader.clock(cam) for cam in reader.cameras}
        # Refitting the recorded edges names the cameras with no or too few pulses,
        # whatever clock the recorder applied.
        triggers = {cam: reader.triggers(cam) for cam in reader.cameras}
        if stored is not None:  # the check's own edges come first: they are older
            triggers = {cam: np.concatenate([stored.triggers.get(cam, t[:0]), t])
                        for cam, t in triggers.items()}
        clock_fit = fit_clock_report(station, triggers)
        if stored is not None:
            (t0, t1), events = stored.window_us, stored.events
            where = f"the pre-shot LED window stored in the file ({stored.when})"
        else:
            span = reader.info()["cameras"][master]
            if not span["events"]:
                raise FieldrigError(f"{args.shot}: master camera {master!r} recorded no events")
            t0, t1 = choose_window(span["t_first_us"], span["t_last_us"] + 1, reader.fire_time_us,
                                   window_us, args.t0_us)
            t1 = min(_usable_end(t0, t1, reader.fire_time_us, args.t0_us), span["t_last_us"] + 1)
            t0 = min(t0, t1)
            events = {cam: reader.events(cam, t0, t1) for cam in reader.cameras}
            where = "the shot's own events"
    hz = station.led.flicker_hz
    recorded, needed = int((t1 - t0) * hz // 1e6), int(window_us * hz // 1e6)
    print(f"window: [{t0}, {t1}) us on the master timeline ({(t1 - t0) / 1000:g} ms, "
          f"{recorded} LED periods at {hz:g} Hz), from {where}")
    report = sync_check(station, events, clocks, threshold_us=args.threshold_us, clock_fit=clock_fit)
    print(report.table())
    status, code = report.status, 0 if report.passed else 1
    if stored is None and recorded < needed:
        status, code = "INCOMPLETE", INCOMPLETE_EXIT
        print(f"sync check INCOMPLETE: only {recorded} of {needed} LED periods recorded "
              f"(the check needs {args.window_ms:g} ms of LED before the fire; the file holds "
              f"no pre-shot check): no verdict, which is not a sync FAIL. Run the check before "
              f"the shot (the daemon does while armed) or record a longer pre-trigger window.")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({**report.to_json_dict(), "status": status, "window_source": where,
                       "periods_recorded": recorded, "periods_needed": needed,
                       "clock_fit": clock_fit.model_dump(mode="json")}, f, indent=2)
    return code


def _usable_end(t0: int, t1: int, fire_us: int | None, t0_us: int | None) -> int:
    """The flash drowns the LED: a window not chosen by hand ends FIRE_MARGIN_US before it."""
    if fire_us is None or t0_us is not None:
        return t1
    return max(t0, min(t1, fire_us - FIRE_MARGIN_US))
