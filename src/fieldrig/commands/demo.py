"""fieldrig demo: simulate the default shot, record it, measure it, compare with the truth."""

from __future__ import annotations

import argparse

NAME = "demo"
HELP = ("Simulate the default three-camera 600 g shot, record it, analyse it and report "
        "the measurement against the simulator's ground truth.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo", metavar="DIR",
                        help="where the shot file, result JSON and report go (default: demo)")
    parser.add_argument("--station", metavar="S.toml",
                        help="station file (default: the packaged paper scene)")
    parser.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    parser.add_argument("--at", nargs="+", type=float, default=[4.0, 6.0, 8.0], metavar="M",
                        help="distances (m) for velocity and charge (default: 4 6 8)")


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from fieldrig import physics
    from fieldrig.commands.analyze import load_shot, shot_clocks
    from fieldrig.errors import FieldrigError
    from fieldrig.measure import analyze, summary_table
    from fieldrig.measure.page import write_page
    from fieldrig.sim import default_station_path, resolve_config, simulate_shot
    from fieldrig.sim.record import (
        fit_shot_clocks,
        record_shot,
        simulate_preshot,
        store_preshot_check,
    )
    from fieldrig.station import load_station

    start = time.perf_counter()
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise FieldrigError(f"{out}: cannot make the output directory: "
                            f"{error.strerror or error}") from None
    station_path = Path(args.station) if args.station else default_station_path()
    station = load_station(station_path)
    config = resolve_config(station.sim, {"seed": args.seed}, source=f"{station_path} [sim]")
    print(f"simulating {station.name}: {len(station.camera)} cameras, "
          f"{1000 * (config.charge_kg or station.blast.charge_kg or 0):.0f} g, seed {args.seed}",
          flush=True)
    # 30 ms: 2 ms before detonation, and the front passes 11.5 m at 26.4 ms (600 g).
    shot = simulate_shot(station, config, duration_ms=30.0)
    preshot = simulate_preshot(shot) if station.led is not None and config.led else None
    clocks, failures = fit_shot_clocks(shot, preshot)
    for camera, reason in failures.items():
        print(f"  clock fit failed for {camera}: {reason} (using the true clock)")
    shot_path = record_shot(shot, out / f"shot_seed{args.seed}.h5", clocks)
    if preshot is not None:  # so that `fieldrig sync-check` on the demo's shot has its window
        check = store_preshot_check(shot_path, shot, preshot, clocks)
        print(f"pre-shot LED sync check {check.status} (stored in the shot file)")
    simulated = time.perf_counter()
    print(f"recorded {shot.event_count / 1e6:.1f} M events to {shot_path} "
          f"({simulated - start:.1f} s)", flush=True)

    from fieldrig.measure.gauges import compare, read_gauges
    from fieldrig.measure.summary import gauge_table
    from fieldrig.sim.gauges import write_gauges

    gauge_files = write_gauges(shot.truth, config.gauges, out / "gauges")
    print(f"wrote {len(config.gauges.gauges)} gauge records to {out / 'gauges'} (CSV and HDF5)")

    station_rec, events, fire = load_shot(str(shot_path))
    measurement = analyze(station_rec, events, detonation_hint_us=fire, distances_m=args.at,
                          clocks=shot_clocks(str(shot_path)))
    analysed = time.perf_counter()
    result = measurement.result
    gauges = read_gauges([p for p in gauge_files if p.suffix == ".h5"])
    result.gauges = compare(measurement, gauges)
    truth = shot.truth
    truth_velocity = {d: float(physics.empirical_velocity(d, truth.charge_kg)) for d in args.at}
    print(f"analysed in {analysed - simulated:.1f} s\n")
    print(summary_table(result, truth_velocity, truth.charge_kg))
    print()
    print(gauge_table(result))
    if truth.detonation_time_us is not None and result.detonation_us is not None:
        print(f"true detonation: {truth.detonation_time_us} us "
              f"(measured {result.detonation_us - truth.detonation_time_us:+.0f} us off)")
    (out / "analysis.json").write_text(result.model_dump_json(indent=1))
    page = write_page(measurement, out / "report", gauges, truth_velocity, truth.charge_kg,
                      title=f"Simulated shot, seed {args.seed}")
    print(f"\nwrote {out / 'analysis.json'} and {page} with its plots "
          f"({time.perf_counter() - start:.1f} s in all)")
    return 0
