"""fieldrig bench: measure whether this machine keeps up, against the peer libraries."""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil

NAME = "bench"
HELP = "Benchmark decode, recording, analysis and the live path against peers (M events/s, ratios)."


def _sections() -> dict[str, object]:
    from fieldrig import bench

    modules = {}
    for info in sorted(pkgutil.iter_modules(bench.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"fieldrig.bench.{info.name}")
        modules[module.NAME] = module
    return modules


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--only", action="append", metavar="SECTION",
                        help="run only this section (repeatable); default: all")
    parser.add_argument("--quick", action="store_true", help="smaller inputs, fewer repeats")
    parser.add_argument("--json", metavar="OUT.json", help="also write the results as JSON")


def run(args: argparse.Namespace) -> int:
    import logging

    from fieldrig.errors import FieldrigError

    if not args.verbose:
        # The live section runs whole shots and an HTTP server: keep their logs out of the table.
        for noisy in ("fieldrig", "httpx", "uvicorn"):
            logging.getLogger(noisy).setLevel(logging.WARNING)

    sections = _sections()
    chosen = args.only or list(sections)
    unknown = sorted(set(chosen) - set(sections))
    if unknown:
        raise FieldrigError(f"unknown section(s) {unknown}; choose from {sorted(sections)}")
    results = []
    for name in chosen:
        print(f"== {name}", flush=True)
        section_results = sections[name].run(quick=args.quick)
        by_name = {r.name: r for r in section_results}
        for r in section_results:
            line = f"  {r.name:<44} {r.value:10.2f} {r.unit}"
            baseline = by_name.get(r.baseline) if r.baseline else None
            if baseline is not None and baseline.value:
                line += f"   x{r.value / baseline.value:.2f} vs {r.baseline}"
            if r.meets_target is not None:
                bound = "<=" if r.lower_is_better else ">="
                verdict = "met" if r.meets_target else "NOT met"
                line += f"   (target {bound} {r.target:g}: {verdict})"
            if r.note:
                line += f"   {r.note}"
            print(line, flush=True)
        results.extend(section_results)
    if args.json:
        with open(args.json, "w") as f:
            json.dump([r.to_dict() for r in results], f, indent=2)
    return 0
