"""fieldrig coverage: how often the statistical 95 % intervals hold the simulator's truth."""

from __future__ import annotations

import argparse

NAME = "coverage"
HELP = ("Simulate N shots with different seeds and scenes, analyse each and report how "
        "often the 95 % velocity and charge intervals hold the truth (JSON + PNG).")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--shots", type=int, default=20, help="number of shots (default 20)")
    parser.add_argument("--first", type=int, default=0, help="index of the first scene (default 0)")
    parser.add_argument("--station", metavar="S.toml",
                        help="station file (default: the packaged paper scene)")
    parser.add_argument("--out", default="coverage", metavar="DIR",
                        help="where coverage.json and coverage.png go (default: coverage)")


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from fieldrig.errors import FieldrigError
    from fieldrig.sim import default_station_path
    from fieldrig.sim.coverage import run_coverage, summarise
    from fieldrig.station import load_station

    if args.shots < 1:
        raise FieldrigError(f"--shots {args.shots}: need at least one shot")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    station = load_station(args.station or default_station_path())

    def progress(index: int, shot) -> None:
        held = sum(1 for r in shot.rows if r["inside"])
        print(f"shot {index + 1 - args.first}/{args.shots} (scene {index}: "
              f"{1000 * shot.scene['charge_kg']:.0f} g, seed {shot.scene['seed']}): "
              f"{held}/{len(shot.rows)} intervals hold the truth", flush=True)

    shots = run_coverage(station, args.shots, args.first, progress)
    summary = summarise(shots)
    data = {"summary": summary, "shots": [{"scene": s.scene, "rows": s.rows} for s in shots]}
    (out / "coverage.json").write_text(json.dumps(data, indent=1))
    for quantity, row in summary.items():
        if quantity == "pooled":
            continue
        print(f"{quantity:18s} coverage {100 * row['coverage']:5.1f} % of {row['cases']}  "
              f"median half-width {100 * row['median_half_width_rel']:.2f} %  "
              f"rms error {100 * row['rms_error_rel']:.2f} %  "
              f"mean error {100 * row['mean_error_rel']:+.3f} %")
    pooled = summary["pooled"]
    print(f"pooled: {100 * pooled['coverage']:.1f} % of {pooled['cases']} intervals hold the truth")
    from fieldrig.measure.report import coverage_plot

    print(f"wrote {out / 'coverage.json'} and {coverage_plot(data, out / 'coverage.png')}")
    return 0
