"""The live path's process settings are applied while a rig runs and restored after."""

from __future__ import annotations

import gc
import sys

from numpy._core import multiarray

from fieldrig.live.process import live_process, settle


def test_huge_page_advice_is_off_and_the_switch_interval_short_inside_only():
    before_interval, before_advice = sys.getswitchinterval(), multiarray._get_madvise_hugepage()
    with live_process(0.002):
        assert sys.getswitchinterval() == 0.002
        assert multiarray._get_madvise_hugepage() is False
    assert sys.getswitchinterval() == before_interval
    assert multiarray._get_madvise_hugepage() == before_advice


def test_settle_leaves_what_exists_out_of_later_collections():
    try:
        settle()
        frozen = gc.get_freeze_count()
        assert frozen > 1000  # the interpreter, pytest and fieldrig's modules at least
    finally:
        gc.unfreeze()


def test_freed_memory_is_kept_for_the_next_allocation():
    """Packets come and go by the thousand a second, and a queue that fills and drains
    (the live queue at a shot's close) frees hundreds at once: with glibc's defaults the
    next ones fault their pages in again (the camera threads spent half a core in it).
    Kept, they are reused without faults. In a subprocess: the setting cannot be undone."""
    import subprocess
    import textwrap

    script = textwrap.dedent("""
        import resource, sys
        import numpy as np
        from numpy._core import multiarray
        from fieldrig.live.process import keep_freed_memory

        multiarray._set_madvise_hugepage(False)  # 4 kB pages, as in the live process

        def faults_of_a_queue_filled_again():
            before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            queue = [np.empty(20_000 * 16, np.uint8) for _ in range(400)]  # 1 ms packets
            for packet in queue:
                packet[::4096] = 1
            del queue
            return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

        if sys.argv[1] == "kept":
            assert keep_freed_memory()
        faults_of_a_queue_filled_again()
        print(faults_of_a_queue_filled_again())
    """)

    def faults(mode: str) -> int:
        return int(subprocess.run([sys.executable, "-c", script, mode], capture_output=True,
                                  text=True, check=True).stdout)

    pages = 400 * 20_000 * 16 // 4096
    default = faults("default")
    assert default >= 0.9 * pages  # nearly every page again
    assert faults("kept") < pages // 100
