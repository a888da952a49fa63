"""The writer's own bitshuffle: the numba transposition and chunks are the library's, byte
for byte, and HDF5's filter reads them."""

from __future__ import annotations

import ctypes

import h5py
import hdf5plugin
import numpy as np
import pytest

from fieldrig.bench.record import synthetic_events
from fieldrig.recording import _bshuf, _kernels

COUNTS = [1, 7, 8, 9, 63, 64, 100, 2047, 2048, 2049, 2056, 4100, 8192, 65536, 70_001]
"""Events: under a block of 8, blocks not of whole 64-event lanes, a leftover block and
the last ``n % 8`` events copied as they are."""


def _library_bitshuffle(events: np.ndarray, block: int) -> np.ndarray:
    assert _bshuf._LIB is not None
    shuffle = _bshuf._LIB.bshuf_bitshuffle
    shuffle.restype = ctypes.c_int64
    shuffle.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_size_t,
                        ctypes.c_size_t]
    out = np.empty(events.nbytes, np.uint8)
    assert shuffle(events.ctypes.data, out.ctypes.data, len(events), events.dtype.itemsize,
                   block) == events.nbytes
    return out


def _numba_bitshuffle(raw: np.ndarray, block: int) -> np.ndarray:
    out = np.empty(raw.size, np.uint8)
    _kernels.bitshuffle(raw, block, out)
    return out


@pytest.mark.parametrize("kind", ["front", "random"])
@pytest.mark.parametrize("n", COUNTS)
def test_the_transposition_is_bshuf_bitshuffle(n, kind):
    events = synthetic_events(n, kind, seed=n)
    np.testing.assert_array_equal(_numba_bitshuffle(events.view(np.uint8), 2048),
                                  _library_bitshuffle(events, 2048))


@pytest.mark.parametrize("block", [8, 64, 520, 1024])
def test_the_transposition_takes_any_block_of_8_events(block):
    events = synthetic_events(5003, "random", seed=block)
    np.testing.assert_array_equal(_numba_bitshuffle(events.view(np.uint8), block),
                                  _library_bitshuffle(events, block))


def test_the_transposition_reads_and_writes_unaligned_memory():
    events = synthetic_events(5003, "front", seed=3)
    buffer = np.empty(events.nbytes + 3, np.uint8)
    raw = buffer[3:]
    raw[:] = events.view(np.uint8)
    np.testing.assert_array_equal(_numba_bitshuffle(raw, 2048), _library_bitshuffle(events, 2048))


def _compressed(events: np.ndarray, checksum: bool = True) -> bytes:
    return bytes(_bshuf.compress_chunk(events, _bshuf.out_buffer(len(events), 14), checksum))


@pytest.mark.parametrize("n", COUNTS)
def test_the_kernel_s_chunks_are_the_library_s(n, monkeypatch):
    """compress_chunk through the numba kernel and through bshuf_compress_lz4 alone: the
    same bytes, header, LZ4 blocks, raw last events and checksum."""
    assert _bshuf._KERNEL
    events = synthetic_events(n, "front", seed=n)
    by_kernel = _compressed(events), _compressed(events, checksum=False)
    monkeypatch.setattr(_bshuf, "_KERNEL", False)
    assert by_kernel == (_compressed(events), _compressed(events, checksum=False))


def test_a_file_of_the_kernel_s_chunks_reads_back_with_plain_h5py(tmp_path):
    events = synthetic_events(3 * 65536 + 5001, "random", seed=4)
    with h5py.File(tmp_path / "k.h5", "w") as f:
        dataset = f.create_dataset("events", shape=(len(events),), dtype=events.dtype,
                                   chunks=(65536,), fletcher32=True,
                                   **hdf5plugin.Bitshuffle(nelems=2048, cname="lz4"))
        for start in range(0, len(events), 65536):
            dataset.id.write_direct_chunk((start,), _compressed(events[start:start + 65536]))
    with h5py.File(tmp_path / "k.h5", "r") as f:  # HDF5's filter 32008 decompresses
        np.testing.assert_array_equal(f["events"][()], events)


def test_the_kernels_release_the_gil():
    """The compression threads run them side by side (and beside the appends)."""
    for kernel in (_kernels.bitshuffle_lz4, _kernels.bitshuffle, _kernels.bitshuffle_block):
        assert kernel.targetoptions["nogil"]
