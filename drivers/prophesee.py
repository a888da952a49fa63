"""Prophesee EVK4 and EVK3 HD through neuromorphic-drivers (no Metavision SDK).

Station options: ``biases`` (the model's bias names: ``diff_on``, ``diff_off``,
``fo``...), ``roi = [x0, y0, width, height]`` (row and column masks), and
``rate_limit_mev_s`` (the event-rate controller; reference period 1 ms). Sync:
trigger-in is always enabled (the pulse train); with ``sync = "cable"`` the EVK4
master drives its clock out and slaves take it in.
"""

from __future__ import annotations

from typing import Any

from fieldrig.drivers._nd import NdCamera, check_biases
from fieldrig.live.adapters import AdapterEnvironment, CameraAdapter, CameraError, CameraSettings
from fieldrig.station import Camera

DEVICE_NAMES = ("prophesee_evk4", "prophesee_evk3_hd")
RATE_PERIOD_US = 1000


def configuration(nd: Any, camera: Camera, settings: CameraSettings, sync_mode: str) -> Any:
    """The EVK4 configuration for ``settings`` (``device.model = "evk3_hd"`` for the EVK3 HD)."""
    model = str(settings.device.get("model", "evk4"))
    unknown = sorted(set(settings.device) - {"model"})
    if unknown:
        raise CameraError(f"camera {camera.name!r} (prophesee): unknown device option(s) {unknown}")
    if model not in ("evk4", "evk3_hd"):
        raise CameraError(f"camera {camera.name!r} (prophesee): device.model must be evk4 or evk3_hd, "
                          f"not {model!r}")
    family = nd.prophesee_evk4 if model == "evk4" else nd.prophesee_evk3_hd
    biases = family.Biases(**check_biases(camera, settings.biases, family.Biases()))
    fields: dict[str, Any] = {"biases": biases}
    if settings.roi is not None:
        x0, y0, width, height = settings.roi
        if x0 < 0 or y0 < 0 or width <= 0 or height <= 0 or x0 + width > camera.width \
                or y0 + height > camera.height:
            raise CameraError(f"camera {camera.name!r} (prophesee): roi {list(settings.roi)} does not "
                              f"fit the {camera.width}x{camera.height} sensor")
        # Every row and column masked, then the ROI's opened (a pixel is masked if its row or column is).
        mask = nd.RowColumnMask(width=camera.width, height=camera.height, set=True)
        mask.clear_rectangle(x0, y0, width, height)
        fields.update(x_mask=mask.x_mask(), y_mask=mask.y_mask(), mask_intersection_only=False)
    if settings.rate_limit_mev_s is not None:
        per_period = int(settings.rate_limit_mev_s * RATE_PERIOD_US)
        fields["rate_limiter"] = family.RateLimiter(reference_period_us=RATE_PERIOD_US,
                                                    maximum_events_per_period=per_period)
    if model == "evk4":
        fields["enable_external_trigger"] = True
        if sync_mode == "cable":
            fields["clock"] = family.Clock.EXTERNAL
        elif sync_mode == "master" and camera.sync == "cable":
            fields["clock"] = family.Clock.INTERNAL_WITH_OUTPUT_ENABLED
    elif sync_mode == "cable":
        raise CameraError(f"camera {camera.name!r} (prophesee): the EVK3 HD has no sync cable "
                          "input here; use sync = \"pulse\"")
    return family.Configuration(**fields)


def prophesee_camera(camera: Camera, environment: AdapterEnvironment) -> CameraAdapter:
    """Factory of the ``prophesee`` driver (entry point ``fieldrig.cameras``)."""
    return NdCamera(camera, DEVICE_NAMES, configuration).adapter()
