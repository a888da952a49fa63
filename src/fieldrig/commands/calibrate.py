"""fieldrig calibrate: cameras' intrinsics and extrinsics from LED markers at surveyed points."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fieldrig.calibrate import CameraCalibration
    from fieldrig.station import Station

NAME = "calibrate"
HELP = ("Calibrate every camera (focal length, principal point, pose) from LED markers "
        "at RTK-surveyed points; write the calibrated station file (Table I).")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", nargs="?", metavar="SURVEY.h5",
                        help="the survey's recording (a fieldrig shot file, master timeline)")
    parser.add_argument("--survey", metavar="POINTS.csv",
                        help="surveyed marker points: name,x_m,y_m,z_m,start_s,end_s")
    parser.add_argument("--out", metavar="STATION.toml", help="calibrated station file to write")
    parser.add_argument("--json", metavar="REPORT.json", help="per-camera and per-point report")
    parser.add_argument("--plot", metavar="PLOT.png",
                        help="markers and their reprojection residuals per camera")
    parser.add_argument("--flicker-hz", type=float,
                        help="marker flicker rate (default: the station's [led] flicker_hz)")
    parser.add_argument("--simulate", metavar="DIR",
                        help="dry run: simulate a survey of the default station (or --station) "
                             "into DIR, calibrate it and compare with the truth")
    parser.add_argument("--station", metavar="S.toml", help="station for --simulate")
    parser.add_argument("--seed", type=int, default=1, help="survey seed for --simulate")
    parser.add_argument("--markers", type=int, default=24, help="markers for --simulate (24)")
    parser.add_argument("--effect", type=int, default=0, metavar="N",
                        help="with --simulate: also calibrate N more surveys and report how "
                             "each moves the velocity and charge of the default shot")


def table_i(station: Station, results: dict[str, CameraCalibration],
            truth: Station | None = None) -> str:
    """Table I's rows per camera (with the truth's values beside them when given)."""
    names = list(results)
    rows = [["camera", *names]]

    def add(label: str, cell) -> None:
        rows.append([label, *(cell(n) for n in names)])

    def fmt(values, digits: int) -> str:
        return "(" + ", ".join(f"{v:.{digits}f}" for v in values) + ")"

    add("focal length (px)", lambda n: f"{results[n].solution.focal_px:.2f}")
    add("principal point (px)", lambda n: fmt(results[n].solution.principal_px, 2))
    add("optical centre (m)", lambda n: fmt(results[n].solution.position_m, 3))
    add("Euler angles xyz (rad)", lambda n: fmt(results[n].solution.euler_xyz_rad(), 4))
    add("translation (m)", lambda n: fmt(results[n].solution.translation_m, 3))
    add("reprojection mean (px)", lambda n: f"{results[n].solution.reprojection_px.mean():.3f}")
    add("reprojection max (px)", lambda n: f"{results[n].solution.reprojection_px.max():.3f}")
    add("markers used", lambda n: str(len(results[n].points)))
    add("focal length stderr (px)", lambda n: f"{results[n].solution.stderr['focal_px']:.2f}")
    if truth is not None:
        cams = truth.cameras
        add("truth: focal length", lambda n: f"{cams[n].focal_px:.2f}")
        add("truth: principal point", lambda n: fmt(cams[n].principal_px, 2))
        add("truth: optical centre", lambda n: fmt(cams[n].position_m, 3))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(widths[i]) for i, c in enumerate(r)) for r in rows)


def residual_plot(station: Station, results: dict[str, CameraCalibration], path: str):
    """Each camera's markers (as extracted) and their reprojection residuals x 200."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.5 * len(results), 3.6),
                             constrained_layout=True, squeeze=False)
    for ax, (name, c) in zip(axes[0], results.items(), strict=True):
        camera = station.cameras[name]
        r = c.solution.residuals_px
        ax.quiver(c.pixels[:, 0], c.pixels[:, 1], r[:, 0], r[:, 1], angles="xy", scale_units="xy",
                  scale=1 / 200, color="tab:red", width=0.004)
        ax.plot(c.pixels[:, 0], c.pixels[:, 1], "k.", ms=4)
        ax.set_xlim(0, camera.width)
        ax.set_ylim(camera.height, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{name}: {len(c.points)} markers, reprojection mean "
                     f"{c.solution.reprojection_px.mean():.2f} px (arrows x200)", fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def report(results: dict[str, CameraCalibration]) -> dict:
    """The JSON report: per camera its parameters, their standard errors, per point."""
    out = {}
    for name, c in results.items():
        s = c.solution
        out[name] = {
            "focal_px": s.focal_px, "principal_px": list(s.principal_px),
            "position_m": s.position_m.tolist(), "rotation": s.rotation.tolist(),
            "euler_xyz_rad": s.euler_xyz_rad().tolist(), "translation_m": s.translation_m.tolist(),
            "stderr": s.stderr, "reprojection_mean_px": float(s.reprojection_px.mean()),
            "reprojection_rms_px": float((s.reprojection_px**2).mean() ** 0.5),
            "points": [{"name": p, "pixel": list(map(float, c.pixels[k])),
                        "residual_px": list(map(float, s.residuals_px[k])),
                        "reprojection_px": float(s.reprojection_px[k])}
                       for k, p in enumerate(c.points)]}
    return out


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from fieldrig.calibrate import calibrate_station, read_survey, write_survey
    from fieldrig.errors import FieldrigError
    from fieldrig.station import load_station
    from fieldrig.tomlwrite import dumps

    truth = None
    if args.simulate:
        from fieldrig.sim import SimConfig, default_station_path
        from fieldrig.sim.survey import record_survey, simulate_survey, survey_layout

        out_dir = Path(args.simulate)
        out_dir.mkdir(parents=True, exist_ok=True)
        truth = load_station(args.station or default_station_path())
        print(f"simulating a survey of {truth.name}: {args.markers} markers, seed {args.seed}",
              flush=True)
        survey = simulate_survey(truth, survey_layout(truth, args.markers, args.seed),
                                 SimConfig(seed=args.seed))
        args.recording = str(record_survey(survey, out_dir / "survey.h5"))
        args.survey = str(write_survey(out_dir / "survey.csv", survey.points))
        args.out = args.out or str(out_dir / "station_calibrated.toml")
        args.json = args.json or str(out_dir / "calibration.json")
        args.plot = args.plot or str(out_dir / "calibration.png")
        print(f"wrote {args.recording} and {args.survey}")
    if not args.recording or not args.survey:
        raise FieldrigError("give SURVEY.h5 and --survey POINTS.csv (or --simulate DIR)")
    from fieldrig.commands.analyze import load_shot

    station, events, _ = load_shot(args.recording)
    points = read_survey(args.survey)
    calibrated, results = calibrate_station(station, events, points, args.flicker_hz)
    print(table_i(calibrated, results, truth))
    if args.out:
        header = (f"{calibrated.name}: calibrated by fieldrig calibrate from {args.recording}\n"
                  f"and {args.survey}; reprojection error (mean px): "
                  + ", ".join(f"{n} {r.solution.reprojection_px.mean():.3f}"
                              for n, r in results.items()))
        Path(args.out).write_text(dumps(calibrated.to_toml_dict(), header))
        print(f"wrote {args.out}")
    if args.json:
        Path(args.json).write_text(json.dumps(report(results), indent=1))
        print(f"wrote {args.json}")
    if args.plot:
        print(f"wrote {residual_plot(calibrated, results, args.plot)}")
    if args.simulate and args.effect:
        _effect(truth, args.seed, args.effect, args.markers, Path(args.simulate))
    return 0


def _effect(station: Station, seed: int, count: int, markers: int, out_dir) -> None:
    import json

    import numpy as np

    from fieldrig.sim import SimConfig, simulate_shot
    from fieldrig.sim.record import fit_shot_clocks
    from fieldrig.sim.survey import calibration_effect

    print(f"simulating the default shot (seed 1) for the effect of {count} survey calibrations",
          flush=True)
    shot = simulate_shot(station, SimConfig(seed=1), duration_ms=30.0)
    clocks, _ = fit_shot_clocks(shot)
    events = {n: e.copy() for n, e in shot.events.items()}
    for name, e in events.items():
        e["t"] = clocks[name].to_master(e["t"])
    rows = calibration_effect(station, events, shot.truth.detonation_time_us,
                              list(range(seed + 1, seed + 1 + count)), markers)
    for row in rows:
        print(f"survey seed {row['seed']}: velocity " + ", ".join(
            f"{d:g} m {100 * v:+.3f} %" for d, v in row["velocity_change_rel"].items())
            + "; charge " + ", ".join(f"{d:g} m {100 * v:+.2f} %"
                                      for d, v in row["charge_change_rel"].items())
            + f"; combined {100 * row['combined_change_rel']:+.2f} %")
    for key in ("velocity_change_rel", "charge_change_rel"):
        for d in rows[0][key]:
            values = np.array([r[key][d] for r in rows])
            print(f"{key.split('_')[0]} at {d:g} m: rms change {100 * np.sqrt(np.mean(values**2)):.3f} %")
    combined = np.array([r["combined_change_rel"] for r in rows])
    print(f"combined charge: rms change {100 * np.sqrt(np.mean(combined**2)):.2f} %")
    (out_dir / "calibration_effect.json").write_text(json.dumps(rows, indent=1, default=str))
    print(f"wrote {out_dir / 'calibration_effect.json'}")
