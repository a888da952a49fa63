"""HDF5 shot files: one per shot, SWMR while written, indexed by time.

``ShotWriter`` writes a shot from the daemon, the simulator or ``fieldrig convert``;
``ShotReader`` reads one, whole or still being written; ``recover`` makes one whose
writer died readable by any HDF5 reader. docs/recording.md has the layout; readers
with plain h5py need ``import hdf5plugin`` for the filter.

Names are imported on first use, so that ``fieldrig.recording.superblock`` (the check
every command runs on a shot file first) loads without the writer's numba kernels.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fieldrig.recording.layout import (
        COMPRESSIONS,
        DEFAULT_COMPRESSION,
        FORMAT_NAME,
        FORMAT_VERSION,
        RecordingError,
    )
    from fieldrig.recording.reader import ShotReader
    from fieldrig.recording.recovery import recover
    from fieldrig.recording.tree import read_tree, write_tree
    from fieldrig.recording.writer import ShotWriter

_HOMES = {
    "COMPRESSIONS": "layout",
    "DEFAULT_COMPRESSION": "layout",
    "FORMAT_NAME": "layout",
    "FORMAT_VERSION": "layout",
    "RecordingError": "layout",
    "ShotReader": "reader",
    "ShotWriter": "writer",
    "read_tree": "tree",
    "write_tree": "tree",
    "recover": "recovery",
}

__all__ = [
    "COMPRESSIONS",
    "DEFAULT_COMPRESSION",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "RecordingError",
    "ShotReader",
    "ShotWriter",
    "read_tree",
    "recover",
    "write_tree",
]


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{home}"), name)
