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
- (:func:`keep_freed_memory`, also in the recorder process) glibc's malloc told to keep
  what the process frees for reuse. Packets are allocated and freed by the thousand a
  second; by default glibc hands freed memory back to the kernel and faults it in again
  on the next allocation. When the live queue filled and drained at a shot's close, the
  camera threads spent half a core each in page faults. This one is not restored on
  exit: glibc has no call that brings back its adaptive default.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import logging
import mmap
import sys
from collections.abc import Callable, Iterator

import numpy as np

log = logging.getLogger(__name__)

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h
KEEP_ALLOCATIONS_BYTES = 32 << 20
"""Allocations up to this size come from malloc's heaps (glibc's largest mmap threshold on
64-bit), so freeing them keeps their pages for the next."""


def _hugepage_setter() -> Callable[[bool], bool] | None:
    """numpy's switch of the huge-page advice (it returns the previous setting); None if
    this numpy has none."""
    try:
        from numpy._core import multiarray
    except ImportError:
        return None
    return getattr(multiarray, "_set_madvise_hugepage", None)


def keep_freed_memory() -> bool:
    """Have glibc's malloc keep freed memory for reuse: allocations up to
    ``KEEP_ALLOCATIONS_BYTES`` from its heaps, and the heaps never trimmed. The process's
    memory stays at its high-water mark. False (nothing changed) without glibc."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, KEEP_ALLOCATIONS_BYTES)
                and mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))


@contextlib.contextmanager
def live_process(switch_interval_s: float) -> Iterator[None]:
    """Run the block with the live path's process settings."""
    switch_interval = sys.getswitchinterval()
    set_hugepages = _hugepage_setter()
    if set_hugepages is None:
        log.warning("this numpy has no switch for huge-page advice: large arrays may stall")
        advised = None
    else:
        advised = set_hugepages(False)
    if not keep_freed_memory():
        log.warning("no glibc malloc to tune: freed packets go back to the kernel and fault "
                    "in again")
    sys.setswitchinterval(switch_interval_s)
    try:
        yield
    finally:
        sys.setswitchinterval(switch_interval)
        if set_hugepages is not None:
            set_hugepages(advised)


def settle() -> None:
    """Call once the rig is built and started: its long-lived objects are left out of
    every later garbage collection (``gc.freeze``), so collections stay short."""
    gc.collect()
    gc.freeze()


def fault_in(buffer: np.ndarray, write: bool = True) -> None:
    """Fault every page of ``buffer`` (a contiguous array) in now, at start, rather than
    one 4 KiB page at a time on its first use mid-shot: ``write`` allocates them (a new
    buffer), else they are only mapped (shared memory another process made)."""
    pages = buffer.view(np.uint8)[::mmap.PAGESIZE]
    if write:
        pages[:] = 0
    else:
        int(pages.sum())
