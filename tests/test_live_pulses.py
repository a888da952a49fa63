"""The fire's master time from the master camera's numbered trigger edges."""

from __future__ import annotations

import threading

import numpy as np

from fieldrig.events import TRIGGER_DTYPE
from fieldrig.live.pulses import MasterPulses
from fieldrig.pulsebox.train import PulseTrain

TRAIN = PulseTrain(period_us=1000, width_us=100)


def edges(first: int, count: int, epoch_us: int) -> np.ndarray:
    rise = epoch_us + TRAIN.rising_edges(first, count)
    fall = rise + TRAIN.widths(first, count)
    out = np.zeros(2 * count, TRIGGER_DTYPE)
    out["t"] = np.stack([rise, fall], 1).ravel()
    out["p"] = np.tile([1, 0], count)
    return out


def test_fire_time_is_the_named_pulse_edge_plus_offset():
    pulses = MasterPulses(TRAIN)
    epoch = 7_345_678  # the master camera's clock started long before the train
    all_edges = edges(5000, 400, epoch)
    for chunk in np.array_split(all_edges, 10):
        pulses.add(chunk)
    assert pulses.fire_time(5300, 437, timeout_s=0) == epoch + 5300 * 1000 + 437


def test_waits_for_edges_that_arrive_after_the_notification():
    pulses = MasterPulses(TRAIN)
    pulses.add(edges(100, 100, 0))
    threading.Timer(0.05, pulses.add, args=(edges(200, 100, 0),)).start()
    assert pulses.fire_time(250, 10, timeout_s=5) == 250_010


def test_unknown_pulse_gives_none_and_old_edges_are_dropped():
    pulses = MasterPulses(TRAIN, keep_us=50_000)
    pulses.add(edges(0, 100, 0))
    pulses.add(edges(200, 100, 0))
    assert pulses.rising_edge_of(50) is None  # older than keep_us
    assert pulses.fire_time(900, 0, timeout_s=0) is None
