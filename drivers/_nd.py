"""Shared code of the adapters built on neuromorphic-drivers (PyPI, no vendor SDK).

The library is an optional extra (``pip install 'fieldrig[cameras]'``) imported
only here, when a real camera is opened. Each family module (prophesee,
inivation) supplies the device names it drives and how :class:`CameraSettings`
map onto the library's configuration dataclasses; this module finds the device,
opens it, and turns its packets into :class:`fieldrig.events.Packet`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from fieldrig.events import (
    EVENT_DTYPE,
    TRIGGER_DTYPE,
    Packet,
    PacketStatus,
    empty_events,
    empty_triggers,
)
from fieldrig.live.adapters import (
    CameraAdapter,
    CameraError,
    CameraLost,
    CameraSettings,
    DeviceNotFound,
    StaticSync,
    sync_mode_of,
)
from fieldrig.station import Camera

ITERATOR_TIMEOUT_S = 0.05
INSTALL_HINT = "pip install 'fieldrig[cameras]' (neuromorphic-drivers)"


def import_nd(camera: Camera) -> Any:
    try:
        import neuromorphic_drivers
    except ImportError:
        raise DeviceNotFound(f"camera {camera.name!r} ({camera.driver}): neuromorphic-drivers is not "
                             f"installed; {INSTALL_HINT}") from None
    return neuromorphic_drivers


def _model(listed: Any) -> str:
    """``prophesee_evk4``, ``inivation_davis346``...: the library's name enum, lower case."""
    return str(getattr(listed.name, "name", listed.name)).lower()


def find_device(nd: Any, camera: Camera, names: tuple[str, ...]) -> Any:
    """The listed device for this station entry (by family and serial), or DeviceNotFound."""
    where = f"camera {camera.name!r} ({camera.driver})"
    try:
        listed = nd.list_devices()
    except Exception as error:  # the library reports USB failures as RuntimeError
        raise DeviceNotFound(f"{where}: cannot list USB devices: {error}") from None
    family = [d for d in listed if _model(d) in names]
    chosen = [d for d in family if camera.serial is None or d.serial == camera.serial]
    if not chosen:
        seen = ", ".join(f"{_model(d)} serial {d.serial}" for d in listed) or "none"
        wanted = f" with serial {camera.serial}" if camera.serial else ""
        raise DeviceNotFound(f"{where}: no {' or '.join(names)} device{wanted} is plugged in "
                             f"(devices seen: {seen})")
    if len(chosen) > 1:
        serials = [d.serial for d in chosen]
        raise DeviceNotFound(f"{where}: {len(chosen)} matching devices ({serials}); set serial in "
                             "the station file")
    device = chosen[0]
    if device.error:
        raise DeviceNotFound(f"{where}: device {device.serial}: {device.error}")
    return device


def to_events(polarity: np.ndarray | None) -> np.ndarray:
    """The library's polarity events (t, x, y, on) as fieldrig's CD events."""
    if polarity is None or len(polarity) == 0:
        return empty_events()
    out = np.empty(len(polarity), EVENT_DTYPE)
    out["x"] = polarity["x"]
    out["y"] = polarity["y"]
    out["t"] = polarity["t"]
    names = polarity.dtype.names or ()
    on = polarity["on"] if "on" in names else polarity["polarity"] if "polarity" in names else polarity["p"]
    out["p"] = np.asarray(on).astype(np.int16)
    return out


def to_triggers(triggers: np.ndarray | None) -> np.ndarray:
    """The library's trigger events as fieldrig's trigger edges (pulse markers dropped)."""
    if triggers is None or len(triggers) == 0:
        return empty_triggers()
    names = triggers.dtype.names or ()
    edge = (triggers["rising"].astype(np.int16) if "rising" in names
            else np.asarray(triggers["polarity"] if "polarity" in names else triggers["p"]).astype(np.int16))
    keep = edge <= 1  # DAVIS346 reports 2 for a pulse marker besides the edges
    out = np.empty(int(keep.sum()), TRIGGER_DTYPE)
    out["t"] = triggers["t"][keep]
    out["p"] = edge[keep]
    out["id"] = triggers["id"][keep] if "id" in names else 0
    return out


def to_packet(camera: str, status: Any, packet: Any, temperature_c: float | None) -> Packet:
    """One library packet as a fieldrig packet; ``dropped`` is the ring's count of lost USB packets."""
    events = to_events(getattr(packet, "polarity_events", None))
    triggers = to_triggers(getattr(packet, "trigger_events", None))
    ring = getattr(status, "ring", None)
    dropped = int(getattr(ring, "dropped_packets", 0) or 0)
    backlog = int(getattr(ring, "backlog", 0) or 0)
    times = [a["t"] for a in (events, triggers) if len(a)]
    t_start = int(min(t[0] for t in times)) if times else int(getattr(ring, "current_t", 0) or 0)
    current = int(getattr(ring, "current_t", 0) or 0)
    t_end = max([int(t[-1]) + 1 for t in times] + [current, t_start])
    return Packet(camera, events, triggers, t_start, t_end,
                  PacketStatus(backlog=backlog, dropped=dropped, temperature_c=temperature_c))


class NdCamera:
    """Acquire logic and data source of one neuromorphic-drivers device."""

    def __init__(self, camera: Camera, names: tuple[str, ...],
                 configuration: Callable[[Any, Camera, CameraSettings, str], Any]) -> None:
        self.camera = camera
        self.names = names
        self._configuration = configuration
        self._config: Any = None
        self._device: Any = None
        self._iterator: Any = None
        self.sync = StaticSync(sync_mode_of(camera))
        self._temperature: float | None = None

    @property
    def where(self) -> str:
        return f"camera {self.camera.name!r} ({self.camera.driver})"

    def open(self) -> None:
        nd = import_nd(self.camera)
        find_device(nd, self.camera, self.names)

    def configure(self, settings: CameraSettings) -> None:
        nd = import_nd(self.camera)
        self._config = self._configuration(nd, self.camera, settings, self.sync.mode)
        if self._device is not None:
            self._device.update_configuration(self._config)

    def start(self) -> None:
        nd = import_nd(self.camera)
        if self._config is None:
            raise CameraError(f"{self.where}: start before configure")
        try:
            self._device = nd.open(configuration=self._config, iterator_timeout=ITERATOR_TIMEOUT_S,
                                   serial=self.camera.serial)
        except Exception as error:
            raise DeviceNotFound(f"{self.where}: cannot open: {error}") from None
        self._iterator = iter(self._device)

    def stop(self) -> None:
        self.close()

    def close(self) -> None:
        device, self._device, self._iterator = self._device, None, None
        if device is not None:
            device.close()

    def temperature_c(self) -> float | None:
        return self._temperature

    def read(self, timeout_s: float) -> Packet | None:
        if self._iterator is None:
            raise CameraError(f"{self.where}: read before start")
        try:
            status, packet = next(self._iterator)
        except StopIteration:
            raise CameraLost(f"{self.where}: device stream ended") from None
        except Exception as error:  # USB errors surface here when the cable is pulled
            raise CameraLost(f"{self.where}: {error}") from None
        if packet is None:
            return None
        if hasattr(self._device, "temperature_celsius"):
            try:
                self._temperature = float(self._device.temperature_celsius())
            except Exception:  # not every model has the sensor (DAVIS346 reports it in IMU samples)
                self._temperature = None
        return to_packet(self.camera.name, status, packet, self._temperature)

    def adapter(self) -> CameraAdapter:
        return CameraAdapter(self.camera, self, self.sync, self, self.temperature_c)


def check_biases(camera: Camera, given: dict[str, int], defaults: Any) -> dict[str, int]:
    """The biases, refusing names the model does not have (listing those it has)."""
    known = [f for f in vars(defaults)]
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise CameraError(f"camera {camera.name!r} ({camera.driver}): unknown bias(es) {unknown}; "
                          f"this model has {known}")
    return given
