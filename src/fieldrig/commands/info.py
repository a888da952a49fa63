"""fieldrig info: a human summary of a shot file (or JSON)."""

from __future__ import annotations

import argparse
import json

NAME = "info"
HELP = ("Summarise a shot file: station, cameras, events, time span, rates, clocks, drops; "
        "--verify reads and checks every chunk.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("shot", metavar="SHOT.h5", help="shot file")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--verify", action="store_true",
                        help="read every chunk: checksums, decompression, time order and the "
                             "index against the events; exit 1 naming each damaged part")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (--verify)")


_INCOMPLETE = ("INCOMPLETE (still being written, or the writer stopped: `fieldrig recover` "
               "makes such a file readable by any HDF5 reader)")


def _us(t: int | None) -> str:
    return "-" if t is None else f"{t / 1e6:.6f} s"


def format_info(info: dict) -> str:
    """The human-readable summary ``fieldrig info`` prints."""
    lines = [
        f"shot {info['shot_id']}" + (f"  ({info['label']})" if info["label"] else ""),
        f"  file       {info['path']}  {info['file_bytes'] / 1e6:.2f} MB  {info['format']}, "
        f"{info['compression']}",
        f"  status     {'complete' if info['complete'] else _INCOMPLETE}",
        f"  station    {info['station']}",
        f"  created    {info['created_utc']} by {info['software']}",
        f"  fire time  {_us(info['fire_time_us'])}",
        f"  truth      {'yes (simulated shot)' if info['truth'] else 'no'}",
        f"  checksums  {'Fletcher32 per chunk' if info['checksums'] else 'none (older file)'}",
    ]
    for name, camera in info["cameras"].items():
        counters = camera["counters"]
        clock = camera["clock"]
        rate = "-" if camera["rate_mev_s"] is None else f"{camera['rate_mev_s']:.3f} M events/s"
        residual = clock["residual_rms_us"]
        lines += [
            f"  camera {name}",
            f"    events   {camera['events']:,}  from {_us(camera['t_first_us'])} to "
            f"{_us(camera['t_last_us'])}  ({camera['span_us'] / 1e3:.3f} ms, {rate})",
            f"    triggers {camera['triggers']:,}",
            f"    clock    {clock['method']}: offset {clock['offset_us']:.3f} us, drift "
            f"{clock['drift_ppm']:.3f} ppm" + ("" if residual is None else
                                                f", residual {residual:.3f} us rms"),
            f"    counters received {counters['received']:,}, written {counters['written']:,},"
            f" dropped {counters['dropped']:,}",
        ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from fieldrig.recording.superblock import check_intact

    check_intact(args.shot)  # a truncated file is named before the slow imports

    from fieldrig.recording import ShotReader

    with ShotReader(args.shot) as reader:
        info = reader.info()
        print(json.dumps(info, indent=2) if args.json else format_info(info))
        if not args.verify:
            return 0
        from tqdm import tqdm

        total = sum(camera["events"] for camera in info["cameras"].values())
        with tqdm(total=total, unit="ev", unit_scale=True, desc="verify",
                  disable=args.no_progress) as bar:
            problems = reader.verify(progress=bar.update)
    for line in problems:
        print(line)
    print(f"verify: {len(problems)} problem(s) in {args.shot}" if problems else
          f"verify: every chunk of {args.shot} is intact ({total:,} events, checksums "
          f"{'checked' if info['checksums'] else 'absent: decompression and order checked'})")
    return 1 if problems else 0
