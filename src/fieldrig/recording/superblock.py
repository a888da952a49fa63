"""The HDF5 superblock, read and patched without HDF5: truncation and the write flags.

Two things about a shot file are known from its first bytes before HDF5 opens it:

- whether it is **truncated**: the superblock records the end-of-file address; a file
  shorter than that lost its tail (an SWMR reader opening such a file retries its
  metadata reads for minutes, so the reader checks this first);
- whether a writer **had it open** (the file consistency flags of superblock version
  2 and 3): set while written, left set by a writer that was killed. Plain h5py
  refuses such a file; :func:`clear_write_flags` clears them as ``h5clear -s`` does
  (flags to 0, the superblock's Jenkins lookup3 checksum recomputed).

Layout (HDF5 file format specification, "Superblock"): signature at offset 0, 512,
1024, ... (a user block may precede it); versions 0 and 1 have no checksum and keep
the flags in a field HDF5 does not use for SWMR.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

from fieldrig.recording.errors import RecordingError

SIGNATURE = b"\x89HDF\r\n\x1a\n"
WRITE_ACCESS = 0x01
"""Superblock v3 flag: a writer has the file open."""
SWMR_WRITE_ACCESS = 0x04
"""Superblock v3 flag: that writer is in SWMR mode."""
_FLAGS_OFFSET = 11
"""Offset of the consistency flags byte in a version 2 or 3 superblock."""


@dataclass(frozen=True)
class Superblock:
    path: Path
    offset: int
    """Where the superblock starts (0 unless the file has a user block)."""
    version: int
    flags: int
    """File consistency flags (versions 2 and 3; 0 for older versions)."""
    eof_address: int
    """End of file the superblock records, relative to the base address."""
    base_address: int
    file_bytes: int
    """The file's size on disk when the superblock was read."""

    @property
    def open_for_write(self) -> bool:
        """A writer has the file open, or was killed before closing it."""
        return bool(self.flags & (WRITE_ACCESS | SWMR_WRITE_ACCESS))

    @property
    def expected_bytes(self) -> int:
        return self.base_address + self.eof_address

    def truncation(self) -> str | None:
        """What is missing when the file is shorter than its superblock says; else None."""
        missing = self.expected_bytes - self.file_bytes
        if missing <= 0:
            return None
        return (f"truncated: {self.file_bytes:,} bytes of the {self.expected_bytes:,} its "
                f"superblock records; the last {missing:,} bytes "
                f"({100 * missing / self.expected_bytes:.1f} %) are missing")


def lookup3(data: bytes, initval: int = 0) -> int:
    """Bob Jenkins' lookup3 ``hashlittle``, the checksum of HDF5's metadata."""
    mask = 0xFFFFFFFF

    def rot(x: int, k: int) -> int:
        return ((x << k) | (x >> (32 - k))) & mask

    length = len(data)
    a = b = c = (0xDEADBEEF + length + initval) & mask
    i = 0
    while length > 12:
        x, y, z = struct.unpack_from("<III", data, i)
        a, b, c = (a + x) & mask, (b + y) & mask, (c + z) & mask
        a = ((a - c) & mask) ^ rot(c, 4)
        c = (c + b) & mask
        b = ((b - a) & mask) ^ rot(a, 6)
        a = (a + c) & mask
        c = ((c - b) & mask) ^ rot(b, 8)
        b = (b + a) & mask
        a = ((a - c) & mask) ^ rot(c, 16)
        c = (c + b) & mask
        b = ((b - a) & mask) ^ rot(a, 19)
        a = (a + c) & mask
        c = ((c - b) & mask) ^ rot(b, 4)
        b = (b + a) & mask
        i += 12
        length -= 12
    if length == 0:
        return c
    x, y, z = struct.unpack("<III", data[i:] + bytes(12 - length))
    a, b, c = (a + x) & mask, (b + y) & mask, (c + z) & mask
    c = ((c ^ b) - rot(b, 14)) & mask
    a = ((a ^ c) - rot(c, 11)) & mask
    b = ((b ^ a) - rot(a, 25)) & mask
    c = ((c ^ b) - rot(b, 16)) & mask
    a = ((a ^ c) - rot(c, 4)) & mask
    b = ((b ^ a) - rot(a, 14)) & mask
    c = ((c ^ b) - rot(b, 24)) & mask
    return c


def _find(f, size: int, path: Path) -> tuple[int, bytes]:
    offset = 0
    while offset + len(SIGNATURE) <= size:
        f.seek(offset)
        head = f.read(96)
        if head.startswith(SIGNATURE):
            return offset, head
        offset = 512 if offset == 0 else offset * 2
    raise RecordingError(f"{path}: not an HDF5 file (no superblock signature), so not a "
                         "fieldrig shot")


def read_superblock(path: str | Path) -> Superblock:
    """The superblock of ``path``; RecordingError naming the file if there is none."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            # The size after the superblock: a file being written only grows, so a
            # superblock read first never records more than the size read after it.
            offset, head = _find(f, os.fstat(f.fileno()).st_size, path)
            size = os.fstat(f.fileno()).st_size
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except OSError as error:
        raise RecordingError(f"{path}: cannot read: {error.strerror or error}") from None
    version = head[8]
    if version in (2, 3):
        size_offsets = head[9]
        fmt = {4: "<I", 8: "<Q"}.get(size_offsets)
        need = 12 + 4 * size_offsets + 4
        if fmt is None or len(head) < need:
            raise RecordingError(f"{path}: superblock at byte {offset} is damaged "
                                 f"(offset size {size_offsets})")
        stored = struct.unpack_from("<I", head, need - 4)[0]
        if lookup3(head[:need - 4]) != stored:
            raise RecordingError(f"{path}: superblock at byte {offset} is damaged "
                                 "(checksum mismatch)")
        base, _extension, eof = (struct.unpack_from(fmt, head, 12 + k * size_offsets)[0]
                                 for k in range(3))
        return Superblock(path, offset, version, head[_FLAGS_OFFSET], eof, base, size)
    if version in (0, 1):
        size_offsets = head[13]
        fmt = {4: "<I", 8: "<Q"}.get(size_offsets)
        start = 24 + (4 if version == 1 else 0)
        if fmt is None or len(head) < start + 4 * size_offsets:
            raise RecordingError(f"{path}: superblock at byte {offset} is damaged")
        base, _free, eof = (struct.unpack_from(fmt, head, start + k * size_offsets)[0]
                            for k in range(3))
        return Superblock(path, offset, version, 0, eof, base, size)
    raise RecordingError(f"{path}: HDF5 superblock version {version} is unknown")


def clear_write_flags(path: str | Path) -> bool:
    """Clear the "open for writing" flags of a v2/v3 superblock in place (``h5clear -s``);
    True if they were set. The caller makes sure no writer has the file open."""
    superblock = read_superblock(path)
    if superblock.version not in (2, 3) or not superblock.open_for_write:
        return False
    with Path(path).open("r+b") as f:
        f.seek(superblock.offset)
        head = bytearray(f.read(96))
        size_offsets = head[9]
        end = 12 + 4 * size_offsets
        head[_FLAGS_OFFSET] = 0
        struct.pack_into("<I", head, end, lookup3(bytes(head[:end])))
        f.seek(superblock.offset)
        f.write(head[:end + 4])
        f.flush()
        os.fsync(f.fileno())
    return True


def check_intact(path: str | Path) -> Superblock:
    """The superblock of a shot file that is all there; RecordingError naming the file and
    what is missing otherwise. Cheap (no HDF5): commands call it before loading anything."""
    superblock = read_superblock(path)
    truncated = superblock.truncation()
    if truncated:
        if superblock.open_for_write:
            truncated += " (or its writer is still creating it)"
        raise RecordingError(f"{path}: {truncated}")
    return superblock
