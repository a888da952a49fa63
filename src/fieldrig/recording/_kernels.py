"""Numba kernels of the recorder: order check and the time index, in one pass; the
Fletcher32 checksum and the bitshuffle transposition of the compression threads."""

from __future__ import annotations

from typing import Any

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic


@njit(cache=True)
def first_out_of_order(t: np.ndarray, previous: int) -> int:
    """Position of the first time earlier than the one before it (``previous`` before
    ``t[0]``), or -1 when ``t`` never steps back."""
    last = previous
    for i in range(t.size):
        if t[i] < last:
            return i
        last = t[i]
    return -1


@njit(cache=True)
def check_and_index(t: np.ndarray, previous: int, base: int, first_bin: int, step: int,
                    out: np.ndarray) -> int:
    """The order check and the time index in one pass over ``t`` (a pass reads every
    event's cache line: two passes cost 4 ns/event, one 2).

    Returns :func:`first_out_of_order` (``out`` is then unspecified), or -1 with, for
    sorted ``t``, ``out[k] = base + (number of t < first_bin + k * step)``: a merge
    walk over times and bin starts.
    """
    last = previous
    k = 0
    start = first_bin
    n_out = out.size
    for i in range(t.size):
        ti = t[i]
        if ti < last:
            return i
        last = ti
        while k < n_out and ti >= start:
            out[k] = base + i
            k += 1
            start += step
    while k < n_out:
        out[k] = base + t.size
        k += 1
    return -1


@njit(cache=True, nogil=True)
def fletcher32(data: np.ndarray) -> int:
    """HDF5's Fletcher32 checksum (``H5_checksum_fletcher32``) of a byte array, without
    the GIL (the compression threads call it on every chunk they compress).

    HDF5 sums big-endian 16-bit words (an odd last byte is the high byte of one more
    word), ``s1 = sum(w)`` and ``s2 = sum of the running s1``, folding both modulo 65535
    every 360 words. A fold keeps a sum's residue and keeps it non-zero when it is not
    zero, so HDF5's result is ``0`` for a zero sum and ``(s - 1) % 65535 + 1`` otherwise.
    Here the sums are whole, in 64 bits (``s2 = n * s1 - sum(i * w_i)``): no serial
    dependency, so the loop vectorises (3x faster than HDF5's loop order).
    """
    n_bytes = data.size
    n_words = (n_bytes + 1) // 2
    s1 = np.uint64(0)
    weighted = np.uint64(0)
    for i in range(n_bytes // 2):
        word = (np.uint64(data[2 * i]) << np.uint64(8)) | np.uint64(data[2 * i + 1])
        s1 += word
        weighted += np.uint64(i) * word
    if n_bytes % 2:
        word = np.uint64(data[n_bytes - 1]) << np.uint64(8)
        s1 += word
        weighted += np.uint64(n_words - 1) * word
    s2 = np.uint64(n_words) * s1 - weighted
    f1 = np.uint64(0) if s1 == 0 else (s1 - np.uint64(1)) % np.uint64(65535) + np.uint64(1)
    f2 = np.uint64(0) if s2 == 0 else (s2 - np.uint64(1)) % np.uint64(65535) + np.uint64(1)
    return int((f2 << np.uint64(16)) | f1)


_U = np.uint64
BITSHUFFLE_ELEMENT_BYTES = 14
"""The one element size :func:`bitshuffle` handles: an event (the assembly below is for it)."""
BITSHUFFLE_MAX_BLOCK = 2048
"""Largest block :func:`bitshuffle` takes (its scratch: 64-event lanes, 128 rows)."""


@njit(cache=True, nogil=True, inline="always")
def _three_swaps(s: np.ndarray, lanes: int, r0: int, d: int, w0: int, m0: int, w1: int,
                 m1: int, w2: int, m2: int) -> None:
    """Three stages of a 64x64 bit transposition on the rows ``r0 + d * (0..7)`` of every
    lane: stage ``w`` swaps the high ``w`` bits of each ``2w`` in one row with the low ones
    in the row paired with it. Eight rows stay in registers through three stages: one
    pass over the scratch for three, not one each; the lanes are contiguous: AVX2 vectors."""
    for lane in range(lanes):
        x0 = s[r0 * lanes + lane]
        x1 = s[(r0 + d) * lanes + lane]
        x2 = s[(r0 + 2 * d) * lanes + lane]
        x3 = s[(r0 + 3 * d) * lanes + lane]
        x4 = s[(r0 + 4 * d) * lanes + lane]
        x5 = s[(r0 + 5 * d) * lanes + lane]
        x6 = s[(r0 + 6 * d) * lanes + lane]
        x7 = s[(r0 + 7 * d) * lanes + lane]
        t = ((x0 >> _U(w0)) ^ x4) & _U(m0)
        x0 ^= t << _U(w0)
        x4 ^= t
        t = ((x1 >> _U(w0)) ^ x5) & _U(m0)
        x1 ^= t << _U(w0)
        x5 ^= t
        t = ((x2 >> _U(w0)) ^ x6) & _U(m0)
        x2 ^= t << _U(w0)
        x6 ^= t
        t = ((x3 >> _U(w0)) ^ x7) & _U(m0)
        x3 ^= t << _U(w0)
        x7 ^= t
        t = ((x0 >> _U(w1)) ^ x2) & _U(m1)
        x0 ^= t << _U(w1)
        x2 ^= t
        t = ((x1 >> _U(w1)) ^ x3) & _U(m1)
        x1 ^= t << _U(w1)
        x3 ^= t
        t = ((x4 >> _U(w1)) ^ x6) & _U(m1)
        x4 ^= t << _U(w1)
        x6 ^= t
        t = ((x5 >> _U(w1)) ^ x7) & _U(m1)
        x5 ^= t << _U(w1)
        x7 ^= t
        t = ((x0 >> _U(w2)) ^ x1) & _U(m2)
        x0 ^= t << _U(w2)
        x1 ^= t
        t = ((x2 >> _U(w2)) ^ x3) & _U(m2)
        x2 ^= t << _U(w2)
        x3 ^= t
        t = ((x4 >> _U(w2)) ^ x5) & _U(m2)
        x4 ^= t << _U(w2)
        x5 ^= t
        t = ((x6 >> _U(w2)) ^ x7) & _U(m2)
        x6 ^= t << _U(w2)
        x7 ^= t
        s[r0 * lanes + lane] = x0
        s[(r0 + d) * lanes + lane] = x1
        s[(r0 + 2 * d) * lanes + lane] = x2
        s[(r0 + 3 * d) * lanes + lane] = x3
        s[(r0 + 4 * d) * lanes + lane] = x4
        s[(r0 + 5 * d) * lanes + lane] = x5
        s[(r0 + 6 * d) * lanes + lane] = x6
        s[(r0 + 7 * d) * lanes + lane] = x7


@njit(cache=True, nogil=True, inline="always")
def _transpose_lanes(words: np.ndarray, n: int, s: np.ndarray, lanes: int) -> None:
    for q in range(n // 4):
        # Four events are seven words: the shifts that cut them out are constants.
        o = 7 * q
        w0, w1, w2, w3 = words[o], words[o + 1], words[o + 2], words[o + 3]
        w4, w5, w6 = words[o + 4], words[o + 5], words[o + 6]
        g = q >> 4
        r = (q & 15) * 4
        s[r * lanes + g] = w0
        s[(r + 64) * lanes + g] = w1
        s[(r + 1) * lanes + g] = (w1 >> _U(48)) | (w2 << _U(16))
        s[(r + 65) * lanes + g] = (w2 >> _U(48)) | (w3 << _U(16))
        s[(r + 2) * lanes + g] = (w3 >> _U(32)) | (w4 << _U(32))
        s[(r + 66) * lanes + g] = (w4 >> _U(32)) | (w5 << _U(32))
        s[(r + 3) * lanes + g] = (w5 >> _U(16)) | (w6 << _U(48))
        s[(r + 67) * lanes + g] = w6 >> _U(16)
    # The six stages swap independent index bits, so in any order: 32/16/8 (the bytes),
    # then 4/2/1 (the bits in a byte). Events past n in the last lane only reach bits
    # past the row's n / 8 bytes.
    for half in range(0, 128, 64):
        for k in range(8):
            _three_swaps(s, lanes, half + k, 8, 32, 0x00000000FFFFFFFF, 16, 0x0000FFFF0000FFFF,
                         8, 0x00FF00FF00FF00FF)
        for k in range(8):
            _three_swaps(s, lanes, half + 8 * k, 1, 4, 0x0F0F0F0F0F0F0F0F, 2, 0x3333333333333333,
                         1, 0x5555555555555555)


@njit(cache=True, nogil=True)
def bitshuffle_block(words: np.ndarray, n: int, s: np.ndarray) -> None:
    """Bitshuffle's transposition of one block of ``n`` events (``n % 8 == 0``, at most
    :data:`BITSHUFFLE_MAX_BLOCK`) read from ``words`` (the block as uint64, from its start)
    into the first ``14 * n`` bytes of the scratch ``s`` (uint64, ``128 * 32``): row
    ``8 * j + k`` of ``n / 8`` bytes holds bit ``k`` of byte ``j`` of each event, the
    first event in the lowest bit.

    That is the transpose of the ``n x 112`` bit matrix of the block, done as 64x64
    transpositions: lane ``g`` of the scratch holds events ``64 g ..``, row ``r`` of the
    first 64 rows bytes 0-7 of event ``r``, of the last 64 its bytes 8-13 (the transposed
    rows 112-127 come from the two bytes of the next event, and are dropped). Every
    stage works on whole rows across the lanes, so it vectorises: 2.4 ns/event, where
    hdf5plugin's bshuf (built for SSE2, its slow path for 14-byte elements) takes 9.6.
    """
    lanes = (n + 63) // 64
    if lanes == BITSHUFFLE_MAX_BLOCK // 64:  # a whole block: constant strides, 4x faster
        _transpose_lanes(words, n, s, BITSHUFFLE_MAX_BLOCK // 64)
    else:
        _transpose_lanes(words, n, s, lanes)
    if n % 64:  # rows of n / 8 bytes, not of whole lanes: close the gaps (moving forward)
        row_bytes = n // 8
        lane_bytes = lanes * 8
        b = s.view(np.uint8)
        for c in range(1, 112):
            for i in range(row_bytes):
                b[c * row_bytes + i] = b[c * lane_bytes + i]


@njit(cache=True, nogil=True)
def bitshuffle(raw: np.ndarray, block: int, out: np.ndarray) -> None:
    """``bshuf_bitshuffle(raw, out, n, 14, block)``: the transposition alone, byte for
    byte (tested against the library), of the events ``raw`` (uint8) into ``out``.
    Blocks of ``block`` events, then one of the rest rounded down to 8 events, then the
    last ``n % 8`` events as they are.
    """
    n = raw.size // BITSHUFFLE_ELEMENT_BYTES
    words = raw[:raw.size // 8 * 8].view(np.uint64)
    s = np.empty(128 * BITSHUFFLE_MAX_BLOCK // 64, np.uint64)
    start = 0
    while n - start >= 8:
        m = min(block, (n - start) // 8 * 8)
        bitshuffle_block(words[start * BITSHUFFLE_ELEMENT_BYTES // 8:], m, s)
        first = start * BITSHUFFLE_ELEMENT_BYTES
        dest = out[first:first + m * BITSHUFFLE_ELEMENT_BYTES].view(np.uint64)
        for i in range(dest.size):
            dest[i] = s[i]
        start += m
    for i in range(start * BITSHUFFLE_ELEMENT_BYTES, raw.size):
        out[i] = raw[i]


@intrinsic
def _call_lz4(typingctx: Any, function: Any, src: Any, dst: Any, offset: Any, size: Any,
              capacity: Any) -> Any:
    """``LZ4_compress_default(src, dst + offset, size, capacity)`` through the address
    ``function``: given at run time, it keeps the kernel cacheable (a ctypes function is
    compiled in as a constant address, which numba will not cache)."""
    if not (isinstance(function, types.Integer) and isinstance(offset, types.Integer)
            and isinstance(size, types.Integer) and isinstance(capacity, types.Integer)
            and isinstance(src, types.Array) and isinstance(dst, types.Array)):
        return None
    signature = types.int32(function, src, dst, offset, size, capacity)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        byte_pointer, int32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        c_type = ir.FunctionType(int32, [byte_pointer, byte_pointer, int32, int32])
        call = builder.inttoptr(args[0], c_type.as_pointer())
        source = context.make_array(sig.args[1])(context, builder, args[1]).data
        target = context.make_array(sig.args[2])(context, builder, args[2]).data
        target = builder.gep(builder.bitcast(target, byte_pointer), [args[3]])
        return builder.call(call, [builder.bitcast(source, byte_pointer), target,
                                   builder.trunc(args[4], int32), builder.trunc(args[5], int32)])

    return signature, codegen


@njit(cache=True, nogil=True)
def bitshuffle_lz4(raw: np.ndarray, block: int, out: np.ndarray, start: int, lz4: int) -> int:
    """``bshuf_compress_lz4(raw, out + start, n, 14, block)``, byte for byte (tested):
    each block transposed by :func:`bitshuffle_block` and compressed by the library's
    ``LZ4_compress_default`` (at the address ``lz4``) straight from the scratch, which
    stays in cache; each as its size (u4 BE) and the LZ4 block, then the last ``n % 8``
    events as they are. The bytes written, or -1 if LZ4 failed or ``out`` is too short.
    """
    n = raw.size // BITSHUFFLE_ELEMENT_BYTES
    words = raw[:raw.size // 8 * 8].view(np.uint64)
    s = np.empty(128 * BITSHUFFLE_MAX_BLOCK // 64, np.uint64)
    at = start
    done = 0
    while n - done >= 8:
        m = min(block, (n - done) // 8 * 8)
        bitshuffle_block(words[done * BITSHUFFLE_ELEMENT_BYTES // 8:], m, s)
        size = m * BITSHUFFLE_ELEMENT_BYTES
        bound = size + size // 255 + 16  # LZ4_compressBound, the capacity bshuf gives LZ4
        if at + 4 + bound > out.size:
            return -1
        packed = _call_lz4(lz4, s, out, at + 4, size, bound)
        if packed <= 0:
            return -1
        for k in range(4):
            out[at + k] = (packed >> (24 - 8 * k)) & 0xFF
        at += 4 + packed
        done += m
    first = done * BITSHUFFLE_ELEMENT_BYTES
    if at + raw.size - first > out.size:
        return -1
    for i in range(raw.size - first):
        out[at + i] = raw[first + i]
    return at + raw.size - first - start
