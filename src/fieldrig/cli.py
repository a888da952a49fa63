"""The ``fieldrig`` command line: one subcommand per module in fieldrig.commands."""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

from fieldrig import __version__, commands
from fieldrig.compiling import report_compiles, use_field_pc_cache
from fieldrig.errors import FieldrigError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fieldrig",
        description="Record, monitor and measure blast shock waves with event cameras.",
    )
    parser.add_argument("--version", action="version", version=f"fieldrig {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"fieldrig.commands.{info.name}")
        # argparse %-formats help texts: a '%' in one ("95 %") broke `fieldrig --help`.
        help_text = module.HELP.replace("%", "%%")
        command = sub.add_parser(module.NAME, help=help_text, description=help_text)
        module.add_arguments(command)
        # A command that runs no kernel (NUMBA = False) does not pay numba's import.
        command.set_defaults(run=module.run, uses_numba=getattr(module, "NUMBA", True))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    use_field_pc_cache()
    if args.uses_numba:
        report_compiles()
    try:
        return int(args.run(args) or 0)
    except FieldrigError as error:
        print(f"fieldrig {args.command}: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"fieldrig {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
