"""Recovery of a shot file whose writer died: readable by any HDF5 reader, and what it holds.

A writer killed mid-shot leaves an SWMR file holding everything flushed before the
kill, with the superblock's "open for writing" flags still set, which plain h5py
refuses. :func:`recover` clears those flags in place (as ``h5clear -s`` does) and
reports, per camera, what is complete: the events and trigger edges the file holds,
the master time up to which they are complete, and whether the time index agrees
with the events. The file's bytes are otherwise left as they are: no copy (a full
disk is one way writers die), nothing rewritten that a later forensic read could want.
"""

from __future__ import annotations

import datetime
import errno
import fcntl
from pathlib import Path

import numpy as np
from pydantic import BaseModel

from fieldrig.recording.layout import RecordingError
from fieldrig.recording.reader import ShotReader
from fieldrig.recording.superblock import check_intact, clear_write_flags

TAIL_CHUNKS = 2
"""Chunks read at the end of each camera's events (with the first): the ones a dying
writer may have been rewriting (the partial last chunk is stored again once full).
``fieldrig info --verify`` reads all of them."""


class CameraRecovery(BaseModel):
    """What the file holds of one camera."""

    events: int
    triggers: int
    t_first_us: int | None
    t_last_us: int | None
    complete_until_us: int | None
    """Every event of this camera with ``t < complete_until_us`` is in the file (the file
    holds a prefix of the camera's stream: everything up to its last flush)."""
    triggers_until_us: int | None
    """Time of the last trigger edge in the file."""
    index_rows: int
    index_rows_past_events: int
    """Index rows written for events the file does not hold (readers clip them)."""
    index_consistent: bool
    """The index rows over the events read agree with their times."""
    received: int
    written: int
    dropped: int
    """The writer's counters as of its last flush (docs/recording.md)."""
    damage: list[str] = []


class FileRecovery(BaseModel):
    """The outcome of :func:`recover` for one file."""

    path: str
    shot_id: str
    label: str
    fire_time_us: int | None
    complete: bool
    """The writer closed the file (nothing to recover but, at most, the flags)."""
    flags_cleared: bool
    """The superblock said "open for writing" and now does not."""
    flushed_utc: str | None
    """Wall time of the writer's last flush."""
    cameras: dict[str, CameraRecovery]
    reason: str
    """One line: why the file is incomplete (or that it is complete)."""


def _lock_out_writers(path: Path) -> None:
    """Refuse a file a live ShotWriter holds (it keeps a shared lock while it writes)."""
    try:
        with path.open("rb") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as error:
                if error.errno in (errno.EAGAIN, errno.EACCES):
                    raise RecordingError(f"{path}: a running process is writing this shot; "
                                         "recover it once that process has stopped") from None
                raise
            fcntl.flock(f, fcntl.LOCK_UN)
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None


def _camera(reader: ShotReader, camera: str) -> CameraRecovery:
    counters = reader.counters(camera)
    triggers = reader.triggers(camera)
    index = reader.index(camera)
    n, chunks = reader.event_count(camera), reader.chunk_count(camera)
    # The first chunk and the tail, which a dying writer may have been rewriting.
    read = sorted({0, *range(max(0, chunks - TAIL_CHUNKS), chunks)}) if chunks else []
    check = reader.check_chunks(camera, read, index)
    return CameraRecovery(
        events=n, triggers=len(triggers), t_first_us=check.first_t, t_last_us=check.last_t,
        complete_until_us=check.last_t,
        triggers_until_us=int(triggers["t"][-1]) if len(triggers) else None,
        index_rows=len(index), index_rows_past_events=int(np.count_nonzero(index["offset"] > n)),
        index_consistent=not check.disorder and bool(np.all(np.diff(index["offset"]) >= 0)),
        received=counters["received"], written=counters["written"],
        dropped=counters["dropped"], damage=check.damage + check.disorder)


def recover(path: str | Path) -> FileRecovery:
    """Make ``path`` readable by plain h5py and report what it holds (see module doc).

    Raises RecordingError naming the file when it cannot be recovered: truncated below
    what its superblock records, a writer still running, damaged metadata.
    """
    path = Path(path)
    _lock_out_writers(path)
    superblock = check_intact(path)
    cleared = clear_write_flags(path) if superblock.open_for_write else False
    with ShotReader(path) as reader:
        complete = reader.complete
        flushed = reader.flushed_unix
        cameras = {camera: _camera(reader, camera) for camera in reader.cameras}
        shot_id, label, fire = reader.shot_id, reader.label, reader.fire_time_us
    flushed_utc = (datetime.datetime.fromtimestamp(flushed, datetime.UTC)
                   .isoformat(timespec="milliseconds") if flushed > 0 else None)
    damaged = [line for camera in cameras.values() for line in camera.damage]
    if complete and not damaged:
        reason = "the writer closed the file: complete"
    elif complete:
        reason = f"closed by its writer, but damaged: {damaged[0]}"
    else:
        reason = ("the writer stopped without closing the file (killed, crashed or a failed "
                  f"write); it holds what was flushed up to {flushed_utc or 'its creation'}")
        if damaged:
            reason += f"; {damaged[0]}"
    return FileRecovery(path=str(path), shot_id=shot_id, label=label, fire_time_us=fire,
                        complete=complete and not damaged, flags_cleared=cleared,
                        flushed_utc=flushed_utc, cameras=cameras, reason=reason)
