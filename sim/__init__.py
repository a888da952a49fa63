"""The simulated rig: blast scene, event-camera model, pulse controller on a pty.

A product feature: operators dry-run a station file against it before a shot
(``fieldrig simulate``; docs/simulator.md).
"""

from importlib import resources
from pathlib import Path

from .config import CameraClock, Faults, SimConfig, SimError, resolve_config
from .rig import SimRig
from .shot import DEFAULT_FIRE_US, SimulatedShot, simulate_shot
from .truth import ShotTruth


def default_station_path() -> Path:
    """The packaged default scene: the paper's three cameras and 600 g charge."""
    return Path(str(resources.files("fieldrig.sim").joinpath("default_station.toml")))


__all__ = [
    "DEFAULT_FIRE_US",
    "CameraClock",
    "Faults",
    "ShotTruth",
    "SimConfig",
    "SimError",
    "SimRig",
    "SimulatedShot",
    "default_station_path",
    "resolve_config",
    "simulate_shot",
]
