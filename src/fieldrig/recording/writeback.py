"""Write-behind for a shot file: its pages go to disk as they are written and leave the
page cache once they are there.

A shot at 3 x 20 M events/s writes about 190 MB/s. Left to itself, the kernel keeps all
of it in the page cache and writes it back in bursts once a tenth of memory is dirty.
Measured on the 2-core machine (3 x 8,000 compressed chunks into one file): a chunk's
write cost 120-140 us of CPU for the first 2-4 GB, then 370-570 us, and the recorder
fell behind. With the written range started to disk at every flush and dropped from the
cache a little later, it stayed at 170-185 us. The calls take 20-40 ms per flush at that
rate, so they run on a thread of their own, not in the writer's. On Linux only
(``sync_file_range``); elsewhere :class:`WriteBehind` does nothing.

The newest ``keep_cached_bytes`` stay cached: what HDF5 rewrites near the end of the
file (the partial last chunk, the index) and what an analysis right after a short shot
reads back.
"""

from __future__ import annotations

import ctypes
import errno
import logging
import os
import threading
from collections.abc import Callable

log = logging.getLogger(__name__)

KEEP_CACHED_BYTES = 256 << 20
"""The newest part of the file left in the page cache."""

_WAIT_BEFORE, _WRITE, _WAIT_AFTER = 1, 2, 4  # SYNC_FILE_RANGE_* of linux/fs.h
_UNSUPPORTED = (errno.ENOSYS, errno.EINVAL, errno.ESPIPE, errno.EOPNOTSUPP)


def _sync_file_range() -> Callable[[int, int, int, int], int] | None:
    try:
        function = ctypes.CDLL(None, use_errno=True).sync_file_range
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_int, ctypes.c_int64, ctypes.c_int64, ctypes.c_uint]
    function.restype = ctypes.c_int
    return function


_SYNC_FILE_RANGE = _sync_file_range() if hasattr(os, "posix_fadvise") else None


class WriteBehind:
    """Write-behind for the file open at ``fd``, on a thread of its own: call
    :meth:`advance` after each flush, :meth:`close` before closing the file."""

    def __init__(self, fd: int, keep_cached_bytes: int = KEEP_CACHED_BYTES) -> None:
        if keep_cached_bytes < 0:
            raise ValueError(f"keep_cached_bytes must be >= 0, not {keep_cached_bytes}")
        self.fd = fd
        self.keep_cached_bytes = keep_cached_bytes
        self.enabled = _SYNC_FILE_RANGE is not None
        self.started_through = 0
        """Bytes before this offset have been given to the disk."""
        self.dropped_through = 0
        """Bytes before this offset are on disk and were let go from the cache."""
        self._wanted = 0
        self._done = 0
        self._error: OSError | None = None
        self._closing = False
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None

    def advance(self) -> None:
        """Hand the thread the file's end now: it starts to disk what the file gained, waits
        for what lies more than ``keep_cached_bytes`` before the end to be on disk (started
        a call earlier: normally done already) and drops that from the cache.

        Raises the OSError the thread met since (a failed write the disk reported: EIO,
        ENOSPC); the thread has stopped then.
        """
        with self._cond:
            if self._error is not None:
                raise self._error
            if not self.enabled or self._closing:
                return
            self._wanted = os.fstat(self.fd).st_size
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="shot-write-behind",
                                                daemon=True)
                self._thread.start()
            self._cond.notify_all()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until the thread has done what it was handed (or stopped); False on timeout."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._done >= self._wanted or self._error is not None or
                not self.enabled, timeout_s)

    def close(self) -> OSError | None:
        """Finish what was handed, stop the thread; the error it met, if any."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
            thread = self._thread
        if thread is not None:
            thread.join()
        return self._error

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._wanted > self._done or self._closing)
                if self._wanted <= self._done:  # closing, nothing left
                    return
                end = self._wanted
            try:
                self._write_behind(end)
            except OSError as error:
                log.error("write-behind: %s", error)
                with self._cond:
                    self._error = error
                    self._cond.notify_all()
                return
            with self._cond:
                self._done = end
                self._cond.notify_all()
                if not self.enabled:
                    return

    def _write_behind(self, end: int) -> None:
        if end > self.started_through and not self._sync(self.started_through, end, _WRITE):
            return
        self.started_through = max(self.started_through, end)
        target = end - self.keep_cached_bytes
        if target <= self.dropped_through:
            return
        if not self._sync(self.dropped_through, target, _WAIT_BEFORE | _WRITE | _WAIT_AFTER):
            return
        os.posix_fadvise(self.fd, self.dropped_through, target - self.dropped_through,
                         os.POSIX_FADV_DONTNEED)
        self.dropped_through = target

    def _sync(self, start: int, stop: int, flags: int) -> bool:
        """``sync_file_range`` over ``[start, stop)``; False (and write-behind off) where the
        file system does not support it."""
        assert _SYNC_FILE_RANGE is not None
        if _SYNC_FILE_RANGE(self.fd, start, stop - start, flags) == 0:
            return True
        code = ctypes.get_errno()
        if code in _UNSUPPORTED:
            log.info("write-behind off for this file: %s", os.strerror(code))
            self.enabled = False
            return False
        raise OSError(code, f"writing to disk: {os.strerror(code)}")
