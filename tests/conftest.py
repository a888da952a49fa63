"""Shared fixtures: the default simulated station and the real sample recordings."""

from __future__ import annotations

from pathlib import Path

import pytest

from fieldrig.station import Station, load_station

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
DEFAULT_STATION = REPO / "sim" / "default_station.toml"


@pytest.fixture(scope="session")
def station() -> Station:
    return load_station(DEFAULT_STATION)


def shared_sample(name: str) -> Path:
    """A real recording from ../shared/data, or skip the test with the reason."""
    path = SHARED_DATA / name
    if not path.exists():
        pytest.skip(f"real sample {path} is absent (../shared/data not laid beside the repo)")
    return path


@pytest.fixture(scope="session")
def simulated_rig_shot(station: Station):
    """The default station's simulated shot in memory (seed 1, default SimConfig, 40 ms)."""
    from fieldrig.sim import SimConfig, simulate_shot

    return simulate_shot(station, SimConfig(seed=1))


@pytest.fixture(scope="session")
def simulated_shot(tmp_path_factory: pytest.TempPathFactory, simulated_rig_shot) -> Path:
    """That shot recorded as `fieldrig simulate` does: clocks fitted from the pulse
    edges, events on the master timeline, truth group (ShotTruth.from_hdf5_dict)."""
    from fieldrig.sim.record import fit_shot_clocks, record_shot

    clocks, _ = fit_shot_clocks(simulated_rig_shot)
    return record_shot(simulated_rig_shot, tmp_path_factory.mktemp("sim") / "shot_sim1.h5", clocks)
