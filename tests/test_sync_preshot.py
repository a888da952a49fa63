"""The LED check before the shot: sub-microsecond residuals recovered, the check kept in
the shot file, and `fieldrig sync-check` telling a short recording from a sync FAIL."""

from __future__ import annotations

import json

import pytest

from fieldrig.cli import main
from fieldrig.sync import sync_check

from .test_sync_led import fitted_led_window

FIT_US = 250_000
"""Pulses over 250 ms for the clock fit; the LED window is the last 200 ms of it."""


@pytest.mark.parametrize("residual", [{"left": 0.4, "right": 2.7}, {"left": 7.3, "right": 13.6}])
def test_sub_microsecond_residuals_recovered_by_the_led_check(station, residual):
    from fieldrig.sim import SimConfig
    from fieldrig.sim.rig import SimRig

    rig = SimRig(station, SimConfig(seed=3, faults={"trigger_residual_us": residual}))
    windows = {name: rig.window(name, 0, FIT_US) for name in station.cameras}
    fit, events = fitted_led_window(station, windows, FIT_US - 200_000, FIT_US)
    report = sync_check(station, events, fit.models, clock_fit=fit)
    for name, injected in residual.items():
        row = report.cameras[name]
        # A late trigger input makes the fitted clock, and so the events, early.
        assert abs(row.offset_us + injected) <= 0.5, (name, row)
        assert row.bound_us == pytest.approx(abs(row.offset_us) + 2 * row.uncertainty_us)
        assert row.status == ("FAIL" if injected + 2 * row.uncertainty_us >= 10 else "PASS")
    assert report.cameras["right"].status == ("FAIL" if residual["right"] > 10 else "PASS")


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_simulate_then_sync_check_passes(tmp_path, seed, capsys):
    """`fieldrig simulate` (default scene and 2 ms pre-trigger; a 3 ms shot keeps the test
    short, the LED window is before it either way), then `fieldrig sync-check`."""
    shot = tmp_path / "dry.h5"
    assert main(["simulate", "--out", str(shot), "--seed", str(seed), "--duration-ms", "3"]) == 0
    out = tmp_path / "sync.json"
    assert main(["sync-check", str(shot), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "pre-shot LED window stored in the file" in printed
    assert "|offset| + 2 sigma" in printed
    report = json.loads(out.read_text())
    assert report["status"] == "PASS" and report["periods_recorded"] == 200
    for name in ("left", "right"):
        assert report["cameras"][name]["bound_us"] < 2.0


def test_a_short_recording_is_incomplete_not_a_fail(tmp_path, capsys):
    import h5py

    from fieldrig.commands.sync_check import INCOMPLETE_EXIT
    from fieldrig.sync.stored import GROUP

    shot = tmp_path / "dry.h5"
    assert main(["simulate", "--out", str(shot), "--duration-ms", "3"]) == 0
    with h5py.File(shot, "r+") as f:  # a shot recorded without a pre-shot check
        del f[GROUP]
    out = tmp_path / "sync.json"
    assert main(["sync-check", str(shot), "--json", str(out)]) == INCOMPLETE_EXIT
    printed = capsys.readouterr().out
    assert "only 0 of 200 LED periods recorded" in printed
    assert json.loads(out.read_text())["status"] == "INCOMPLETE"
    # A window given by hand over what the file holds: the same, with what it found.
    assert main(["sync-check", str(shot), "--t0-us", "998000", "--window-ms", "200"]) == INCOMPLETE_EXIT
    assert "LED periods recorded" in capsys.readouterr().out
