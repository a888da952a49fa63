"""The daemon's HTTP server: uvicorn, telling systemd when it is up and when it stops."""

from __future__ import annotations

import socket

import uvicorn
from fastapi import FastAPI

from fieldrig.sdnotify import Notifier

GRACEFUL_SHUTDOWN_S = 5.0
"""On SIGTERM, open requests (live streams) get this long before they are cut, so that the
rig's own shutdown (closing the shot file) starts well within the unit's TimeoutStopSec."""


class NotifyingServer(uvicorn.Server):
    """``READY=1`` once the rig is up and the port listens; ``STOPPING=1`` as it shuts down."""

    def __init__(self, config: uvicorn.Config, notifier: Notifier) -> None:
        super().__init__(config)
        self.notifier = notifier

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        if self.started:
            app = self.config.app
            rig = getattr(getattr(app, "state", None), "rig", None)
            cameras = ", ".join(sorted(rig.workers)) if rig is not None else "?"
            self.notifier.ready(status=f"listening on {self.config.host}:{self.config.port}; "
                                       f"cameras {cameras}")

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        self.notifier.stopping(status="stopping: closing the open shot, if any")
        await super().shutdown(sockets)


def serve(app: FastAPI, host: str, port: int, notifier: Notifier) -> None:
    """Run the app until SIGTERM or SIGINT (both shut down gracefully)."""
    config = uvicorn.Config(app, host=host, port=port, log_level="info",
                            timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S)
    NotifyingServer(config, notifier).run()
