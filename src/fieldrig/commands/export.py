"""fieldrig export: one camera of a shot file as a Prophesee EVT3 .raw recording."""

from __future__ import annotations

import argparse

NAME = "export"
HELP = "Export one camera of a shot file as EVT3 .raw (times from an epoch kept in the header)."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("shot", metavar="SHOT.h5", help="shot file")
    parser.add_argument("out", metavar="OUT.raw", help="EVT3 file to write")
    parser.add_argument("--camera", required=True, metavar="NAME", help="camera to export")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from fieldrig.recording.superblock import check_intact

    check_intact(args.shot)  # a truncated file is named before the slow imports

    from tqdm import tqdm

    from fieldrig.recording import ShotReader
    from fieldrig.recording.convert import EPOCH_KEY, shot_to_raw

    with ShotReader(args.shot) as reader:
        total = reader.event_count(args.camera)
    # Without a terminal (disable=None) or on error (leave=False) the bar leaves no line.
    with tqdm(total=total, unit="ev", unit_scale=True, desc="export", leave=False,
              disable=True if args.no_progress else None) as bar:
        epoch = shot_to_raw(args.shot, args.camera, args.out, progress=bar.update)
    print(f"{args.out}: {total} events of camera {args.camera!r}; times are relative to "
          f"{epoch} us on the shot's master timeline (header key {EPOCH_KEY})")
    return 0
