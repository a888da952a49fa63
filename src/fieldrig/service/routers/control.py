"""Control (operator role): arm, disarm, sync check, and fire for simulated controllers."""

from __future__ import annotations

import asyncio
import logging
from typing import Annotated

from fastapi import APIRouter, Body

from fieldrig.live.controller import ControllerError, ControllerStatus
from fieldrig.live.rig import ArmRefused, SyncReport
from fieldrig.live.shot import TransitionRefused
from fieldrig.service.deps import Operator, RigDep
from fieldrig.service.errors import (
    AUTH_RESPONSES,
    BAD_BODY_RESPONSES,
    CONFLICT_RESPONSES,
    Refused,
)
from fieldrig.service.models import ArmReply, ArmRequest, DisarmReply, FireReply

log = logging.getLogger(__name__)
router = APIRouter(prefix="/api/v1", tags=["control"], responses=AUTH_RESPONSES)


@router.post("/arm", response_model=ArmReply, responses={**CONFLICT_RESPONSES, **BAD_BODY_RESPONSES})
async def arm(rig: RigDep, who: Operator,
              request: Annotated[ArmRequest | None, Body()] = None) -> ArmReply:
    """Arm a shot; without a body, with the documented defaults. Refused (409) when a
    camera is missing, sync fails or the disk lacks room."""
    request = request or ArmRequest()
    try:
        shot_id = await asyncio.to_thread(rig.arm, request, who.name)
    except ArmRefused as refused:
        raise Refused(refused.reasons) from None
    except TransitionRefused as refused:
        raise Refused([str(refused)]) from None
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


@router.post("/controller/recover", response_model=ControllerStatus, responses=CONFLICT_RESPONSES)
async def recover_controller(rig: RigDep, who: Operator) -> ControllerStatus:
    """Acknowledge the pulse controller's latched fault (after a line drop or a box fault)."""
    try:
        await asyncio.to_thread(rig.controller.recover)
    except ControllerError as error:
        raise Refused([str(error)]) from None
    log.info("controller fault acknowledged by %s", who.name)
    return rig.controller.status()


@router.post("/fire", response_model=FireReply, responses=CONFLICT_RESPONSES)
async def fire(rig: RigDep, who: Operator) -> FireReply:
    """Fire a simulated shot (the real controller fires from its own switch)."""
    if not rig.controller.status().can_fire:
        raise Refused(["this pulse controller fires from its own switch, not over HTTP"])
    try:
        await asyncio.to_thread(rig.fire, who.name)
    except (TransitionRefused, ControllerError) as refused:
        raise Refused([str(refused)]) from None
    return FireReply(requested=True)
