"""Ground truth of a simulated shot: what happened, for the tests and the truth group."""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from fieldrig.clock import ClockModel
from fieldrig.station import Station, parse_station

from .config import SimError
from .scene import Front, limb_radius

TRUTH_FORMAT = "fieldrig.sim.truth/1"


class ShotTruth(BaseModel):
    """Everything the simulator decided; times are master microseconds."""

    model_config = ConfigDict(frozen=True, extra="forbid", ignored_types=(cached_property,))

    station: dict[str, Any]
    """The station as plain data (Station.to_toml_dict())."""
    seed: int
    detonation_time_us: int | None
    """Master time of detonation; None if the rig was never armed."""
    charge_kg: float
    center_m: list[float]
    ground_z_m: float
    asymmetry: float
    """Amplitude of the speed factor 1 + a Y(n)."""
    asymmetry_order: int
    asymmetry_axis: list[float]
    clocks: dict[str, ClockModel]
    """Per camera: the true local -> master clock of its events."""
    trigger_residual_us: dict[str, float] = Field(default_factory=dict)
    """Per camera: how late its trigger edges are relative to its events (fault)."""
    led_position_m: list[float] | None
    led_flicker_hz: float | None
    led_epoch_us: float
    """Master time of an LED rising edge (the pulse train's epoch)."""
    pulse_period_us: int
    pulse_width_us: int
    pulse_epoch_us: int
    """Master time of pulse 0's rising edge."""
    config: dict[str, Any]
    """The full SimConfig used."""

    @cached_property
    def station_model(self) -> Station:
        return parse_station(self.station, "truth.station")

    @cached_property
    def front(self) -> Front:
        return Front(center=np.asarray(self.center_m, float), charge_kg=self.charge_kg,
                     ground_z_m=self.ground_z_m, asymmetry=self.asymmetry,
                     asymmetry_order=self.asymmetry_order,
                     asymmetry_axis=tuple(self.asymmetry_axis))

    def _after(self, t_us: np.ndarray | float) -> np.ndarray:
        if self.detonation_time_us is None:
            return np.full(np.shape(t_us), -1.0)
        return np.asarray(t_us, float) - self.detonation_time_us

    def radius(self, t_us: np.ndarray | float) -> np.ndarray:
        """Symmetric front radius R (m) at master time ``t_us`` (0 before detonation)."""
        return self.front.radius(self._after(t_us))

    def radius_toward(self, direction_world: np.ndarray, t_us: np.ndarray | float) -> np.ndarray:
        """Front radius (m) in a world direction (..., 3): f(n) R(t)."""
        return self.front.speed_factor(direction_world) * self.radius(t_us)

    def limb_radius(self, camera: str, alpha_deg: np.ndarray | float,
                    t_us: np.ndarray | float) -> np.ndarray:
        """Radius (m) the camera's limb shows at image angle ``alpha_deg`` at master ``t_us``.

        ``alpha = atan2(y - yb, x - xb)`` in pixels (y down), 0-360, about the blast
        centre's image point B. NaN where that limb point is below ground, out of the
        frame, or before detonation.
        """
        return limb_radius(self.station_model.cameras[camera], self.front, alpha_deg,
                           self._after(t_us))

    def blast_pixel(self, camera: str) -> tuple[float, float]:
        """Image point B of the charge in this camera."""
        u, v, _ = self.station_model.cameras[camera].project(self.front.center)
        return float(u), float(v)

    def to_hdf5_dict(self) -> dict[str, Any]:
        """The truth as a nested dict for the shot file's truth group
        (fieldrig.recording's write_tree); :meth:`from_hdf5_dict` reads it back."""
        return {"format": TRUTH_FORMAT, **self.model_dump(mode="json")}

    @classmethod
    def from_hdf5_dict(cls, tree: dict[str, Any]) -> ShotTruth:
        """Read back what :meth:`to_hdf5_dict` gave (e.g. ``ShotReader(path).truth``)."""
        data = dict(tree)
        found = data.pop("format", None)
        if found != TRUTH_FORMAT:
            raise SimError(f"truth group has format {found!r}, expected {TRUTH_FORMAT!r}")
        return cls.model_validate(data)
