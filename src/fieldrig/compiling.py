"""Say so when numba compiles, and show the progress: a compile on the range is a wait.

``fieldrig install`` fills the numba cache (``fieldrig precompile``), so a command should load
every kernel from it. When one is not there (a cache wiped, an upgrade without a
precompile, a user who cannot write the field PC's cache), the command line reports
each kernel as numba starts compiling it, and how long the compiles took in all.
numba's compile event fires only on a real compile, never on a cache load.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import sys
import threading
import time
from collections.abc import Callable, MutableMapping
from typing import Any

FIELD_PC_CACHE = "/var/cache/fieldrig/numba"
"""The numba cache ``fieldrig install`` fills; the daemon's unit and the command line share it."""


def use_field_pc_cache(environ: MutableMapping[str, str] | None = None,
                       cache: str = FIELD_PC_CACHE) -> str | None:
    """Point numba at the field PC's cache when none is set and this user may write it
    (numba skips a cache folder it cannot write). The cache folder in use, if set."""
    env = os.environ if environ is None else environ
    if "NUMBA_CACHE_DIR" not in env and os.access(cache, os.W_OK | os.X_OK):
        env["NUMBA_CACHE_DIR"] = cache
    return env.get("NUMBA_CACHE_DIR")


class CompileReporter:
    """A numba event listener: a line per kernel compiled, a total at exit."""

    def __init__(self, write: Callable[[str], None]) -> None:
        self.write = write
        self.compiled = 0
        self.seconds = 0.0
        self._depth = threading.local()
        self._started = 0.0

    def notify(self, event: Any) -> None:
        depth = getattr(self._depth, "n", 0)
        if event.is_start:
            self._depth.n = depth + 1
            if depth == 0:  # a kernel's helpers compile inside it: report the kernel
                self._started = time.perf_counter()
                if self.compiled == 0:
                    where = os.environ.get("NUMBA_CACHE_DIR") or "numba's default cache"
                    self.write(f"fieldrig: numba is compiling kernels missing from {where} "
                               "(once; `fieldrig precompile` does it ahead)")
                dispatcher = event.data["dispatcher"]
                name = f"{dispatcher.py_func.__module__}.{dispatcher.py_func.__qualname__}"
                self.write(f"fieldrig: compiling kernel {self.compiled + 1}: {name} ...")
        elif event.is_end:
            self._depth.n = depth - 1
            if depth == 1:
                self.compiled += 1
                self.seconds += time.perf_counter() - self._started

    def listener(self) -> Any:
        """This reporter as a numba event listener."""
        from numba.core import event

        reporter = self

        class _Listener(event.Listener):
            def on_start(self, e: Any) -> None:
                reporter.notify(e)

            def on_end(self, e: Any) -> None:
                reporter.notify(e)

        return _Listener()

    def summary(self) -> str | None:
        if not self.compiled:
            return None
        return f"fieldrig: compiled {self.compiled} kernels in {self.seconds:.1f} s (cached now)"


_registered: CompileReporter | None = None


def _to_stderr(line: str) -> None:
    # The process's own stderr (the terminal, the journal), even while a command's output is
    # redirected; a report is never worth an error in the compile it reports.
    with contextlib.suppress(OSError, ValueError, AttributeError):
        print(line, file=sys.__stderr__, flush=True)


def report_compiles() -> CompileReporter:
    """Report numba's compiles on stderr, with the total at exit (once per process)."""
    global _registered
    if _registered is None:
        from numba.core import event

        reporter = _registered = CompileReporter(_to_stderr)
        event.register("numba:compile", reporter.listener())

        def at_exit() -> None:
            line = reporter.summary()
            if line:
                reporter.write(line)

        atexit.register(at_exit)
    return _registered
