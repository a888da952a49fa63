"""iniVation DAVIS346 and DVXplorer through neuromorphic-drivers.

Station options: ``biases`` (the model's names), ``roi`` (DAVIS346: its region
of interest), ``device.model`` (``davis346``, the default, or ``dvxplorer``).
Neither has an event-rate controller here: ``rate_limit_mev_s`` is refused.
"""

from __future__ import annotations

from typing import Any

from fieldrig.drivers._nd import NdCamera, check_biases
from fieldrig.live.adapters import AdapterEnvironment, CameraAdapter, CameraError, CameraSettings
from fieldrig.station import Camera

DEVICE_NAMES = ("inivation_davis346", "inivation_dvxplorer")


def configuration(nd: Any, camera: Camera, settings: CameraSettings, sync_mode: str) -> Any:
    where = f"camera {camera.name!r} (inivation)"
    model = str(settings.device.get("model", "davis346"))
    unknown = sorted(set(settings.device) - {"model"})
    if unknown:
        raise CameraError(f"{where}: unknown device option(s) {unknown}")
    if model not in ("davis346", "dvxplorer"):
        raise CameraError(f"{where}: device.model must be davis346 or dvxplorer, not {model!r}")
    if settings.rate_limit_mev_s is not None:
        raise CameraError(f"{where}: no event-rate controller on the {model}; remove rate_limit_mev_s")
    if sync_mode == "cable":
        raise CameraError(f"{where}: sync cable not supported by this adapter; use sync = \"pulse\"")
    family = nd.inivation_davis346 if model == "davis346" else nd.inivation_dvxplorer
    fields: dict[str, Any] = {"biases": family.Biases(**check_biases(camera, settings.biases,
                                                                      family.Biases()))}
    if settings.roi is not None:
        if model != "davis346":
            raise CameraError(f"{where}: roi is supported on the davis346 only")
        x0, y0, width, height = settings.roi
        if x0 < 0 or y0 < 0 or width <= 0 or height <= 0 or x0 + width > camera.width \
                or y0 + height > camera.height:
            raise CameraError(f"{where}: roi {list(settings.roi)} does not fit the "
                              f"{camera.width}x{camera.height} sensor")
        fields["region_of_interest"] = family.RegionOfInterest(left=x0, top=y0, width=width,
                                                               height=height)
    return family.Configuration(**fields)


def inivation_camera(camera: Camera, environment: AdapterEnvironment) -> CameraAdapter:
    """Factory of the ``inivation`` driver (entry point ``fieldrig.cameras``)."""
    return NdCamera(camera, DEVICE_NAMES, configuration).adapter()
