"""The shot file layout: names, dtypes and filters shared by the writer and the reader.

docs/recording.md describes every group, dataset and attribute; keep the two in step.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import hdf5plugin
import numpy as np

from fieldrig.recording.errors import RecordingError

FORMAT_NAME = "fieldrig-shot"
FORMAT_VERSION = 1
"""Bumped when a reader of the previous version could misread a file."""

CAMERAS_GROUP = "cameras"
TRUTH_GROUP = "truth"
STATE_DATASET = "state"
"""Mutable values, rewritten in place on every flush (an SWMR writer cannot add attributes)."""

INDEX_DTYPE = np.dtype([("t", "<i8"), ("offset", "<i8")])
"""One row per index step: bin start (us, master timeline) and the offset of the first
event at or after it."""

CLOCK_JSON_BYTES = 1024
"""Room for a ClockModel as JSON (about 150 bytes today)."""

SHOT_STATE_DTYPE = np.dtype([("fire_time_us", "<i8"), ("complete", "u1"), ("flushed_unix", "<f8")])
CAMERA_STATE_DTYPE = np.dtype([
    ("received", "<i8"), ("written", "<i8"), ("dropped", "<i8"),
    ("clock", f"S{CLOCK_JSON_BYTES}"),
])

NO_FIRE_TIME = np.iinfo(np.int64).min
"""``fire_time_us`` before the fire pulse is known."""

DEFAULT_INDEX_STEP_US = 1000
DEFAULT_CHUNK_EVENTS = 65536
"""Events per HDF5 chunk: 896 KiB uncompressed, fits h5py's default 1 MiB chunk cache."""
WRITE_BATCH_CHUNKS = 8
"""Chunks the writer buffers per camera before one HDF5 write when HDF5 runs the filter:
each write call costs about as much as compressing a chunk, so batching them doubles the rate."""
MAX_CHUNKS_IN_FLIGHT = 8
"""Chunks per camera the writer lets wait for its compression threads before an append
waits for the oldest (docs/adr/0005): about 8 MiB of events and their compressed copy."""
BITSHUFFLE_BLOCK_EVENTS = 2048
"""Bitshuffle block: 2048 events (28 KiB) stay in cache while they are transposed."""
TRIGGER_CHUNK = 4096
INDEX_CHUNK = 4096


def io_reason(error: Exception) -> str:
    """One line for an I/O error: HDF5's own messages run over several lines."""
    if isinstance(error, OSError) and error.errno:
        return f"{os.strerror(error.errno)} (errno {error.errno})"
    text = str(error.args[0] if isinstance(error, KeyError) and error.args else error).strip()
    return text.splitlines()[0] if text else type(error).__name__


COMPRESSIONS: dict[str, Callable[[], dict[str, Any]]] = {
    "none": lambda: {},
    "gzip-4": lambda: {"compression": "gzip", "compression_opts": 4},
    "lz4": lambda: dict(hdf5plugin.LZ4()),
    "zstd-3": lambda: dict(hdf5plugin.Zstd(clevel=3)),
    "blosc-lz4-shuffle": lambda: dict(hdf5plugin.Blosc("lz4", 5, hdf5plugin.Blosc.SHUFFLE)),
    "blosc-zstd-shuffle": lambda: dict(hdf5plugin.Blosc("zstd", 1, hdf5plugin.Blosc.SHUFFLE)),
    "bitshuffle-lz4": lambda: dict(hdf5plugin.Bitshuffle(nelems=BITSHUFFLE_BLOCK_EVENTS,
                                                         cname="lz4")),
}
"""Filters a shot can be written with; docs/adr/0002-recording-compression.md picks one."""

DEFAULT_COMPRESSION = "bitshuffle-lz4"
DIRECT_COMPRESSION = "bitshuffle-lz4"
"""The filter the writer applies itself, off HDF5's lock (docs/adr/0005); HDF5 runs the others."""


CHECKSUMS: dict[str, Any] = {"fletcher32": True}
"""Every chunked dataset carries HDF5's Fletcher32 checksum per chunk (docs/adr/0009):
HDF5 checks it on every read, so a damaged chunk is an error, never different data."""


def filter_options(compression: str) -> dict[str, Any]:
    """``create_dataset`` keyword arguments for a compression name from :data:`COMPRESSIONS`,
    checksums included."""
    try:
        return {**COMPRESSIONS[compression](), **CHECKSUMS}
    except KeyError:
        raise RecordingError(f"unknown compression {compression!r}; "
                             f"choose from {', '.join(COMPRESSIONS)}") from None
