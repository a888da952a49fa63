"""fieldrig recover: make a shot file left open by a dead writer readable, and summarise it."""

from __future__ import annotations

import argparse

NAME = "recover"
HELP = ("Recover a shot file whose writer died (what the daemon does at start): clear its "
        "write flags so any HDF5 reader opens it, write its summary beside it (complete = "
        "false, with the reason) and a line in that directory's audit log.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("shot", metavar="SHOT.h5", help="shot file")
    parser.add_argument("--json", action="store_true", help="print the outcome as JSON")


def _us(t: int | None) -> str:
    return "-" if t is None else f"{t:,} us"


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from fieldrig.errors import FieldrigError
    from fieldrig.recording.superblock import check_intact

    path = Path(args.shot)
    check_intact(path)  # a truncated file is named before the slow imports

    from fieldrig.live.shot import ShotMachine
    from fieldrig.live.shot_store import ShotStore

    store = ShotStore(path.parent, ShotMachine(path.parent / "audit.jsonl"))
    summary = store.recover_shot(path, actor="fieldrig recover")
    if args.json:
        print(json.dumps(summary["recovery"], indent=2))
    else:
        recovery = summary["recovery"]
        outcome = recovery["file"]
        print(f"{path}: {recovery['reason']}")
        if outcome is not None:
            print(f"  write flags {'cleared' if outcome['flags_cleared'] else 'were clear'}; "
                  f"summary {path.with_suffix('.json')}")
            for name, camera in outcome["cameras"].items():
                print(f"  camera {name}: {camera['events']:,} events complete until "
                      f"{_us(camera['complete_until_us'])}, {camera['triggers']:,} trigger "
                      f"edges until {_us(camera['triggers_until_us'])}, index "
                      f"{'consistent' if camera['index_consistent'] else 'INCONSISTENT'} "
                      f"({camera['index_rows_past_events']} rows past the events)")
                for line in camera["damage"]:
                    print(f"    {line}")
    if summary["recovery"]["file"] is None:
        raise FieldrigError(f"{path}: {summary['recovery']['reason']}")
    return 0
