"""Shots (viewer role): status, the list of shots, a summary, the file."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status
from fastapi.responses import FileResponse

from fieldrig.service.deps import RigDep, Viewer
from fieldrig.service.models import ShotList, ShotSummary, Status

router = APIRouter(prefix="/api/v1", tags=["shots"])


@router.get("/status", response_model=Status)
def get_status(rig: RigDep, who: Viewer) -> Status:
    """State of the shot, every camera, the controller, the bus and its drops."""
    return Status.model_validate(rig.status())


@router.get("/shots", response_model=ShotList)
def list_shots(rig: RigDep, who: Viewer) -> ShotList:
    return ShotList(shots=[ShotSummary.model_validate(s) for s in rig.shots()])


@router.get("/shots/{shot_id}", response_model=ShotSummary)
def shot_summary(shot_id: str, rig: RigDep, who: Viewer) -> ShotSummary:
    summary = rig.shot_summary(shot_id)
    if summary is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no shot {shot_id!r}")
    return ShotSummary.model_validate(summary)


@router.get("/shots/{shot_id}/file", response_class=FileResponse)
def shot_file(shot_id: str, rig: RigDep, who: Viewer) -> FileResponse:
    """The HDF5 shot file (SWMR: readable while it is still being written)."""
    path = rig.shot_file(shot_id)
    if path is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no file for shot {shot_id!r}")
    return FileResponse(path, media_type="application/x-hdf5", filename=path.name)
