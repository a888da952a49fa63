"""Hardware adapters: one module per camera family and one for the pulse controller.

Vendor libraries are optional extras, imported only inside their adapter.
Camera adapters are found by entry point (group ``fieldrig.cameras``);
:data:`CAMERA_ADAPTERS` is the fallback for an install whose entry points are not
registered (a source tree run without ``pip install -e``).
"""

from __future__ import annotations

import importlib
from typing import Any

CAMERA_ADAPTERS = {
    "sim": "fieldrig.drivers.sim:sim_camera",
    "replay": "fieldrig.drivers.replay:replay_camera",
    "prophesee": "fieldrig.drivers.prophesee:prophesee_camera",
    "inivation": "fieldrig.drivers.inivation:inivation_camera",
}


def camera_adapters() -> dict[str, Any]:
    """Factories by driver name, imported on first use (vendor extras stay optional)."""

    def lazy(target: str) -> Any:
        module, attr = target.split(":")

        def factory(*args: Any, **kwargs: Any) -> Any:
            return getattr(importlib.import_module(module), attr)(*args, **kwargs)

        return factory

    return {name: lazy(target) for name, target in CAMERA_ADAPTERS.items()}
