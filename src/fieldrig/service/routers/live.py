"""The live stream (viewer role): server-sent events at the daemon's live rate.

Each client's generator only reads the rig's latest snapshot, so a client that
stops reading stalls nobody else; when it catches up it is told how many updates
it missed (``skipped``).
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse

from fieldrig.live.rig import LiveRig
from fieldrig.service.deps import RigDep, Viewer
from fieldrig.service.errors import AUTH_RESPONSES

router = APIRouter(prefix="/api/v1", tags=["live"], responses=AUTH_RESPONSES)


def live_snapshot(rig: LiveRig) -> dict[str, Any]:
    """What one live update holds: state, per-camera rates and drops, the estimates."""
    with rig.machine.lock:
        shot = {"state": rig.machine.state.value, "shot_id": rig.machine.shot_id,
                "fire_time_us": rig.machine.fire_time_us, "last_fault": rig.machine.last_fault}
    bus = rig.bus.stats()
    cameras = {name: {"state": w.stats.state.value, "rate_ev_s": w.stats.rate_ev_s,
                      "t_master_us": w.stats.last_t_master_us,
                      "source_dropped": w.stats.source_dropped,
                      "dropped": {s.name: s.dropped_by_camera.get(name, 0) for s in bus}}
               for name, w in rig.workers.items()}
    drops = {s.name: s.dropped_events for s in bus}
    estimates = rig.extractor.latest() if rig.extractor is not None else None
    reading = rig.extractor.reading() if rig.extractor is not None else None
    return {"shot": shot, "cameras": cameras, "dropped": drops, "estimates": estimates,
            "extractor": reading}


class SharedSnapshot:
    """One serialised snapshot per tick, shared by every client (the loop stays light)."""

    def __init__(self) -> None:
        self.tick = -1
        self.body = "{}"

    def body_at(self, rig: LiveRig, tick: int) -> str:
        if tick != self.tick:
            self.tick, self.body = tick, json.dumps(live_snapshot(rig), default=str)
        return self.body


async def _events(request: Request, rig: LiveRig, hz: float) -> AsyncIterator[bytes]:
    shared: SharedSnapshot = request.app.state.live_snapshot
    period = 1.0 / hz
    sent = None
    while not await request.is_disconnected():
        tick = int(time.monotonic() / period)  # a common clock: clients share each tick's body
        skipped = 0 if sent is None else max(0, tick - sent - 1)
        sent = tick
        body = shared.body_at(rig, tick)
        yield f'event: live\ndata: {{"seq": {tick}, "skipped": {skipped}, {body[1:]}\n\n'.encode()
        await asyncio.sleep(max(0.0, (tick + 1) * period - time.monotonic()))


@router.get("/live", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "server-sent events, one `live` event per update"}})
async def live(request: Request, rig: RigDep, who: Viewer) -> StreamingResponse:
    """Rates, state and the live radius/velocity estimates as server-sent events."""
    hz = request.app.state.settings.live_hz
    return StreamingResponse(_events(request, rig, hz), media_type="text/event-stream",
                             headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})
