"""fieldrig simulate: dry-run a station file, recording a simulated shot to HDF5."""

from __future__ import annotations

import argparse

NAME = "simulate"
HELP = "Simulate a shot of a station (blast, cameras, pulse train) and record it to a shot file."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--station", metavar="S.toml",
                        help="station file (default: the packaged paper scene)")
    parser.add_argument("--out", metavar="SHOT.h5", required=True, help="shot file to write")
    parser.add_argument("--seed", type=int, help="random seed (overrides [sim] seed)")
    parser.add_argument("--charge-kg", type=float, help="TNT equivalent (overrides the station)")
    parser.add_argument("--duration-ms", type=float, default=40.0,
                        help="recorded master time, pre-trigger included (default 40)")
    parser.add_argument("--pre-trigger-ms", type=float, default=2.0,
                        help="of which before detonation (default 2)")
    parser.add_argument("--gauges", metavar="DIR",
                        help="also write the scene's pressure-gauge records here (CSV and HDF5)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="any other [sim] setting, VALUE as TOML (repeatable), "
                             "e.g. --set asymmetry=0.03 --set flash=false")


def _parse_sets(items: list[str]) -> dict[str, object]:
    import tomllib

    from fieldrig.sim import SimError

    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise SimError(f"--set {item!r}: expected KEY=VALUE")
        try:
            out[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = value  # a bare word: take it as a string
    return out


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from tqdm import tqdm

    from fieldrig.sim import default_station_path, resolve_config, simulate_shot
    from fieldrig.sim.record import (
        PRESHOT_WINDOW_MS,
        fit_shot_clocks,
        record_shot,
        simulate_preshot,
        store_preshot_check,
    )
    from fieldrig.station import load_station

    start = time.perf_counter()
    station_path = Path(args.station) if args.station else default_station_path()
    station = load_station(station_path)
    # --seed and --charge-kg when given; else what --set says (it was dropped before).
    options = {"seed": args.seed, "charge_kg": args.charge_kg}
    overrides = {**_parse_sets(args.set), **{k: v for k, v in options.items() if v is not None}}
    config = resolve_config(station.sim, overrides, source=f"{station_path} [sim]")
    cameras = [c.name for c in station.camera]

    # disable=None: no bar unless stderr is a terminal, so that errors stay one line.
    with tqdm(total=len(cameras), desc="simulate", unit="camera", leave=False, disable=None) as bar:
        shot = simulate_shot(station, config, duration_ms=args.duration_ms,
                             pre_trigger_ms=args.pre_trigger_ms, progress=lambda _: bar.update())

    with tqdm(total=1, desc="fit clocks", leave=False, disable=None) as bar:
        preshot = simulate_preshot(shot) if station.led is not None and config.led else None
        clocks, failures = fit_shot_clocks(shot, preshot)
        bar.update()
    for name, reason in failures.items():
        # A dry run should still yield a file: say so, and fall back on the truth.
        print(f"warning: camera {name!r}: clock fit failed ({reason}); "
              f"using the simulator's true clock")

    out = Path(args.out)
    with tqdm(total=len(cameras), desc="record", unit="camera", leave=False, disable=None) as bar:
        record_shot(shot, out, clocks, progress=lambda _: bar.update())
    check = store_preshot_check(out, shot, preshot, clocks) if preshot is not None else None

    elapsed = time.perf_counter() - start
    print(f"{out}: station {station.name!r} ({station_path}), seed {config.seed}, "
          f"{shot.truth.charge_kg:g} kg, {args.duration_ms:g} ms")
    for name in cameras:
        clock = clocks[name]
        residual = (f", fit rms {clock.residual_rms_us:.2f} us"
                    if clock.residual_rms_us is not None else "")
        print(f"  {name:<12} {len(shot.events[name]):>10,} events  "
              f"{len(shot.triggers[name]):>5} edges  clock {clock.method}{residual}")
    if check is not None:
        worst = max((c.bound_us or 0.0 for c in check.cameras.values()), default=0.0)
        print(f"  pre-shot LED check {check.status} over {PRESHOT_WINDOW_MS:g} ms "
              f"(worst 95 % bound {worst:.2f} us, threshold {check.threshold_us:g} us), stored")
    print(f"  {shot.event_count:,} events, {out.stat().st_size / 1e6:.1f} MB, {elapsed:.1f} s")
    if args.gauges:
        from fieldrig.sim.gauges import write_gauges

        paths = write_gauges(shot.truth, config.gauges, args.gauges)
        print(f"  gauge records: {', '.join(str(p) for p in paths)}")
    return 0
