"""The LED sync check while armed: run once per shot from the live stream, kept with it.

The paper checks sync before the shot; the rig does so at arming and again once
armed (the clocks may have moved since the last idle check). The result goes into
the shot summary and, with the events it used, into the shot file's
``/sync_check`` group (fieldrig.sync.stored), where ``fieldrig sync-check`` finds it.
Whether a failed check refuses the operator's fire is the station's
``led.on_check_fail``.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


class ArmedSyncCheck:
    """One LED check per armed shot, in a thread of its own (it waits for the check's span)."""

    def __init__(self, run: Callable[[], Any], refuse_on_fail: bool) -> None:
        self._run = run
        self.refuse_on_fail = refuse_on_fail
        self._lock = threading.Lock()
        self._reports: dict[str, Any] = {}
        self._done: dict[str, threading.Event] = {}

    def start(self, shot_id: str) -> None:
        """Start the check of ``shot_id`` unless it already ran or runs. One shot is armed
        at a time, and the one before was recorded (or disarmed unfired): it is forgotten."""
        with self._lock:
            if shot_id in self._done:
                return
            self._done = {shot_id: threading.Event()}
            self._reports = {}
        threading.Thread(target=self._check, args=(shot_id,), name=f"armed-sync-{shot_id}",
                         daemon=True).start()

    def _check(self, shot_id: str) -> None:
        try:
            report = self._run()
        except Exception as error:  # a check that cannot run is a failed check, not a crash
            log.exception("shot %s: armed sync check", shot_id)
            report = None
            failure = f"{type(error).__name__}: {error}"
        else:
            failure = "" if report.ok else report.detail
        with self._lock:
            self._reports[shot_id] = report
            done = self._done.get(shot_id)
        if done is not None:
            done.set()
        if failure:
            log.error("shot %s: LED sync check while armed FAILED: %s", shot_id, failure)

    def report(self, shot_id: str) -> Any:
        with self._lock:
            return self._reports.get(shot_id)

    def fire_refusal(self, shot_id: str, wait_s: float = 10.0) -> str | None:
        """Why the operator's fire is refused (None: it may go); waits up to ``wait_s``
        for a check still running (it takes its span of data, a few seconds at most)."""
        if not self.refuse_on_fail:
            return None
        with self._lock:
            done = self._done.get(shot_id)
        if done is not None and not done.wait(wait_s):
            return f"the LED sync check while armed did not finish within {wait_s:g} s"
        with self._lock:
            ran, report = shot_id in self._reports, self._reports.get(shot_id)
        if ran and report is None:
            return "the LED sync check while armed could not run (see the log)"
        if report is not None and not report.ok:
            return f"the LED sync check while armed failed: {report.detail}"
        return None

    def record(self, shot_id: str, path: Path, station: Any) -> dict[str, Any] | None:
        """The check for the summary, and into the shot file (with its events) when it
        was an LED check. Forgets the shot."""
        with self._lock:
            report = self._reports.pop(shot_id, None)
            self._done.pop(shot_id, None)
        if report is None:
            return None
        led = getattr(report, "led", None)
        if led is not None and path.exists():
            from fieldrig.sync.stored import store_check

            try:
                store_check(path, station, led.events, led.report, led.window_us,
                            when=f"while armed, {report.at}", triggers=led.triggers)
            except OSError as error:
                log.error("shot %s: cannot store the sync check in %s: %s", shot_id, path, error)
        return report.model_dump()
