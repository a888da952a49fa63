"""The recording's error, in a module of its own: the superblock check that every command
runs on a shot file first imports nothing else (no numpy, no HDF5)."""

from __future__ import annotations

from fieldrig.errors import FieldrigError


class RecordingError(FieldrigError):
    """A shot file that cannot be written or read; the message names the file and camera."""
