"""fieldrig install: set up a field PC (user, venv, config, udev, unit, journald, numba cache)."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "install"
NUMBA = False
HELP = ("Set up this PC for the daemon from a fieldrig release folder: service user, venv "
        "under /opt/fieldrig, /etc/fieldrig, udev rules, systemd unit, journald, compiled "
        "kernels. Idempotent (deploy/INSTALL.md).")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", type=Path, required=True, metavar="DIR",
                        help="the fieldrig release folder (a checkout: deploy/, systemd/, docs/)")
    parser.add_argument("--root", type=Path, default=Path("/"), metavar="DIR",
                        help="file system to install into (default /; a folder for tests and images)")
    parser.add_argument("--pulsebox-serial", metavar="SERIAL",
                        help="the pulse box's USB serial, for its /dev/fieldrig-pulsebox link "
                             "(kept from the installed rules when not given)")
    parser.add_argument("--upgrade", action="store_true",
                        help="install --source into the existing venv (a new release)")
    parser.add_argument("--python", default="/usr/bin/python3",
                        help="interpreter the venv is made from (default /usr/bin/python3)")
    parser.add_argument("--pip-arg", action="append", default=[], metavar="ARG",
                        help="extra pip option, e.g. --pip-arg=--no-index "
                             "--pip-arg=--find-links=/media/usb/wheels (repeatable)")
    parser.add_argument("--no-precompile", action="store_true",
                        help="leave the numba cache as it is")


def run(args: argparse.Namespace) -> int:
    from fieldrig.install import install

    report = install(args.root, args.source, pulsebox_serial=args.pulsebox_serial,
                     python=args.python, pip_args=args.pip_arg, upgrade=args.upgrade,
                     precompile=not args.no_precompile)
    changed = len(report.changed())
    print(f"fieldrig install: done, {changed} step(s) changed something" if changed else
          "fieldrig install: done, everything was already in place")
    for line in report.todo():
        print(f"fieldrig install: left to you: {line}")
    return 0
