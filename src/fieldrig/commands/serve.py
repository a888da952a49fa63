"""fieldrig serve: the acquisition daemon (HTTP API, live view, shot recording)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

NAME = "serve"
HELP = "Run the acquisition daemon for a station: arm over HTTP, watch live, record shots."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--station", type=Path, required=True, help="station TOML file")
    parser.add_argument("--host", help="interface to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="TCP port (default 8470; 0 picks a free one)")
    parser.add_argument("--tokens", type=Path, help="tokens file (deploy/tokens.example.toml)")
    parser.add_argument("--shots-dir", type=Path, help="where shot files go (default ./shots)")
    parser.add_argument("--speed", type=float,
                        help="pace of simulated and replayed cameras (1 = real time)")


def compose_rig(station: Any, settings: Any, watchdog: Callable[[], None] | None = None) -> Any:
    """Compose the rig: camera adapters, pulse controller, recorder, extractor, offline pass;
    ``watchdog`` is pinged by its supervision while no part is stalled."""
    from fieldrig.drivers import camera_adapters
    from fieldrig.drivers.sim import sim_controller, sim_session
    from fieldrig.live.adapters import AdapterEnvironment, build_adapters
    from fieldrig.live.extractor import LiveExtractor
    from fieldrig.live.offline import ProcessAnalyzer
    from fieldrig.live.rig import LiveRig, RigSettings

    environment = AdapterEnvironment(station, speed=settings.speed)
    adapters = build_adapters(station, environment, camera_adapters())
    if station.controller.url.startswith("sim://"):
        controller = sim_controller(sim_session(environment), station)
    else:
        from fieldrig.drivers.pulsebox import PulseBox
        from fieldrig.drivers.pulsebox_control import PulseBoxControl

        box = PulseBox.from_station(station.controller).open()
        box.configure(station.controller, station.led.flicker_hz if station.led else None)
        box.start()
        controller = PulseBoxControl(box, station.controller.pulse_period_us)
    rig_settings = RigSettings(shots_dir=settings.shots_dir, flush_interval_s=settings.flush_interval_s,
                               live_max_age_s=settings.live_max_age_s,
                               live_max_keep_every=settings.live_max_keep_every)
    rig = LiveRig(station, adapters, controller, settings=rig_settings,
                  analyzer=ProcessAnalyzer(), extractor_factory=LiveExtractor,
                  environment=environment, watchdog=watchdog)
    if controller.fire_time is None:  # hardware: the fire is named by the master's own edges
        controller.fire_time = lambda note: rig.master_pulses.fire_time(
            int(note.fields["pulse"]), int(note.fields["offset_us"]))
    return rig


def run(args: argparse.Namespace) -> int:
    import faulthandler

    from pydantic import ValidationError

    from fieldrig.errors import FieldrigError
    from fieldrig.sdnotify import Notifier, WatchdogPinger
    from fieldrig.service.app import create_app
    from fieldrig.service.auth import TokenStore
    from fieldrig.service.server import serve
    from fieldrig.service.settings import ServiceSettings
    from fieldrig.station import describe_validation, load_station

    overrides = {"station": args.station, "host": args.host, "port": args.port,
                 "tokens_file": args.tokens, "shots_dir": args.shots_dir, "speed": args.speed}
    try:
        settings = ServiceSettings(**{k: v for k, v in overrides.items() if v is not None})
    except ValidationError as error:  # an option or a FIELDRIG_* variable
        raise FieldrigError(f"settings: {describe_validation(error)}") from None
    # Refuse a bad station or tokens file with one line, before the server starts.
    station = load_station(settings.station)
    if settings.tokens_file is not None:
        TokenStore.load(settings.tokens_file)
    faulthandler.enable()  # a crash in native code (HDF5, a driver) leaves its stack in the log
    notifier = Notifier.from_environment()  # systemd's (Type=notify); inert in a shell
    pinger = WatchdogPinger(notifier)
    app = create_app(lambda s: compose_rig(station, s, watchdog=pinger.ping), settings)
    serve(app, settings.host, settings.port, notifier)
    return 0
