"""The daemon's FastAPI application: assembles the routers; the rig is built in the lifespan."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

from fastapi import FastAPI

from fieldrig import __version__
from fieldrig.live.process import live_process, settle
from fieldrig.live.rig import LiveRig
from fieldrig.live.stall import Progress
from fieldrig.service.auth import TokenStore
from fieldrig.service.errors import install_error_handlers
from fieldrig.service.routers import control, health, live, shots
from fieldrig.service.settings import ServiceSettings, get_settings

log = logging.getLogger(__name__)

RigBuilder = Callable[[ServiceSettings], LiveRig]
"""Builds the rig from the settings (the ``serve`` command composes drivers and sim)."""


class _Heartbeat:
    """Counts on the event loop once a second: the loop's sign of life for the stall check."""

    def __init__(self) -> None:
        self.beats = 0

    async def run(self) -> None:
        while True:
            self.beats += 1
            await asyncio.sleep(1.0)

    def progress(self) -> Progress:
        return Progress(True, self.beats, "run its once-a-second beat (the event loop is blocked)")


def create_app(build_rig: RigBuilder, settings: ServiceSettings | None = None) -> FastAPI:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        resolved = settings or get_settings()
        app.state.settings = resolved
        app.state.live_snapshot = live.SharedSnapshot()
        app.state.tokens = TokenStore.load(resolved.tokens_file) if resolved.tokens_file else None
        if app.state.tokens is None:
            log.warning("no tokens file: every /api/v1 request will be refused (401)")
        with live_process(resolved.gil_switch_interval_s):
            rig = await asyncio.to_thread(build_rig, resolved)
            await asyncio.to_thread(rig.start)
            settle()
            app.state.rig = rig
            log.info("rig %s up: cameras %s", rig.station.name, sorted(rig.workers))
            beats = _Heartbeat()
            rig.watched["HTTP loop"] = beats.progress  # a blocked loop stops the watchdog too
            beating = asyncio.create_task(beats.run())
            try:
                yield
            finally:
                beating.cancel()
                await asyncio.to_thread(rig.stop)

    app = FastAPI(title="fieldrig", version=__version__, lifespan=lifespan,
                  description="Acquisition daemon of the event-camera blast rig.")
    for module in (control, shots, live, health):
        app.include_router(module.router)
    install_error_handlers(app)
    return app
