"""Shots (viewer role): status, the list of shots, a summary, the file."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, status
from fastapi import Path as PathParameter
from fastapi.responses import FileResponse

from fieldrig.service.deps import RigDep, Viewer
from fieldrig.service.errors import AUTH_RESPONSES, NOT_FOUND_RESPONSES
from fieldrig.service.models import ShotList, ShotSummary, Status

router = APIRouter(prefix="/api/v1", tags=["shots"], responses=AUTH_RESPONSES)

# Shot ids are file stems (fieldrig.live.shot.shot_id_for): no '/', no NUL, no '..'.
ShotId = Annotated[str, PathParameter(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$",
                                      description="a shot id as /api/v1/shots lists it")]


@router.get("/status", response_model=Status)
def get_status(rig: RigDep, who: Viewer) -> Status:
    """State of the shot, every camera, the controller, the bus and its drops."""
    return Status.model_validate(rig.status())


@router.get("/shots", response_model=ShotList)
def list_shots(rig: RigDep, who: Viewer) -> ShotList:
    return ShotList(shots=[ShotSummary.model_validate(s) for s in rig.shots()])


@router.get("/shots/{shot_id}", response_model=ShotSummary, responses=NOT_FOUND_RESPONSES)
def shot_summary(shot_id: ShotId, rig: RigDep, who: Viewer) -> ShotSummary:
    summary = rig.shot_summary(shot_id)
    if summary is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no shot {shot_id!r}")
    return ShotSummary.model_validate(summary)


@router.get("/shots/{shot_id}/file", response_class=FileResponse,
            responses={200: {"content": {"application/x-hdf5": {}}, "description": "the shot file"},
                       **NOT_FOUND_RESPONSES})
def shot_file(shot_id: ShotId, rig: RigDep, who: Viewer) -> FileResponse:
    """The HDF5 shot file (SWMR: readable while it is still being written)."""
    path = rig.shot_file(shot_id)
    if path is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no file for shot {shot_id!r}")
    return FileResponse(path, media_type="application/x-hdf5", filename=path.name)
