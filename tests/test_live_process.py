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
