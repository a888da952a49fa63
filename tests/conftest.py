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
