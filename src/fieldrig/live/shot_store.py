"""The shots directory: summaries written whole, listed, and incomplete shots recovered.

Each shot is ``<shot_id>.h5`` and its summary ``<shot_id>.json``. A summary is written
to ``.json.partial``, synced and renamed, so a reader sees a whole summary or none; a
write that fails removes the partial, and a full disk first frees a small reserve file
kept for it, so that the summary of the shot the disk filled up on is still written.
A summary that cannot be written at all stays in memory: listed, and named as a fault.

At daemon start (and by ``fieldrig recover``) every shot file that a writer left open,
or that has no summary, is recovered (fieldrig.recording.recovery) and gets a summary
with ``complete = false`` and the reason, and a line in the audit log.
"""

from __future__ import annotations

import errno
import json
import logging
import os
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from fieldrig.live.shot import ShotMachine, ShotState, Transition
from fieldrig.recording.layout import RecordingError, io_reason
from fieldrig.recording.recovery import FileRecovery, recover
from fieldrig.recording.superblock import read_superblock

log = logging.getLogger(__name__)

RESERVE_NAME = ".summary-reserve"
RESERVE_BYTES = 4 * 1024 * 1024
"""Room kept for summaries on a full disk (one is 10-200 kB)."""


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def _write_whole(path: Path, text: str) -> None:
    partial = path.with_name(path.name + ".partial")
    try:
        with partial.open("w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        partial.replace(path)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise


class ShotStore:
    """Summaries of the shots in ``shots_dir``; audit lines go through ``machine``."""

    def __init__(self, shots_dir: Path, machine: ShotMachine) -> None:
        self.dir = shots_dir
        self.machine = machine
        self._unsaved: dict[str, dict[str, Any]] = {}
        self._unsaved_reasons: dict[str, str] = {}
        self.keep_reserve()

    # -- summaries ---------------------------------------------------------------------
    def keep_reserve(self) -> None:
        """Create the reserve file if it is missing and the disk has room."""
        reserve = self.dir / RESERVE_NAME
        if reserve.exists():
            return
        try:
            with reserve.open("wb") as f:
                os.posix_fallocate(f.fileno(), 0, RESERVE_BYTES)
        except OSError as error:
            reserve.unlink(missing_ok=True)
            log.warning("%s: no room for the summary reserve: %s", self.dir, io_reason(error))

    def _free_reserve(self) -> bool:
        reserve = self.dir / RESERVE_NAME
        if not reserve.exists():
            return False
        reserve.unlink()
        log.warning("%s: disk full: freed the summary reserve", self.dir)
        return True

    def write_summary(self, summary: dict[str, Any]) -> str | None:
        """Write ``<shot_id>.json`` whole; None, or the reason it could not be written
        (the summary is then kept in memory and listed)."""
        shot_id = summary["shot_id"]
        path = self.dir / f"{shot_id}.json"
        text = json.dumps(summary, indent=2, default=str)
        while True:
            try:
                _write_whole(path, text)
                break
            except OSError as error:
                if error.errno == errno.ENOSPC and self._free_reserve():
                    continue
                reason = f"summary {path} not written: {io_reason(error)}"
                log.error("shot %s: %s", shot_id, reason)
                self._unsaved[shot_id] = summary
                self._unsaved_reasons[shot_id] = reason
                return reason
        self._unsaved.pop(shot_id, None)
        self._unsaved_reasons.pop(shot_id, None)
        self.keep_reserve()
        return None

    def faults(self) -> list[str]:
        """Summaries that could not be written (kept in memory until one can)."""
        return list(self._unsaved_reasons.values())

    def list(self) -> list[dict[str, Any]]:
        """Every shot's summary, newest first (ids sort by time)."""
        found = dict(self._unsaved)
        for path in self.dir.glob("*.json"):
            if path.name.endswith(".analysis.json"):
                continue
            try:
                found[path.stem] = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
        return [found[shot_id] for shot_id in sorted(found, reverse=True)]

    def get(self, shot_id: str) -> dict[str, Any] | None:
        if "/" in shot_id:
            return None
        path = self.dir / f"{shot_id}.json"
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            return self._unsaved.get(shot_id)

    # -- recovery ----------------------------------------------------------------------
    def needs_recovery(self, path: Path) -> bool:
        """A shot file its writer left open, or one without a summary."""
        if not (self.dir / f"{path.stem}.json").exists():
            return True
        try:
            return read_superblock(path).open_for_write
        except RecordingError:
            return False  # not a shot file we can do anything about; it has a summary

    def recover_all(self, actor: str = "recovery") -> list[str]:
        """Recover every shot file that needs it; the ids recovered."""
        for stale in self.dir.glob("*.json.partial"):  # from versions that could leave them
            stale.unlink(missing_ok=True)
        done = []
        for path in sorted(self.dir.glob("*.h5")):
            if self.needs_recovery(path):
                self.recover_shot(path, actor)
                done.append(path.stem)
        return done

    @staticmethod
    def recover_file(path: Path) -> tuple[FileRecovery | None, str]:
        """Recover the file (fieldrig.recording.recovery); the outcome and one line."""
        try:
            outcome = recover(path)
            return outcome, outcome.reason
        except RecordingError as error:
            return None, f"cannot be recovered: {error}"

    def recover_shot(self, path: Path, actor: str) -> dict[str, Any]:
        """Recover one shot file: its summary (written), with the outcome under ``recovery``."""
        shot_id = path.stem
        outcome, reason = self.recover_file(path)
        log.warning("shot %s: recovered: %s", shot_id, reason)
        history = self._audit_history(shot_id)
        last_state = history[-1].to_state if history else ShotState.RECORDING
        record = Transition(at=_now(), shot_id=shot_id, from_state=last_state,
                            to_state=ShotState.IDLE, actor=actor, reason=f"recovered: {reason}")
        self.machine.record(record)
        summary = self.get(shot_id)
        if summary is None:
            summary = {
                "shot_id": shot_id, "label": outcome.label if outcome else "",
                "file": path.name, "fire_time_us": outcome.fire_time_us if outcome else None,
                "ended_by": "recovered", "fault": reason,
                "closed_at": outcome.flushed_utc if outcome else None,
                "cameras": {name: camera.model_dump() for name, camera in
                            (outcome.cameras.items() if outcome else ())},
                "audit": [t.model_dump(mode="json") for t in history],
            }
        summary["complete"] = bool(outcome and outcome.complete) and summary.get("complete", True)
        if not summary["complete"]:
            summary["reason"] = summary.get("reason") or reason
        summary["recovery"] = {"at": _now(), "by": actor, "reason": reason,
                               "file": outcome.model_dump() if outcome else None}
        summary["audit"] = [*summary.get("audit", []), record.model_dump(mode="json")]
        self.write_summary(summary)
        return summary

    def _audit_history(self, shot_id: str) -> list[Transition]:
        """This shot's lines of the audit log (it holds a few lines per shot)."""
        path = self.machine.audit_path
        found: list[Transition] = []
        if path is None or not path.exists():
            return found
        with path.open() as f:
            for line in f:
                try:
                    record = Transition.model_validate_json(line)
                except ValueError:
                    continue
                if record.shot_id == shot_id:
                    found.append(record)
        return found
