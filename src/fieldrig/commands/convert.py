"""fieldrig convert: a Prophesee .raw recording (EVT3 or EVT2) to a one-camera shot file."""

from __future__ import annotations

import argparse

NAME = "convert"
HELP = "Convert an EVT3/EVT2 .raw recording into a one-camera HDF5 shot file."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("raw", metavar="IN.raw", help="Prophesee EVT3 or EVT2 recording")
    parser.add_argument("out", metavar="OUT.h5", help="shot file to write")
    parser.add_argument("--station", metavar="STATION.toml",
                        help="station file holding the camera (default: a minimal camera "
                             "entry from the raw header's geometry)")
    parser.add_argument("--camera", metavar="NAME",
                        help="camera of the station this recording comes from (needed when "
                             "the station has several); names the camera without a station")
    parser.add_argument("--shot-id", help="shot id (default: the input file's stem)")
    parser.add_argument("--label", default="", help="free text stored with the shot")
    parser.add_argument("--compression", default=None,
                        help="HDF5 filter (default: the recorder's choice, see docs/recording.md)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import os

    from tqdm import tqdm

    from fieldrig.formats import read_header
    from fieldrig.recording import DEFAULT_COMPRESSION
    from fieldrig.recording.convert import raw_to_shot
    from fieldrig.station import load_station

    station = load_station(args.station) if args.station else None
    header = read_header(args.raw)  # a missing or bad file: one line, before any bar
    total = os.path.getsize(args.raw) - header.data_offset
    # Without a terminal (disable=None) or on error (leave=False) the bar leaves no line.
    with tqdm(total=total, unit="B", unit_scale=True, desc="convert", leave=False,
              disable=True if args.no_progress else None) as bar:
        result = raw_to_shot(args.raw, args.out, station=station, camera=args.camera,
                             shot_id=args.shot_id, label=args.label,
                             compression=args.compression or DEFAULT_COMPRESSION,
                             progress=bar.update)
    entry = result.station.camera[0]
    if result.station_is_minimal:
        print(f"no station given: wrote a minimal camera entry {entry.name!r} "
              f"({entry.width}x{entry.height} from the raw header; placeholder calibration)")
    print(f"{args.out}: camera {entry.name!r}, {result.events} events, "
          f"{result.triggers} trigger edges")
    return 0
