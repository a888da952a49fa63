"""Pressure gauges: reading records, picking arrival and peak, the comparison (Table II)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from fieldrig import physics
from fieldrig.measure.gauges import (
    GaugeError,
    pick,
    read_gauge_csv,
    read_gauge_hdf5,
    read_gauges,
    write_gauge_csv,
    write_gauge_hdf5,
)


@pytest.fixture(scope="module")
def truth(station):
    from fieldrig.sim import SimConfig, SimRig

    rig = SimRig(station, SimConfig(seed=3))
    rig.detonate(1_000_000)
    return rig.truth


@pytest.mark.parametrize("settings, peak_rel", [
    ({}, 0.01),
    ({"rise_us": 20.0, "ring": 0.6, "ring_hz": 40e3}, 0.01),
    ({"noise_kpa": 1.0}, 0.03),
    ({"rise_us": 0.0, "ring": 0.0, "noise_kpa": 0.05, "sample_hz": 200e3}, 0.01),
])
def test_pick_finds_arrival_and_peak_through_ringing_rise_and_noise(truth, settings, peak_rel):
    """Against the simulator's truth: arrival within 1 us (+ a sample), peak within
    1 % (3 % with 1 kPa of noise, 7 % of the 8 m peak), so the gauge's velocity
    (Eq. 19) within 0.1-0.3 %; the largest sample, ringing included, would be
    15-60 % high."""
    from fieldrig.sim.config import GaugeSettings
    from fieldrig.sim.gauges import gauge_record, gauge_truth

    gauges = GaugeSettings(**settings)
    for gauge in gauges.gauges:
        expected = gauge_truth(truth, gauge)
        found = pick(gauge_record(truth, gauge, gauges))
        assert found.arrival_s == pytest.approx(expected.arrival_s, abs=1e-6 + 1 / gauges.sample_hz)
        assert found.peak_kpa == pytest.approx(expected.peak_kpa, rel=peak_rel)
        assert float(physics.velocity_from_overpressure(found.peak_kpa)) == pytest.approx(
            expected.velocity_mps, rel=peak_rel / 10)
        if gauges.ring > 0.3:
            assert found.raw_peak_kpa > 1.15 * expected.peak_kpa


def test_csv_and_hdf5_round_trip(tmp_path, truth):
    from fieldrig.sim.config import GaugeSettings
    from fieldrig.sim.gauges import gauge_record

    records = [gauge_record(truth, g, GaugeSettings()) for g in GaugeSettings().gauges]
    csv = read_gauge_csv(write_gauge_csv(records[0], tmp_path / "p4.csv"))
    assert csv.name == "p4" and csv.position_m == pytest.approx(records[0].position_m, abs=1e-4)
    np.testing.assert_allclose(csv.overpressure_kpa, records[0].overpressure_kpa, atol=1e-5)
    both = read_gauge_hdf5(write_gauge_hdf5(records, tmp_path / "g.h5"))
    assert [r.name for r in both] == ["p4", "p6", "p8"]
    np.testing.assert_array_equal(both[2].time_s, records[2].time_s)
    with pytest.raises(GaugeError, match="given twice"):
        read_gauges([tmp_path / "p4.csv", tmp_path / "g.h5"])


@pytest.mark.parametrize("text, message", [
    ("time_s,overpressure_kpa\n0,1\n", "no '# position_m"),
    ("# position_m: 1, 2\ntime_s,overpressure_kpa\n", "three finite numbers"),
    ("# position_m: 1, 2, 3\ntime,p\n0,1\n", "no 'time_s' column"),
    ("# position_m: 1, 2, 3\ntime_s,overpressure_kpa\n" + "0,1\n" * 200, "does not increase at sample 1"),
    ("# position_m: 1, 2, 3\ntime_s,overpressure_kpa\n0,x\n", "not numbers"),
])
def test_bad_csv_records_say_what_is_wrong(tmp_path, text, message):
    path = tmp_path / "g.csv"
    path.write_text(text)
    with pytest.raises(GaugeError, match=message):
        read_gauge_csv(path)


def test_bad_hdf5_records_name_the_group(tmp_path):
    path = tmp_path / "g.h5"
    with h5py.File(path, "w") as f:
        f.create_group("p4").create_dataset("time_s", data=np.arange(200.0))
    with pytest.raises(GaugeError, match=r"g\.h5:/p4: no dataset 'overpressure_kpa'"):
        read_gauge_hdf5(path)


def test_a_flat_record_has_no_shock(tmp_path):
    from fieldrig.measure.gauges import GaugeRecord

    t = np.arange(5000) * 1e-6
    record = GaugeRecord("flat", (4.0, 0.0, 1.5), t, np.random.default_rng(1).normal(0, 0.3, t.size))
    with pytest.raises(GaugeError):
        pick(record)
