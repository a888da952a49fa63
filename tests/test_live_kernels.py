"""Live-path kernels against plain NumPy references."""

from __future__ import annotations

import numpy as np
import pytest

from fieldrig.clock import ClockModel
from fieldrig.live._kernels import local_to_master_inplace


def naive_to_master(t: np.ndarray, offset: float, drift: float, reference: float) -> np.ndarray:
    return t + np.rint(offset + drift * (t - reference)).astype(np.int64)


@pytest.mark.parametrize("offset,drift_ppm,reference", [(0.0, 0.0, 0.0), (1234.4, 0.0, 0.0),
                                                         (-5e6 + 0.5, 37.0, 1e6), (10.0, -80.0, 3e7)])
def test_local_to_master_matches_reference_and_clock_model(offset, drift_ppm, reference):
    rng = np.random.default_rng(1)
    t = np.sort(rng.integers(0, 60_000_000, 10_000)).astype(np.int64)
    expected = naive_to_master(t, offset, drift_ppm * 1e-6, reference)
    got = t.copy()
    local_to_master_inplace(got, offset, drift_ppm * 1e-6, reference)
    np.testing.assert_array_equal(got, expected)
    model = ClockModel(offset_us=offset, drift_ppm=drift_ppm, reference_us=reference)
    np.testing.assert_array_equal(got, model.to_master(t))


def test_local_to_master_on_a_field_of_a_structured_array():
    from fieldrig.events import EVENT_DTYPE

    events = np.zeros(100, EVENT_DTYPE)
    events["t"] = np.arange(100) * 7
    events["x"] = 5
    local_to_master_inplace(events["t"], 100.0, 0.0, 0.0)
    np.testing.assert_array_equal(events["t"], np.arange(100) * 7 + 100)
    assert (events["x"] == 5).all()
