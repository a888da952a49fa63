"""What the live pipeline sees of a camera: three small parts, composed.

A camera adapter is not a base class with many hooks. It is one object per concern
(STYLE.md, ophyd-async): **acquire** logic (open, configure, start, stop),
**sync** logic (how the camera's clock is tied to the master: pulse train on
trigger-in, or a sync cable) and a **data** source that yields
:class:`fieldrig.events.Packet` with its :class:`~fieldrig.events.PacketStatus`,
timestamps in the camera's *local* clock. The pipeline converts them to the master
timeline before the bus, so the recorder, the extractor and the API never ask where
the data came from.

Adapters live in ``fieldrig.drivers`` and are found by entry point (group
``fieldrig.cameras``); the core never imports them. A factory is called as
``factory(camera, environment) -> CameraAdapter``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, Literal, Protocol, runtime_checkable

from pydantic import BaseModel, ConfigDict, Field

from fieldrig.errors import FieldrigError
from fieldrig.events import Packet
from fieldrig.station import Camera, Station

ENTRY_POINT_GROUP = "fieldrig.cameras"


class CameraError(FieldrigError):
    """A camera that cannot be used; the message names the camera and the reason."""


class DeviceNotFound(CameraError):
    """No device matches the station entry (unplugged, wrong serial, missing extra)."""


class CameraLost(CameraError):
    """A camera that was streaming stopped answering (unplugged, cable, power)."""


class CameraSettings(BaseModel):
    """Acquisition settings, from the station entry's ``options`` table.

    Each adapter maps these onto what its hardware has and names the ones it
    cannot honour; unknown keys are refused so that a typo is not silently ignored.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    biases: dict[str, int] = Field(default_factory=dict)
    """Sensor biases by the vendor's names (e.g. ``diff_on``, ``diff_off``, ``fo``)."""
    roi: tuple[int, int, int, int] | None = None
    """Region of interest ``(x0, y0, width, height)`` in pixels; None for the full sensor."""
    rate_limit_mev_s: float | None = Field(default=None, gt=0)
    """Event-rate controller limit in millions of events per second, where the hardware has one."""
    file: str | None = None
    """Recording to play (replay adapter)."""
    speed: float | None = Field(default=None, gt=0)
    """Playback pace: 1 is real time (sim and replay adapters)."""
    device: dict[str, Any] = Field(default_factory=dict)
    """Further device-specific settings passed through to the driver library."""


@runtime_checkable
class AcquireLogic(Protocol):
    """Bring the device up and down. Each step raises :class:`CameraError` naming the camera."""

    def open(self) -> None: ...
    def configure(self, settings: CameraSettings) -> None: ...
    def start(self) -> None: ...
    def stop(self) -> None: ...
    def close(self) -> None: ...


@runtime_checkable
class SyncLogic(Protocol):
    """How the camera's clock follows the master."""

    @property
    def mode(self) -> Literal["pulse", "cable", "master"]: ...
    def set_mode(self, mode: Literal["pulse", "cable", "master"]) -> None: ...


@runtime_checkable
class DataSource(Protocol):
    """Packets in the camera's local clock, in time order."""

    def read(self, timeout_s: float) -> Packet | None:
        """The next packet, or None when none came within ``timeout_s``.

        Raises :class:`CameraLost` when the device is gone, and returns packets
        until then; raises ``EOFError`` at the end of a finite source (replay).
        """
        ...


@dataclass
class CameraAdapter:
    """One camera as the pipeline drives it."""

    camera: Camera
    acquire: AcquireLogic
    sync: SyncLogic
    data: DataSource
    temperature_c: Callable[[], float | None] = field(default=lambda: None)
    """Device temperature where the hardware reports it."""


@dataclass
class AdapterEnvironment:
    """What a factory gets besides its station entry: the whole station and a shared space.

    ``shared`` lets adapters of one family share one object (the sim adapters share
    one simulated rig and its master clock); ``speed`` paces simulated and replayed
    sources (1 = real time).
    """

    station: Station
    speed: float = 1.0
    shared: dict[str, Any] = field(default_factory=dict)


class StaticSync:
    """Sync logic of a camera whose mode is set in software only (sim, replay)."""

    def __init__(self, mode: Literal["pulse", "cable", "master"]) -> None:
        self._mode = mode

    @property
    def mode(self) -> Literal["pulse", "cable", "master"]:
        return self._mode

    def set_mode(self, mode: Literal["pulse", "cable", "master"]) -> None:
        self._mode = mode


def sync_mode_of(camera: Camera) -> Literal["pulse", "cable", "master"]:
    """The sync mode a station entry asks for: the master's clock is the timeline. The
    daemon drives its own pulse box, so every source but the sync cable is its coded train."""
    if camera.role == "master":
        return "master"
    return "cable" if camera.sync == "cable" else "pulse"


def settings_of(camera: Camera) -> CameraSettings:
    """The station entry's ``options`` as :class:`CameraSettings`, errors naming the camera."""
    try:
        return CameraSettings.model_validate(camera.options)
    except ValueError as error:
        raise CameraError(f"camera {camera.name!r}: options: {error}") from None


AdapterFactory = Callable[[Camera, AdapterEnvironment], CameraAdapter]


def find_factory(driver: str, fallback: Mapping[str, AdapterFactory] | None = None) -> AdapterFactory:
    """The adapter factory registered for ``driver`` (entry point first, then ``fallback``)."""
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == driver:
            return ep.load()
    if fallback and driver in fallback:
        return fallback[driver]
    known = sorted({ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)} | set(fallback or {}))
    raise CameraError(f"no camera driver named {driver!r} (known: {', '.join(known) or 'none'})")


def build_adapters(station: Station, environment: AdapterEnvironment,
                   fallback: Mapping[str, AdapterFactory] | None = None) -> dict[str, CameraAdapter]:
    """One adapter per station camera, in station order."""
    return {cam.name: find_factory(cam.driver, fallback)(cam, environment) for cam in station.camera}
