"""Control (operator role): arm, disarm, sync check, and fire for simulated controllers."""

from __future__ import annotations

import asyncio
import logging

from fastapi import APIRouter, HTTPException, status

from fieldrig.live.controller import ControllerError, ControllerStatus
from fieldrig.live.rig import ArmRefused, SyncReport
from fieldrig.live.shot import TransitionRefused
from fieldrig.service.deps import Operator, RigDep
from fieldrig.service.models import ArmReply, ArmRequest, DisarmReply, FireReply, Refusal

log = logging.getLogger(__name__)
router = APIRouter(prefix="/api/v1", tags=["control"])

_CONFLICT = {409: {"model": Refusal, "description": "refused, with every reason"}}


def _conflict(reasons: list[str]) -> HTTPException:
    return HTTPException(status.HTTP_409_CONFLICT,
                         detail={"detail": "; ".join(reasons), "reasons": reasons})


@router.post("/arm", response_model=ArmReply, responses=_CONFLICT)
async def arm(request: ArmRequest, rig: RigDep, who: Operator) -> ArmReply:
    """Arm a shot. Refused (409) when a camera is missing, sync fails or the disk lacks room."""
    try:
        shot_id = await asyncio.to_thread(rig.arm, request, who.name)
    except ArmRefused as refused:
        raise _conflict(refused.reasons) from None
    except TransitionRefused as refused:
        raise _conflict([str(refused)]) from None
    return ArmReply(shot_id=shot_id, state=rig.machine.state.value, window=request)


@router.post("/disarm", response_model=DisarmReply)
async def disarm(rig: RigDep, who: Operator) -> DisarmReply:
    """Back to idle from any state; what was recorded is kept."""
    done = await asyncio.to_thread(rig.disarm, who.name)
    return DisarmReply(state=rig.machine.state.value, disarmed=done)


@router.post("/sync-check", response_model=SyncReport)
async def sync_check(rig: RigDep, who: Operator) -> SyncReport:
    """Check that every camera's clock follows the master within tolerance."""
    return await asyncio.to_thread(rig.sync_check)


@router.post("/controller/recover", response_model=ControllerStatus, responses=_CONFLICT)
async def recover_controller(rig: RigDep, who: Operator) -> ControllerStatus:
    """Acknowledge the pulse controller's latched fault (after a line drop or a box fault)."""
    try:
        await asyncio.to_thread(rig.controller.recover)
    except ControllerError as error:
        raise _conflict([str(error)]) from None
    log.info("controller fault acknowledged by %s", who.name)
    return rig.controller.status()


@router.post("/fire", response_model=FireReply, responses=_CONFLICT)
async def fire(rig: RigDep, who: Operator) -> FireReply:
    """Fire a simulated shot (the real controller fires from its own switch)."""
    if not rig.controller.status().can_fire:
        raise _conflict(["this pulse controller fires from its own switch, not over HTTP"])
    try:
        await asyncio.to_thread(rig.fire, who.name)
    except (TransitionRefused, ControllerError) as refused:
        raise _conflict([str(refused)]) from None
    return FireReply(requested=True)
