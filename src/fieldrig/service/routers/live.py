"""The live stream (viewer role): server-sent events at the daemon's live rate.

Three kinds of event, each serialised once and shared by every client:

- ``live`` every tick: the rig (shot state, cameras, drops by cause, controller, the
  last sync check) and the light part of the live estimate;
- ``tracks`` when the shot's tracks changed since this client last got them: every
  camera's and sector's r(t) so far, tagged with the shot id, so a client that joins
  late still gets the whole shot;
- ``result`` when the newest closed shot's result changed: its live result at once,
  the offline analysis (Table II/III rows per camera) when done.

Each client's generator only reads shared snapshots, so a client that stops reading
stalls nobody else; when it catches up it is told how many ticks it missed (``skipped``).
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse
from pydantic import BaseModel

from fieldrig import physics
from fieldrig.service.deps import RigViewDep, Viewer
from fieldrig.service.errors import AUTH_RESPONSES
from fieldrig.service.models import CameraDrops, CameraLive, LiveShot, LiveUpdate
from fieldrig.service.view import RigView

router = APIRouter(prefix="/api/v1", tags=["live"], responses=AUTH_RESPONSES)


def drops_by_cause(rig: RigView) -> dict[str, CameraDrops]:
    """Per camera, events lost or not read within shot windows, by cause (CameraDrops)."""
    recorder = next((s for s in rig.bus.stats() if s.name == "recorder"), None)
    live = rig.extractor.stats() if rig.extractor is not None else {}
    return {name: CameraDrops(
                camera=w.stats.source_dropped,
                bus=recorder.dropped_by_camera.get(name, 0) if recorder else 0,
                extractor_skipped=live.get("skipped_by_camera", {}).get(name, 0),
                extractor_thinned=live.get("thinned_by_camera", {}).get(name, 0))
            for name, w in rig.workers.items()}


def live_snapshot(rig: RigView) -> LiveUpdate:
    """What one live update holds: the rig's state per camera and the live estimate."""
    with rig.machine.lock:
        shot = LiveShot(state=rig.machine.state.value, shot_id=rig.machine.shot_id,
                        fire_time_us=rig.machine.fire_time_us,
                        last_fault=rig.machine.last_fault, window=rig.machine.window)
    drops = drops_by_cause(rig)
    cameras = {name: CameraLive(state=w.stats.state.value, error=w.stats.error,
                                rate_ev_s=w.stats.rate_ev_s, t_master_us=w.stats.last_t_master_us,
                                temperature_c=w.stats.temperature_c, clock_locked=w.clock.locked,
                                clock_residual_us=w.clock.model.residual_rms_us,
                                clock_method=w.clock.model.method, drops=drops[name])
               for name, w in rig.workers.items()}
    extractor = rig.extractor
    tracks = extractor.tracks() if extractor is not None else None
    result = rig.latest_result
    return LiveUpdate(
        station=rig.station.name, shot=shot, cameras=cameras,
        controller=rig.controller.status(), sync=rig.last_sync,
        estimates=extractor.latest() if extractor is not None else None,
        extractor=extractor.reading() if extractor is not None else None,
        tracks_revision=None if tracks is None else f"{tracks.shot_id}/{tracks.revision}",
        result_key=None if result is None else f"{result['shot_id']}/{result.get('offline_pending')}",
        faults=rig.faults())


class SharedSnapshot:
    """One serialised body per tick (and per tracks revision, per result), shared by every
    client: the loop stays light however many clients watch."""

    def __init__(self) -> None:
        self.tick = -1
        self.body = "{}"
        self.snapshot: LiveUpdate | None = None
        self._tracks: tuple[str | None, str] = (None, "null")
        self._result: tuple[str | None, str] = (None, "null")

    def body_at(self, rig: RigView, tick: int) -> str:
        if tick != self.tick:
            self.snapshot = live_snapshot(rig)
            self.tick, self.body = tick, self.snapshot.model_dump_json()
        return self.body

    def tracks_body(self, rig: RigView, key: str | None) -> str:
        if key != self._tracks[0]:
            tracks = rig.extractor.tracks() if rig.extractor is not None else None
            self._tracks = (key, tracks.model_dump_json() if tracks is not None else "null")
        return self._tracks[1]

    def result_body(self, rig: RigView, key: str | None) -> str:
        if key != self._result[0]:
            self._result = (key, json.dumps(rig.latest_result, default=str))
        return self._result[1]


async def _events(request: Request, rig: RigView, hz: float) -> AsyncIterator[bytes]:
    shared: SharedSnapshot = request.app.state.live_snapshot
    period = 1.0 / hz
    sent = None
    sent_tracks: str | None = None
    sent_result: str | None = None
    while not await request.is_disconnected():
        tick = int(time.monotonic() / period)  # a common clock: clients share each tick's body
        skipped = 0 if sent is None else max(0, tick - sent - 1)
        sent = tick
        body = shared.body_at(rig, tick)
        tracks_key = shared.snapshot.tracks_revision if shared.snapshot else None
        if tracks_key is not None and tracks_key != sent_tracks:
            sent_tracks = tracks_key
            yield f"event: tracks\ndata: {shared.tracks_body(rig, tracks_key)}\n\n".encode()
        result_key = shared.snapshot.result_key if shared.snapshot else None
        if result_key is not None and result_key != sent_result:
            sent_result = result_key
            yield f"event: result\ndata: {shared.result_body(rig, result_key)}\n\n".encode()
        yield f'event: live\ndata: {{"seq": {tick}, "skipped": {skipped}, {body[1:]}\n\n'.encode()
        await asyncio.sleep(max(0.0, (tick + 1) * period - time.monotonic()))


class WhoAmI(BaseModel):
    name: str
    role: str


@router.get("/whoami", response_model=WhoAmI)
def whoami(who: Viewer) -> WhoAmI:
    """The token's name and role (the page shows operator controls only to operators)."""
    return WhoAmI(name=who.name, role=who.role)


class NominalCurve(BaseModel):
    """Eq. 19-20 for the station's nominal charge: what the page draws beside the fronts."""

    charge_kg: float | None
    t_ms: list[float]
    """Time after detonation."""
    r_m: list[float]
    v_mps: list[float]
    """Velocity at ``r_m``."""


@router.get("/live/nominal", response_model=NominalCurve)
def nominal_curve(rig: RigViewDep, who: Viewer) -> NominalCurve:
    """The empirical radius and velocity curves of the nominal charge, 1 to 16 m."""
    charge = rig.station.blast.charge_kg
    if charge is None:
        return NominalCurve(charge_kg=None, t_ms=[], r_m=[], v_mps=[])
    radius = np.linspace(1.0, min(16.0, physics.max_tabulated_radius(charge)), 120)
    return NominalCurve(charge_kg=charge,
                        t_ms=(1e3 * physics.arrival_time(radius, charge)).round(4).tolist(),
                        r_m=radius.round(4).tolist(),
                        v_mps=physics.empirical_velocity(radius, charge).round(2).tolist())


@router.get("/live", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "server-sent events: `live` each update, `tracks` "
                                            "and `result` when they change"}})
async def live(request: Request, rig: RigViewDep, who: Viewer) -> StreamingResponse:
    """The rig's state, the live estimate, the shot's whole tracks and its result, as
    server-sent events."""
    hz = request.app.state.settings.live_hz
    return StreamingResponse(_events(request, rig, hz), media_type="text/event-stream",
                             headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})
