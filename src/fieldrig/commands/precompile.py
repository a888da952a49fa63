"""fieldrig precompile: compile every numba kernel into the cache before a range day needs it.

numba compiles a kernel the first time it is called with new argument types and, with
``cache=True``, keeps the machine code in its cache (``NUMBA_CACHE_DIR``). On a fresh
install the first ``fieldrig analyze`` spent about a minute compiling. ``fieldrig precompile``
(run by ``fieldrig install``) calls each kernel through the code that uses it, so the
argument types are the ones a shot brings: the commands of a range day on a small
simulated shot (simulate, sync-check, analyze, export and the ``--raw`` form, convert),
the daemon's rig as ``fieldrig serve`` builds it (its parts warm up as they are made), a
camera's clock conversion, and the EVT2 decoder. A kernel added to fieldrig needs a
step here if none of these paths calls it (a test checks that after a precompile a fresh
``fieldrig analyze`` compiles nothing; the command line and the daemon's log name any
kernel compiled later).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

LIGHT_SCENE = ["front_events_per_pixel=1.0", "hot_pixels=5", "background_hz=0.2",
               "cloud_hz=100.0"]
"""The default scene with fewer events: the same kernels and types, a few seconds to simulate."""


def _command(argv: list[str]) -> None:
    """Run one ``fieldrig`` subcommand in this process, its output (tables, progress bars)
    kept out of the way."""
    from fieldrig.cli import build_parser

    args = build_parser().parse_args(argv)
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        args.run(args)


def _range_day(folder: Path) -> None:
    shot = folder / "shot.h5"
    scene = [item for setting in LIGHT_SCENE for item in ("--set", setting)]
    _command(["simulate", "--out", str(shot), "--duration-ms", "30", *scene])
    _command(["sync-check", str(shot)])
    _command(["analyze", str(shot), "--json", str(folder / "shot.json")])
    _command(["info", str(shot)])
    raws = []
    for camera in ("left", "middle", "right"):
        raw = folder / f"{camera}.raw"
        _command(["export", str(shot), str(raw), "--camera", camera, "--no-progress"])
        raws += ["--raw", f"{camera}={raw}"]
    _command(["convert", str(folder / "middle.raw"), str(folder / "converted.h5"), "--no-progress"])
    from fieldrig.sim import default_station_path

    _command(["analyze", "--station", str(default_station_path()), *raws,
              "--json", str(folder / "raw.json"), "--no-motion-field"])


def _evt2(folder: Path) -> None:
    """The EVT2 decoder (no command writes EVT2): a time word and one event of each polarity."""
    import numpy as np

    from fieldrig.formats.decode import Evt2Decoder

    words = np.array([0x8 << 28, (0x1 << 28) | (5 << 22) | (10 << 11) | 20,
                      (0x0 << 28) | (6 << 22) | (11 << 11) | 21], "<u4")
    decoder = Evt2Decoder(1280, 720)
    decoder.decode(words.view(np.uint8))
    decoder.finish()


def _daemon(folder: Path) -> None:
    """The rig as ``fieldrig serve`` builds, starts and stops it on the simulated station (its
    parts warm up as they start), a slave camera's clock conversion, and the simulated
    cameras of a dry run."""
    import numpy as np

    from fieldrig.clock import ClockModel
    from fieldrig.commands.serve import compose_rig
    from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE, Packet, PacketStatus
    from fieldrig.live.acquisition import CameraWorker
    from fieldrig.service.settings import ServiceSettings
    from fieldrig.sim import default_station_path
    from fieldrig.station import load_station

    station = load_station(default_station_path())
    rig = compose_rig(station, ServiceSettings(station=default_station_path(),
                                               shots_dir=folder / "shots"))
    rig.start()  # started and stopped as the daemon is: every part warms up as it does
    try:
        slave = next(w for w in rig.workers.values() if w.adapter.camera.role != "master")
        worker = CameraWorker(slave.adapter, rig.bus, _FixedClock(ClockModel(
            method="pulse", offset_us=-3.5, drift_ppm=1.5)))
        events, triggers = np.zeros(2, EVENT_DTYPE), np.zeros(2, TRIGGER_DTYPE)
        worker.to_master(Packet(slave.name, events, triggers, 0, 10, PacketStatus()))
        # A dry run's simulated cameras: the blast pre-rendered (as they opened), in slices.
        from fieldrig.drivers.sim import sim_session

        session = sim_session(rig.environment)
        fire = session.detonate()
        for camera in session.cameras:
            session.prepare(camera)
            session.window(camera, fire - 1000, fire + 1000)
    finally:
        rig.stop()


class _FixedClock:
    """A locked clock with a given model (as a pulse-synced slave's once fitted)."""

    def __init__(self, model: Any) -> None:
        self.model = model
        self.locked = True

    def update(self, triggers: Any) -> None:
        pass


NAME = "precompile"
HELP = ("Compile every numba kernel into the numba cache (NUMBA_CACHE_DIR; fieldrig install "
        "runs it for the field PC's cache), so no command or shot waits for a compile.")

STEPS: list[tuple[str, Callable[[Path], None]]] = [
    ("commands of a range day on a small simulated shot", _range_day),
    ("EVT2 decoding", _evt2),
    ("the daemon's rig", _daemon),
]


@contextlib.contextmanager
def _quiet_logs() -> Iterator[None]:
    import logging

    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)
    try:
        yield
    finally:
        root.setLevel(level)


def precompile(report: Callable[[str], None]) -> int:
    """Run every step, reporting progress; the number of kernels numba had to compile (the
    others were in the cache already)."""
    from numba.core import event

    from fieldrig.compiling import CompileReporter

    counter = CompileReporter(lambda line: None)
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fieldrig-precompile-") as folder, _quiet_logs(), \
            event.install_listener("numba:compile", counter.listener()):
        for i, (name, step) in enumerate(STEPS, 1):
            t0 = time.perf_counter()
            report(f"[{i}/{len(STEPS)}] {name} ...")
            step(Path(folder))
            report(f"[{i}/{len(STEPS)}] {name}: {time.perf_counter() - t0:.1f} s")
    report(f"{counter.compiled} kernels compiled, the others loaded from the cache, in "
           f"{time.perf_counter() - started:.1f} s")
    return counter.compiled


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cache", type=Path, metavar="DIR",
                        help="numba cache folder to fill (default: NUMBA_CACHE_DIR, else the "
                             "field PC's /var/cache/fieldrig/numba where writable, else numba's own)")


def run(args: argparse.Namespace) -> int:
    import os
    import sys

    from fieldrig.errors import FieldrigError

    if args.cache is not None:
        if not args.cache.is_dir() or not os.access(args.cache, os.W_OK | os.X_OK):
            raise FieldrigError(f"--cache {args.cache}: not a folder this user can write")
        import numba

        # Kernel modules are imported by the steps below, after this: they cache here.
        os.environ["NUMBA_CACHE_DIR"] = numba.config.CACHE_DIR = str(args.cache.resolve())

    def report(line: str) -> None:
        print(f"fieldrig precompile: {line}", file=sys.stderr, flush=True)

    report(f"numba cache: {os.environ.get('NUMBA_CACHE_DIR') or 'numba default (beside the sources)'}")
    precompile(report)
    return 0
