"""`fieldrig simulate` and the recorded simulated shot (the shared session fixtures)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fieldrig.cli import main
from fieldrig.recording import ShotReader
from fieldrig.sim import ShotTruth
from fieldrig.station import Station

from .test_sim_rig import small_station


def toml_text(data: dict) -> str:
    """Enough TOML for a station: scalars, lists, tables, arrays of tables."""
    def value(v: object) -> str:
        return json.dumps(v) if not isinstance(v, bool) else str(v).lower()

    lines, tables = [], []
    for key, v in data.items():
        if isinstance(v, dict):
            tables.append((f"[{key}]", v))
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            tables += [(f"[[{key}]]", item) for item in v]
        else:
            lines.append(f"{key} = {value(v)}")
    for header, table in tables:
        lines.append(header)
        lines += [f"{k} = {value(v)}" for k, v in table.items() if not isinstance(v, dict)]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def small_station_file(station: Station, tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("station") / "small.toml"
    data = small_station(station).to_toml_dict()
    data["sim"] = {"hot_pixels": 3}
    path.write_text(toml_text(data))
    return str(path)


def test_simulate_command_writes_a_shot(small_station_file, tmp_path, capsys):
    out = tmp_path / "dry.h5"
    code = main(["simulate", "--station", small_station_file, "--out", str(out), "--seed", "2",
                 "--duration-ms", "25", "--set", "asymmetry=0.02", "--set", "flash=false",
                 "--gauges", str(tmp_path / "gauges")])
    assert code == 0
    printed = capsys.readouterr().out
    assert "seed 2" in printed and "MB" in printed and "left" in printed
    reader = ShotReader(out)
    truth = ShotTruth.from_hdf5_dict(reader.truth)
    assert truth.seed == 2 and truth.asymmetry == 0.02 and truth.config["flash"] is False
    assert truth.config["hot_pixels"] == 3  # from the station's [sim] table
    assert reader.fire_time_us == truth.detonation_time_us
    for name in ("left", "middle", "right"):
        events = reader.events(name)
        assert len(events) > 10_000 and (np.diff(events["t"]) >= 0).all()
        assert reader.clock(name).method in ("pulse", "identity")
    from fieldrig.measure.gauges import pick, read_gauges
    from fieldrig.sim import SimConfig
    from fieldrig.sim.gauges import gauge_truth

    # the scene's gauges (the default three), their records written beside the shot
    records = read_gauges(sorted((tmp_path / "gauges").glob("*.csv")))
    assert [r.name for r in records] == ["p4", "p6", "p8"]
    for record, gauge in zip(records, SimConfig().gauges.gauges, strict=True):
        assert pick(record).arrival_s == pytest.approx(gauge_truth(truth, gauge).arrival_s, abs=2e-6)


def test_simulate_command_errors_are_one_line(small_station_file, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[blast]\ncenter_m = [0, 0]\n")
    assert main(["simulate", "--station", str(bad), "--out", str(tmp_path / "x.h5")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("fieldrig simulate: error:") and "blast.center_m" in err
    assert "\n" not in err
    assert main(["simulate", "--station", small_station_file, "--out", str(tmp_path / "y.h5"),
                 "--set", "flahs=false"]) == 1
    assert "sim.flahs: unknown key" in capsys.readouterr().err


def test_recorded_shot_holds_the_simulation(simulated_shot, simulated_rig_shot):
    shot = simulated_rig_shot
    reader = ShotReader(simulated_shot)
    assert ShotTruth.from_hdf5_dict(reader.truth) == shot.truth
    assert reader.fire_time_us == shot.truth.detonation_time_us
    for name, local in shot.events.items():
        events = reader.events(name)
        assert len(events) == len(local) > 1_000_000
        # On the master timeline: the fitted clock agrees with the true one to a few us
        true_master = shot.truth.clocks[name].to_master(local["t"][:: len(local) // 1000])
        assert np.abs(events["t"][:: len(local) // 1000] - true_master).max() <= 3
        assert len(reader.triggers(name)) == len(shot.triggers[name]) == 80
