"""The station model: the one description of a set-up (DESIGN.md, "Station file").

Operators write a TOML file per set-up; :func:`load_station` turns it into a
:class:`Station` that every other part of fieldrig uses. Validation errors name the
file, the key and the problem.

Camera model: ``X_cam = rotation @ (X_world - position_m)``; camera axes x right,
y down, z forward; ``u = focal_px * X/Z + cx``, ``v = focal_px * Y/Z + cy``.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from fieldrig.errors import FieldrigError

MAX_STATION_BYTES = 1 << 20
"""A station file is a few kilobytes; a bigger one is refused before it is parsed."""
MAX_NESTING = 8
"""Deepest table or array in ``options`` and ``sim`` (a driver setting is a few levels)."""
MAX_SENSOR_PX = 4096
"""Largest sensor side: event sensors are at most 1280x720 today, and the EVT formats
address 11-bit columns and rows (2048)."""
MAX_DISTANCE_M = 10_000.0
"""Largest world coordinate: a test range is kilometres, not more."""
ORTHONORMAL_TOLERANCE = 1e-3
"""Largest |R R^T - I| entry accepted; calibration tools print rotations to ~4 digits."""
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
"""Names of stations, cameras and drivers: safe as an HDF5 group, a file name and a URL
part (no '/', no NUL, not '.' or '..')."""


def _safe_name(value: str) -> str:
    if not re.fullmatch(NAME_PATTERN, value):
        raise ValueError(f"{_shown(value)} is not a safe name: 1-64 letters, digits, '_', '.' "
                         "or '-', starting with a letter or digit")
    return value


def _printable(value: str) -> str:
    if not value.isprintable():
        raise ValueError(f"{_shown(value)} holds control characters")
    return value


Name = Annotated[str, AfterValidator(_safe_name)]
Text = Annotated[str, Field(max_length=256), AfterValidator(_printable)]
Coordinate = Annotated[float, Field(ge=-MAX_DISTANCE_M, le=MAX_DISTANCE_M)]
Vec3 = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
Pixel = Annotated[float, Field(ge=0, le=MAX_SENSOR_PX)]
Vec2 = Annotated[list[Pixel], Field(min_length=2, max_length=2)]
RotationEntry = Annotated[float, Field(ge=-1 - ORTHONORMAL_TOLERANCE, le=1 + ORTHONORMAL_TOLERANCE)]


class KeyProblem(ValueError):
    """A model validator's complaint about one key below the model (``loc`` relative to it)."""

    def __init__(self, loc: tuple[str | int, ...], message: str) -> None:
        super().__init__(message)
        self.loc = loc


def _shown(value: Any, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _plain_data(value: Any, loc: tuple[str | int, ...] = (), depth: int = 0) -> None:
    """Check free-form tables (driver options, sim settings): bounded nesting, finite
    numbers, strings without control characters."""
    if depth > MAX_NESTING:
        raise KeyProblem(loc, f"nested deeper than {MAX_NESTING} levels")
    if isinstance(value, dict):
        for key, item in value.items():
            _plain_data(item, (*loc, key), depth + 1)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _plain_data(item, (*loc, i), depth + 1)
    elif isinstance(value, float) and not math.isfinite(value):
        raise KeyProblem(loc, f"{value} is not a finite number")
    elif isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 1 << 63:
        raise KeyProblem(loc, "integer out of range (beyond 64 bits)")
    elif isinstance(value, str) and not value.isprintable():
        raise KeyProblem(loc, f"{_shown(value)} holds control characters")


def _checked_table(value: dict[str, Any]) -> dict[str, Any]:
    _plain_data(value)
    return value


FreeTable = Annotated[dict[str, Any], AfterValidator(_checked_table)]


class StationError(FieldrigError, ValueError):
    """A station file that cannot be used; the message names the file and the key."""


class _Strict(BaseModel):
    # Strict: a TOML boolean is not a number, nor a number a string; every float finite.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class Blast(_Strict):
    """The charge."""

    center_m: Vec3
    """Charge position in the world frame, metres."""
    charge_kg: float | None = Field(default=None, gt=0, le=100_000)
    """Nominal TNT equivalent, when known."""
    ground_z_m: float = Field(default=0.0, ge=-MAX_DISTANCE_M, le=MAX_DISTANCE_M)
    """Height of the ground plane (world z is up); the front is seen only above it."""

    @property
    def center(self) -> np.ndarray:
        return np.asarray(self.center_m, dtype=float)


class Camera(_Strict):
    """One event camera: identity, driver and calibration."""

    name: Name
    """Unique; used in files, the API and output."""
    role: Literal["master", "slave"]
    """The master's clock is the shot's timeline."""
    driver: Name
    """Adapter name: sim, replay, prophesee, inivation, ..."""
    width: int = Field(ge=1, le=MAX_SENSOR_PX)
    height: int = Field(ge=1, le=MAX_SENSOR_PX)
    focal_px: float = Field(gt=0, le=100_000)
    principal_px: Vec2
    """Within the sensor: 0 <= cx <= width, 0 <= cy <= height."""
    position_m: Vec3
    """Optical centre in the world frame."""
    rotation: Annotated[list[Annotated[list[RotationEntry], Field(min_length=3, max_length=3)]],
                        Field(min_length=3, max_length=3)]
    """World -> camera rotation matrix."""
    serial: Text | None = None
    """Device serial number, to pick one of several plugged-in cameras."""
    sync: Literal["auto", "pulse", "plain", "cable", "flash"] = "auto"
    """How the clock is tied to the master (docs/sync.md): ``pulse``, the pulse box's coded
    train on trigger-in; ``plain``, a periodic train without a code; ``cable``, the
    vendor's sync cable (timestamps already common); ``flash``, the firelight onset;
    ``auto``, the best the recording supports (the daemon's own box sends ``pulse``)."""
    trigger_channel: int = Field(default=0, ge=0, le=15)
    """Trigger-in channel that carries the controller's pulse train."""
    options: FreeTable = Field(default_factory=dict)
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

    @model_validator(mode="after")
    def _principal_on_sensor(self) -> Camera:
        for axis, size, key in ((0, self.width, "width"), (1, self.height, "height")):
            if self.principal_px[axis] > size:
                raise KeyProblem(("principal_px", axis),
                                 f"{self.principal_px[axis]:g} lies beyond the sensor's "
                                 f"{key} ({size} px)")
        return self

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

    driver: Name = "pulsebox"
    url: Text = "sim://"
    """pyserial URL or device: /dev/ttyACM0, socket://127.0.0.1:7001, loop://, sim://"""
    pulse_period_us: int = Field(default=1000, ge=10, le=10_000_000)
    pulse_width_us: int = Field(default=100, ge=1, le=2_500_000)
    """Width of a 0 bit; a 1 bit is twice as wide (fieldrig.pulsebox.train)."""

    @model_validator(mode="after")
    def _width_fits(self) -> Controller:
        if self.pulse_width_us * 4 > self.pulse_period_us:
            raise KeyProblem(("pulse_width_us",),
                             "must be at most a quarter of pulse_period_us "
                             "(a 1 bit is twice as wide and needs a gap after it)")
        return self


class Led(_Strict):
    """The LED marker used to verify sync (paper III.A)."""

    position_m: Vec3
    flicker_hz: float = Field(default=1000.0, ge=1, le=100_000)
    on_check_fail: Literal["refuse", "warn"] = "refuse"
    """When the LED sync check fails (at arming, or while armed): ``refuse`` arming and
    the operator's fire; ``warn`` logs it and records it with the shot."""


class Station(_Strict):
    """A whole set-up: the charge, the cameras, the pulse controller, the LED."""

    name: Name = "station"
    blast: Blast
    camera: list[Camera] = Field(min_length=1, max_length=64)
    controller: Controller = Field(default_factory=Controller)
    led: Led | None = None
    sim: FreeTable = Field(default_factory=dict)
    """Settings for the simulated rig (see fieldrig.sim); ignored by real drivers."""

    @model_validator(mode="after")
    def _consistent(self) -> Station:
        names = [c.name for c in self.camera]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise KeyProblem(("camera", i, "name"), f"duplicate camera name {name!r}")
        masters = [c.name for c in self.camera if c.role == "master"]
        if len(masters) != 1:
            raise KeyProblem(("camera",), "exactly one camera must have role = 'master', "
                                          f"found {masters or 'none'}")
        for i, cam in enumerate(self.camera):
            u, v, z = cam.project(self.blast.center)
            if z <= 0:
                raise KeyProblem(("camera", i, "position_m"),
                                 f"the charge lies behind the camera (depth {float(z):.2f} m)")
            if not cam.in_frame(u, v):
                raise KeyProblem(("camera", i, "rotation"),
                                 f"the charge projects to pixel ({float(u):.1f}, {float(v):.1f}), "
                                 f"outside the {cam.width}x{cam.height} frame")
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


MAX_ERRORS_SHOWN = 5
"""A file wrong everywhere gets its first few problems named, and the count of the rest."""


def key_path(loc: tuple[str | int, ...] | list[str | int]) -> str:
    """``("camera", 0, "principal_px", 1)`` -> ``camera[0].principal_px[1]``."""
    text = ""
    for key in loc:
        text += f"[{key}]" if isinstance(key, int) else f".{key}" if text else str(key)
    return text or "(top level)"


def describe_validation(error: ValidationError, prefix: tuple[str | int, ...] = (),
                        note: Callable[[tuple[str | int, ...]], str] | None = None) -> str:
    """Every problem of a validation error as ``key.path[i]: what is wrong``, on one line."""
    lines = []
    for e in error.errors():
        loc = (*prefix, *e["loc"])
        problem = e.get("ctx", {}).get("error")
        if isinstance(problem, KeyProblem):
            loc = (*loc, *problem.loc)
        message = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            message = "unknown key"
        elif e["type"] == "missing":
            message = "required key is missing"
        elif e["type"] != "value_error":
            message += f" (got {_shown(e['input'])})"
        lines.append(f"{key_path(loc)}: {message}{note(loc) if note else ''}")
    if len(lines) > MAX_ERRORS_SHOWN:
        lines[MAX_ERRORS_SHOWN:] = [f"and {len(lines) - MAX_ERRORS_SHOWN} more problems"]
    return "; ".join(lines)


def _camera_note(data: Any) -> Callable[[tuple[str | int, ...]], str]:
    cameras = data.get("camera") if isinstance(data, dict) else None

    def note(loc: tuple[str | int, ...]) -> str:
        if len(loc) >= 2 and loc[0] == "camera" and isinstance(loc[1], int) \
                and isinstance(cameras, list) and loc[1] < len(cameras):
            entry = cameras[loc[1]]
            if isinstance(entry, dict) and isinstance(entry.get("name"), str):
                return f" (camera {_shown(entry['name'])})"
        return ""

    return note


def parse_station(data: dict[str, Any], source: str = "<station>") -> Station:
    """Validate plain data (as read from TOML) into a :class:`Station`."""
    try:
        return Station.model_validate(data)
    except ValidationError as error:
        raise StationError(f"{source}: {describe_validation(error, note=_camera_note(data))}") \
            from None
    except RecursionError:
        raise StationError(f"{source}: nested too deeply") from None


def load_station(path: str | Path) -> Station:
    """Read and validate a station TOML file."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_STATION_BYTES + 1)
    except OSError as error:
        raise StationError(f"{path}: cannot read station file: {error.strerror}") from None
    if len(raw) > MAX_STATION_BYTES:
        raise StationError(f"{path}: larger than {MAX_STATION_BYTES} bytes: not a station file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise StationError(f"{path}: byte offset {error.start}: not UTF-8 text") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise StationError(f"{path}: not valid TOML: {error}") from None
    except RecursionError:
        raise StationError(f"{path}: not valid TOML: nested too deeply") from None
    except ValueError as error:  # e.g. an integer of more digits than Python converts
        raise StationError(f"{path}: not valid TOML: {error}") from None
    return parse_station(data, str(path))
