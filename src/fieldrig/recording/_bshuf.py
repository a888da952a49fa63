"""Bitshuffle + LZ4 chunks compressed by the writer itself, off h5py's lock.

HDF5 runs a dataset's filter single-threaded under h5py's global lock. The writer
instead compresses whole chunks on a small pool of threads and stores them with
``write_direct_chunk``, so compression uses whichever core is free. It calls the
very library HDF5 uses for filter 32008 (hdf5plugin's ``libh5bshuf``, the upstream
bitshuffle C code), through ctypes, which releases the GIL for the call: the chunks
are byte for byte those the filter writes (tested), so readers see no difference.

For events the bit transposition is a numba kernel instead (``_kernels.bitshuffle_lz4``,
without the GIL), with the same library's LZ4 on each block: hdf5plugin's wheel is
built for SSE2 only and takes bitshuffle's slow path for 14-byte elements, 9.6 ns/event
of the 13.7 a chunk cost; the kernel's AVX2 transposition takes 2.9, the chunk 6.6.
"""

from __future__ import annotations

import ctypes
import os
import struct
import threading
from concurrent.futures import ThreadPoolExecutor

import hdf5plugin
import numpy as np

from fieldrig.recording import _kernels
from fieldrig.recording.layout import BITSHUFFLE_BLOCK_EVENTS as BLOCK_EVENTS

HEADER_BYTES = 12
"""The filter's chunk header: uncompressed bytes (u8 BE), block size in bytes (u4 BE)."""
CHECKSUM_BYTES = 4
"""HDF5's Fletcher32 filter, after bitshuffle in the pipeline, appends its checksum of
the compressed bytes (u4 LE); the writer appends the same (docs/adr/0009)."""
POOL_THREADS = 2
"""One per core of the target machine: compression runs on whichever is idle."""


def _load() -> ctypes.CDLL | None:
    try:
        lib = ctypes.CDLL(os.path.join(hdf5plugin.PLUGIN_PATH, "libh5bshuf.so"))
        compress, bound = lib.bshuf_compress_lz4, lib.bshuf_compress_lz4_bound
    except (OSError, AttributeError):
        return None
    compress.restype = ctypes.c_int64
    compress.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_size_t,
                         ctypes.c_size_t]
    bound.restype = ctypes.c_size_t
    bound.argtypes = [ctypes.c_size_t, ctypes.c_size_t, ctypes.c_size_t]
    return lib


def _lz4_address(lib: ctypes.CDLL | None) -> int | None:
    try:
        return ctypes.cast(lib.LZ4_compress_default, ctypes.c_void_p).value if lib else None
    except AttributeError:
        return None


_LIB = _load()
AVAILABLE = _LIB is not None
"""False if this hdf5plugin build does not export bitshuffle's C API: the writer then
lets HDF5 run the filter, as before."""
_LZ4 = _lz4_address(_LIB)
"""``LZ4_compress_default`` of the same library, which bitshuffle calls: the numba
kernel's LZ4 (events are compressed by the library alone without it)."""
_KERNEL = (_LZ4 is not None and BLOCK_EVENTS % 8 == 0
           and BLOCK_EVENTS <= _kernels.BITSHUFFLE_MAX_BLOCK)
"""Chunks of events go through the numba kernel (any other element size: the library)."""

_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()


def pool() -> ThreadPoolExecutor:
    """The process's compression threads, shared by every writer, started on first use."""
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(POOL_THREADS, thread_name_prefix="shot-compress")
        return _pool


def out_buffer(n_elements: int, element_bytes: int) -> np.ndarray:
    """A buffer large enough for one compressed chunk, header included."""
    assert _LIB is not None
    bound = _LIB.bshuf_compress_lz4_bound(n_elements, element_bytes, BLOCK_EVENTS)
    return np.empty(HEADER_BYTES + bound + CHECKSUM_BYTES, np.uint8)


def compress_chunk(chunk: np.ndarray, out: np.ndarray, checksum: bool = True) -> memoryview:
    """Compress one whole chunk (contiguous) into ``out`` and append its Fletcher32
    checksum (unless ``checksum`` is False); the bytes to store, those of HDF5's pipeline
    bitshuffle (+ fletcher32).

    Raises RuntimeError if bitshuffle reports an error (its negative code).
    """
    assert _LIB is not None and chunk.flags.c_contiguous
    n, size = len(chunk), chunk.dtype.itemsize
    struct.pack_into(">QI", out, 0, n * size, BLOCK_EVENTS * size)
    if _KERNEL and size == _kernels.BITSHUFFLE_ELEMENT_BYTES:
        written = _kernels.bitshuffle_lz4(chunk.view(np.uint8), BLOCK_EVENTS, out, HEADER_BYTES,
                                          _LZ4)
    else:
        written = _LIB.bshuf_compress_lz4(chunk.ctypes.data, out.ctypes.data + HEADER_BYTES, n,
                                          size, BLOCK_EVENTS)
    if written < 0:
        raise RuntimeError(f"bitshuffle compression failed (code {written})")
    end = HEADER_BYTES + written
    if not checksum:
        return memoryview(out)[:end]
    struct.pack_into("<I", out, end, _kernels.fletcher32(out[:end]))
    return memoryview(out)[:end + CHECKSUM_BYTES]
