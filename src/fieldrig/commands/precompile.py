"""fieldrig precompile: compile every numba kernel into the cache, so nothing compiles later."""

from __future__ import annotations

import argparse

NAME = "precompile"
HELP = ("Compile every numba kernel into the numba cache (NUMBA_CACHE_DIR; fieldrig install "
        "runs it for the field PC's cache), so no command or shot waits for a compile.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    pass


def run(args: argparse.Namespace) -> int:
    import os
    import sys

    from fieldrig.precompile import precompile

    def report(line: str) -> None:
        print(f"fieldrig precompile: {line}", file=sys.stderr, flush=True)

    report(f"numba cache: {os.environ.get('NUMBA_CACHE_DIR') or 'numba default (beside the sources)'}")
    precompile(report)
    return 0
