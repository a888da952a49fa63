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

router = APIRouter(prefix="/api/v1", tags=["live"])


def live_snapshot(rig: LiveRig) -> dict[str, Any]:
    """What one live update holds: state, per-camera rates and drops, the estimates."""
    with rig.machine.lock:
        shot = {"state": rig.machine.state.value, "shot_id": rig.machine.shot_id,
                "fire_time_us": rig.machine.fire_time_us, "last_fault": rig.machine.last_fault}
    cameras = {name: {"state": w.stats.state.value, "rate_ev_s": w.stats.rate_ev_s,
                      "t_master_us": w.stats.last_t_master_us}
               for name, w in rig.workers.items()}
    drops = {s.name: s.dropped_events for s in rig.bus.stats()}
    estimates = rig.extractor.latest() if rig.extractor is not None else None
    return {"shot": shot, "cameras": cameras, "dropped": drops, "estimates": estimates}


async def _events(request: Request, rig: LiveRig, hz: float) -> AsyncIterator[bytes]:
    period = 1.0 / hz
    start = time.monotonic()
    sent = 0
    while not await request.is_disconnected():
        tick = int((time.monotonic() - start) / period)
        skipped = max(0, tick - sent)
        sent = tick + 1
        payload = live_snapshot(rig)
        payload["seq"], payload["skipped"] = tick, skipped
        yield f"event: live\ndata: {json.dumps(payload, default=str)}\n\n".encode()
        await asyncio.sleep(max(0.0, start + sent * period - time.monotonic()))


@router.get("/live", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "server-sent events, one `live` event per update"}})
async def live(request: Request, rig: RigDep, who: Viewer) -> StreamingResponse:
    """Rates, state and the live radius/velocity estimates as server-sent events."""
    hz = request.app.state.settings.live_hz
    return StreamingResponse(_events(request, rig, hz), media_type="text/event-stream",
                             headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})
