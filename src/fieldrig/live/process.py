"""Process-wide settings the live path needs while a rig runs (set on entry, restored on exit).

- Python's thread switch interval, shortened so that the HTTP loop's replies are not
  held behind busy worker threads (ADR 0004).
- (:func:`settle`, once the rig runs) the objects made so far moved out of reach of
  Python's cyclic garbage collector: a full collection over the imported libraries,
  the station, tables and threads paused every thread for 15-20 ms mid-shot.
- numpy's transparent-huge-page advice, turned off. numpy asks the kernel for huge
  pages on every array of 4 MB or more; once memory is fragmented (a rig that has
  run for a while, a 1 GiB recorder queue) each first touch of such an array waits
  for the kernel to compact memory. Measured on the 2-core machine: touching a fresh
  56 MB array took 7 ms while huge pages were at hand, then 180-220 ms; with 4 kB
  pages 18-24 ms every time. During the simulated shot's burst that stall put the
  cameras 600-700 ms behind real time instead of 80-160 ms.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import sys
from collections.abc import Iterator

log = logging.getLogger(__name__)


def _hugepage_switch() -> tuple[object, object] | None:
    """numpy's (getter, setter) of the huge-page advice; None if this numpy has none."""
    try:
        from numpy._core import multiarray
    except ImportError:
        return None
    getter = getattr(multiarray, "_get_madvise_hugepage", None)
    setter = getattr(multiarray, "_set_madvise_hugepage", None)
    return (getter, setter) if getter and setter else None


@contextlib.contextmanager
def live_process(switch_interval_s: float) -> Iterator[None]:
    """Run the block with the live path's process settings."""
    switch_interval = sys.getswitchinterval()
    hugepages = _hugepage_switch()
    advised = hugepages[0]() if hugepages else None
    if hugepages is None:
        log.warning("this numpy has no switch for huge-page advice: large arrays may stall")
    else:
        hugepages[1](False)
    sys.setswitchinterval(switch_interval_s)
    try:
        yield
    finally:
        sys.setswitchinterval(switch_interval)
        if hugepages is not None:
            hugepages[1](advised)


def settle() -> None:
    """Call once the rig is built and started: its long-lived objects are left out of
    every later garbage collection (``gc.freeze``), so collections stay short."""
    gc.collect()
    gc.freeze()
