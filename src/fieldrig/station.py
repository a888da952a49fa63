"""The station model: the one description of a set-up (DESIGN.md, "Station file").

Operators write a TOML file per set-up; :func:`load_station` turns it into a
:class:`Station` that every other part of fieldrig uses. Validation errors name the
file, the key and the problem.

Camera model: ``X_cam = rotation @ (X_world - position_m)``; camera axes x right,
y down, z forward; ``u = focal_px * X/Z + cx``, ``v = focal_px * Y/Z + cy``.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from fieldrig.errors import FieldrigError

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]

ORTHONORMAL_TOLERANCE = 1e-3
"""Largest |R R^T - I| entry accepted; calibration tools print rotations to ~4 digits."""


class StationError(FieldrigError, ValueError):
    """A station file that cannot be used; the message names the file and the key."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Blast(_Strict):
    """The charge."""

    center_m: Vec3
    """Charge position in the world frame, metres."""
    charge_kg: float | None = Field(default=None, gt=0)
    """Nominal TNT equivalent, when known."""
    ground_z_m: float = 0.0
    """Height of the ground plane (world z is up); the front is seen only above it."""

    @property
    def center(self) -> np.ndarray:
        return np.asarray(self.center_m, dtype=float)


class Camera(_Strict):
    """One event camera: identity, driver and calibration."""

    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    """Unique; used in files, the API and output."""
    role: Literal["master", "slave"]
    """The master's clock is the shot's timeline."""
    driver: str = Field(min_length=1)
    """Adapter name: sim, replay, prophesee, inivation, ..."""
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    focal_px: float = Field(gt=0)
    principal_px: Vec2
    position_m: Vec3
    """Optical centre in the world frame."""
    rotation: Annotated[list[Vec3], Field(min_length=3, max_length=3)]
    """World -> camera rotation matrix."""
    serial: str | None = None
    """Device serial number, to pick one of several plugged-in cameras."""
    sync: Literal["auto", "pulse", "plain", "cable", "flash"] = "auto"
    """How the clock is tied to the master (docs/sync.md): ``pulse``, the pulse box's coded
    train on trigger-in; ``plain``, a periodic train without a code; ``cable``, the
    vendor's sync cable (timestamps already common); ``flash``, the firelight onset;
    ``auto``, the best the recording supports (the daemon's own box sends ``pulse``)."""
    trigger_channel: int = Field(default=0, ge=0)
    """Trigger-in channel that carries the controller's pulse train."""
    options: dict[str, Any] = Field(default_factory=dict)
    """Driver-specific settings (biases, ROI, event-rate controller, replay file...)."""

    @field_validator("rotation")
    @classmethod
    def _orthonormal(cls, rotation: list[list[float]]) -> list[list[float]]:
        r = np.asarray(rotation, dtype=float)
        error = np.abs(r @ r.T - np.eye(3)).max()
        if error > ORTHONORMAL_TOLERANCE:
            raise ValueError(f"not orthonormal: |R R^T - I| reaches {error:.3g}")
        if np.linalg.det(r) < 0:
            raise ValueError("is a reflection (determinant -1), not a rotation")
        return rotation

    @property
    def R(self) -> np.ndarray:
        return np.asarray(self.rotation, dtype=float)

    @property
    def position(self) -> np.ndarray:
        return np.asarray(self.position_m, dtype=float)

    @property
    def principal(self) -> np.ndarray:
        return np.asarray(self.principal_px, dtype=float)

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """World points (..., 3) in camera coordinates (..., 3)."""
        return (np.asarray(points_world, dtype=float) - self.position) @ self.R.T

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel coordinates ``(u, v)`` and depth ``z`` of world points (..., 3)."""
        c = self.to_camera(points_world)
        z = c[..., 2]
        u = self.focal_px * c[..., 0] / z + self.principal_px[0]
        v = self.focal_px * c[..., 1] / z + self.principal_px[1]
        return u, v, z

    def ray(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Unit viewing rays (..., 3) in the world frame through pixels ``(u, v)``."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        d = np.stack(
            [(u - self.principal_px[0]) / self.focal_px,
             (v - self.principal_px[1]) / self.focal_px,
             np.ones_like(u)], axis=-1)
        d = d @ self.R  # camera -> world is R^T: row vectors times R
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def in_frame(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return (u >= 0) & (u <= self.width - 1) & (v >= 0) & (v <= self.height - 1)


class Controller(_Strict):
    """The pulse controller that triggers the cameras and reports the fire pulse."""

    driver: str = "pulsebox"
    url: str = "sim://"
    """pyserial URL or device: /dev/ttyACM0, socket://127.0.0.1:7001, loop://, sim://"""
    pulse_period_us: int = Field(default=1000, gt=0)
    pulse_width_us: int = Field(default=100, gt=0)
    """Width of a 0 bit; a 1 bit is twice as wide (fieldrig.pulsebox.train)."""

    @model_validator(mode="after")
    def _width_fits(self) -> Controller:
        if self.pulse_width_us * 4 > self.pulse_period_us:
            raise ValueError("pulse_width_us must be at most a quarter of pulse_period_us "
                             "(a 1 bit is twice as wide and needs a gap after it)")
        return self


class Led(_Strict):
    """The LED marker used to verify sync (paper III.A)."""

    position_m: Vec3
    flicker_hz: float = Field(default=1000.0, gt=0)
    on_check_fail: Literal["refuse", "warn"] = "refuse"
    """When the LED sync check fails (at arming, or while armed): ``refuse`` arming and
    the operator's fire; ``warn`` logs it and records it with the shot."""


class Station(_Strict):
    """A whole set-up: the charge, the cameras, the pulse controller, the LED."""

    name: str = "station"
    blast: Blast
    camera: list[Camera] = Field(min_length=1)
    controller: Controller = Field(default_factory=Controller)
    led: Led | None = None
    sim: dict[str, Any] = Field(default_factory=dict)
    """Settings for the simulated rig (see fieldrig.sim); ignored by real drivers."""

    @model_validator(mode="after")
    def _consistent(self) -> Station:
        names = [c.name for c in self.camera]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"duplicate camera name(s): {', '.join(duplicates)}")
        masters = [c.name for c in self.camera if c.role == "master"]
        if len(masters) != 1:
            raise ValueError(f"exactly one camera must have role = 'master', found {masters or 'none'}")
        for i, cam in enumerate(self.camera):
            u, v, z = cam.project(self.blast.center)
            if z <= 0:
                raise ValueError(f"camera[{i}] {cam.name!r}: the charge lies behind the camera "
                                 f"(depth {float(z):.2f} m)")
            if not cam.in_frame(u, v):
                raise ValueError(f"camera[{i}] {cam.name!r}: the charge projects to pixel "
                                 f"({float(u):.1f}, {float(v):.1f}), outside the "
                                 f"{cam.width}x{cam.height} frame")
        return self

    @property
    def cameras(self) -> dict[str, Camera]:
        return {c.name: c for c in self.camera}

    @property
    def master(self) -> Camera:
        return next(c for c in self.camera if c.role == "master")

    def to_toml_dict(self) -> dict[str, Any]:
        """The station as plain data (for TOML, JSON and HDF5 attributes)."""
        return self.model_dump(mode="json", exclude_none=True)


def _describe(error: ValidationError, data: dict[str, Any]) -> str:
    cameras = data.get("camera") if isinstance(data.get("camera"), list) else []
    lines = []
    for e in error.errors():
        parts: list[str] = []
        for key in e["loc"]:
            if isinstance(key, int) and parts:
                parts[-1] += f"[{key}]"
                entry = cameras[key] if parts[-1].startswith("camera[") and key < len(cameras) else None
                if isinstance(entry, dict) and "name" in entry:
                    parts[-1] += f" ({entry['name']!r})"
            else:
                parts.append(str(key))
        where = ".".join(parts) or "(top level)"
        message = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            message = "unknown key"
        elif e["type"] == "missing":
            message = "required key is missing"
        lines.append(f"{where}: {message}")
    return "; ".join(lines)


def parse_station(data: dict[str, Any], source: str = "<station>") -> Station:
    """Validate plain data (as read from TOML) into a :class:`Station`."""
    try:
        return Station.model_validate(data)
    except ValidationError as error:
        raise StationError(f"{source}: {_describe(error, data)}") from None


def load_station(path: str | Path) -> Station:
    """Read and validate a station TOML file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise StationError(f"{path}: cannot read station file: {error.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise StationError(f"{path}: not valid TOML: {error}") from None
    return parse_station(data, str(path))
