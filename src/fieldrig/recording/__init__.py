"""HDF5 shot files: one per shot, SWMR while written, indexed by time.

``ShotWriter`` writes a shot from the daemon, the simulator or ``fieldrig convert``;
``ShotReader`` reads one, whole or still being written. docs/recording.md has the
layout; readers with plain h5py need ``import hdf5plugin`` for the filter.
"""

from fieldrig.recording.layout import (
    COMPRESSIONS,
    DEFAULT_COMPRESSION,
    FORMAT_NAME,
    FORMAT_VERSION,
    RecordingError,
)
from fieldrig.recording.reader import ShotReader
from fieldrig.recording.tree import read_tree, write_tree
from fieldrig.recording.writer import ShotWriter

__all__ = [
    "COMPRESSIONS",
    "DEFAULT_COMPRESSION",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "RecordingError",
    "ShotReader",
    "ShotWriter",
    "read_tree",
    "write_tree",
]
