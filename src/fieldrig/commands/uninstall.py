"""fieldrig uninstall: take fieldrig off a field PC; shots are never removed."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "uninstall"
NUMBA = False
HELP = ("Remove what `fieldrig install` set up (unit, udev rules, journald drop-in, "
        "/opt/fieldrig, numba cache); --purge also /etc/fieldrig and the user. Shots stay.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--root", type=Path, default=Path("/"), metavar="DIR",
                        help="file system to uninstall from (default /)")
    parser.add_argument("--purge", action="store_true",
                        help="also remove /etc/fieldrig (station, tokens) and the fieldrig user")


def run(args: argparse.Namespace) -> int:
    from fieldrig.install import uninstall

    uninstall(args.root, purge=args.purge)
    print("fieldrig uninstall: done (shots, if any, are still in /var/lib/fieldrig)")
    return 0
