"""The numba kernels against slow, obvious pure-Python decoders, and chunked against whole decoding.

The references follow OpenEB's rules word by word on valid data (rows beyond the
sensor dropped); the input is a real recording's start plus a hand-made tail with
every word type, two 24-bit wraps, counters, triggers and exposure-measurement rows.
"""

from __future__ import annotations

import numpy as np
import pytest

from fieldrig.events import EVENT_DTYPE, TRIGGER_DTYPE
from fieldrig.formats import ERC_COUNTER_DTYPE, Evt2Decoder, Evt3Decoder, iter_raw, read_raw

from .conftest import shared_sample

WIDTH, HEIGHT = 1280, 720


def reference_evt3(words, width, height):
    events, triggers, counters = [], [], []
    started = False
    high = low = loops = 0
    y, row_is_cd, base, polarity = 0, False, 0, 0
    i = 0
    while i < len(words):
        word = int(words[i])
        kind, payload = word >> 12, word & 0xFFF
        if not started and kind != 0x8:
            i += 1
            continue
        if not started:
            started = True
            high = max(payload - 1, 0)
        if kind == 0x8:
            if high - payload >= 2048:
                loops += 1
            if payload != high:
                low = 0
            high = payload
        elif kind == 0x6:
            low = payload
        now = loops * 2**24 + high * 4096 + low
        if kind == 0x0:
            y, row_is_cd = payload, True
        elif kind == 0x1:
            row_is_cd = False
        elif kind == 0x2:
            x = payload & 0x7FF
            if row_is_cd and y < height and x < width:
                events.append((x, y, payload >> 11, now))
        elif kind == 0x3:
            base, polarity = payload & 0x7FF, payload >> 11
        elif kind in (0x4, 0x5):
            n_bits = 12 if kind == 0x4 else 8
            for bit in range(n_bits):
                if (payload >> bit) & 1 and row_is_cd and y < height and base + bit < width:
                    events.append((base + bit, y, polarity, now))
            base += n_bits
        elif kind == 0xA:
            triggers.append((payload & 1, now, (payload >> 8) & 0xF))
        elif kind == 0xE and payload in (0x014, 0x016):
            value = sum((int(words[i + k]) & mask) << shift
                        for k, mask, shift in ((1, 0xFFF, 0), (2, 0xFFF, 12), (3, 0xF, 24)))
            counters.append((now, value, payload == 0x016))
            i += 3
        i += 1
    return (np.array(events, EVENT_DTYPE), np.array(triggers, TRIGGER_DTYPE),
            np.array(counters, ERC_COUNTER_DTYPE))


def reference_evt2(words, width, height):
    events, triggers = [], []
    base = None
    loop_shift = 0
    max_timestamp = ((1 << 28) - 1) << 6
    for word in map(int, words):
        kind = word >> 28
        if kind == 0x8:
            new_base = ((word & 0xFFFFFFF) << 6) + loop_shift
            if base is not None and new_base < base and base - new_base >= max_timestamp - 10000:
                loop_shift += max_timestamp + 64
                new_base += max_timestamp + 64
            base = new_base
        elif base is None:
            continue
        elif kind <= 1:
            x, y = (word >> 11) & 0x7FF, word & 0x7FF
            if x < width and y < height:
                events.append((x, y, kind, base + ((word >> 22) & 0x3F)))
        elif kind == 0xA:
            triggers.append((word & 1, base + ((word >> 22) & 0x3F), (word >> 8) & 0x1F))
    return np.array(events, EVENT_DTYPE), np.array(triggers, TRIGGER_DTYPE)


def evt3_tail(start_high: int, seed: int) -> np.ndarray:
    """Every EVT3 word type, TIME_HIGH stepping 700 at a time through two wraps."""
    rng = np.random.default_rng(seed)
    words = []
    for step in range(1, 13):
        words += [0x8000 | (start_high + 700 * step) % 4096, 0x6000 | int(rng.integers(4096))]
        words += [int(rng.integers(HEIGHT)), 0x2000 | int(rng.integers(2048))]
        words += [0x3000 | int(rng.integers(2)) << 11 | int(rng.integers(WIDTH)),
                  0x4000 | int(rng.integers(4096)), 0x5000 | int(rng.integers(256))]
        words += [0xA000 | int(rng.integers(16)) << 8 | int(rng.integers(2))]
        if step % 3 == 0:
            words += [0xE000 | (0x014, 0x016)[step % 2], 0xF000 | int(rng.integers(4096)),
                      0xF000 | int(rng.integers(4096)), 0x7000 | int(rng.integers(16)), 0xE123]
        if step % 4 == 0:
            words += [0x1000 | 7, 0x2000 | 5, 0x3000, 0x4000 | 0xFFF]
        if step % 5 == 0:
            words += [730, 0x2000 | 9, 0x6000 | 4095]
    return np.array(words, "<u2")


@pytest.fixture(scope="module")
def evt3_words() -> np.ndarray:
    path = shared_sample("evt3_sample.raw")
    real = np.fromfile(path, "<u2", offset=read_raw(path).header.data_offset)[:30_000]
    last_high = int(real[(real >> 12) == 0x8][-1] & 0xFFF)
    return np.concatenate([real, evt3_tail(last_high, seed=1)])


def evt3_decoder():
    return Evt3Decoder(WIDTH, HEIGHT, strict=False, time_tolerance_us=1 << 40)


def test_evt3_kernel_matches_the_reference(evt3_words):
    decoder = evt3_decoder()
    events, triggers = decoder.decode(evt3_words)
    decoder.finish()
    expected_events, expected_triggers, expected_counters = reference_evt3(evt3_words, WIDTH, HEIGHT)
    assert expected_events["t"][-1] > 2 * 2**24  # both wraps are in the test
    np.testing.assert_array_equal(events, expected_events)
    np.testing.assert_array_equal(triggers, expected_triggers)
    np.testing.assert_array_equal(decoder.pop_counters(), expected_counters)
    assert decoder.skipped["em_events"] > 0 and decoder.skipped["outside_sensor_events"] > 0


def test_evt2_kernel_matches_the_reference():
    path = shared_sample("evt2_sample.raw")
    real = np.fromfile(path, "<u4", offset=read_raw(path).header.data_offset)[:30_000]
    tail = np.array([0x8FFF_FFFE, 0x1000_0000 | 5 << 22 | 3 << 11 | 4, 0xA000_0000 | 9 << 22 | 3 << 8 | 1,
                     0xE000_0016, 0xF000_1234, 0x8000_0002, 0x0000_0000 | 63 << 22 | 600 << 11 | 470,
                     0x1000_0000 | 1 << 11 | 479], "<u4")
    words = np.concatenate([real, tail])
    decoder = Evt2Decoder(640, 480, strict=False, time_tolerance_us=1 << 40)
    events, triggers = decoder.decode(words)
    expected_events, expected_triggers = reference_evt2(words, 640, 480)
    assert expected_events["t"][-1] > 2**34  # the 34-bit wrap is in the test
    np.testing.assert_array_equal(events, expected_events)
    np.testing.assert_array_equal(triggers, expected_triggers)


def decode_in_random_chunks(decoder, data: bytes, seed: int):
    rng = np.random.default_rng(seed)
    cuts = np.sort(rng.integers(0, len(data), 200))
    pieces = np.split(np.frombuffer(data, np.uint8), cuts)
    pieces[3:6] = [piece[:1] for piece in pieces[3:6]]  # a few one-byte chunks
    data = b"".join(piece.tobytes() for piece in pieces)
    results = [decoder.decode(piece.tobytes()) for piece in pieces]
    decoder.finish()
    events = np.concatenate([r[0] for r in results])
    triggers = np.concatenate([r[1] for r in results])
    return data, events, triggers


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_evt3_chunked_decode_equals_whole_decode(evt3_words, seed):
    chunked = evt3_decoder()
    data, events, triggers = decode_in_random_chunks(chunked, evt3_words.tobytes(), seed)
    whole = evt3_decoder()
    expected_events, expected_triggers = whole.decode(data)
    whole.finish()
    np.testing.assert_array_equal(events, expected_events)
    np.testing.assert_array_equal(triggers, expected_triggers)
    np.testing.assert_array_equal(chunked.pop_counters(), whole.pop_counters())
    assert chunked.skipped == whole.skipped


@pytest.mark.parametrize("name", ["evt3_sample.raw", "evt2_sample.raw"])
def test_iter_raw_in_odd_chunks_equals_read_raw(name):
    path = shared_sample(name)
    recording = read_raw(path)
    chunks = iter_raw(path, chunk_bytes=7_777)
    parts = list(chunks)
    assert len(parts) > 10
    np.testing.assert_array_equal(np.concatenate([p[0] for p in parts]), recording.events)
    assert chunks.decoder.skipped == recording.skipped


@pytest.mark.parametrize("dense_kind", ["vectors", "single_x"])
def test_outputs_grow_when_the_estimate_from_the_chunk_start_falls_short(dense_kind):
    # Sparse words first (the estimate's sample), then denser words and trigger edges.
    sparse = [0x8000 | 1, 0x6000, 5] + [0x2000 | x for x in range(1000)] * 70
    if dense_kind == "vectors":
        dense = [0x3000, 0x4000 | 0xFFF, 0x4000 | 0xFFF, 0x5000 | 0xFF, 0xA001, 0xA000] * 20_000
    else:
        sparse = [0x8000 | 1, 0x6000, 5] + [0x6000] * 70_000
        dense = [0x2000 | x for x in range(1000)] * 200 + [0xA001] * 100
    words = np.array(sparse + dense, "<u2")
    decoder = Evt3Decoder(WIDTH, HEIGHT)
    events, triggers = decoder.decode(words)
    expected_events, expected_triggers, _ = reference_evt3(words, WIDTH, HEIGHT)
    assert len(events) == (70_000 + 20_000 * 32 if dense_kind == "vectors" else 200_000)
    np.testing.assert_array_equal(events, expected_events)
    np.testing.assert_array_equal(triggers, expected_triggers)


def test_evt2_trigger_output_grows_past_the_estimate():
    words = np.array([0x8000_0001] + [0x1000_0000 | 5 << 11 | 7] * 70_000 + [0xA000_0001] * 500, "<u4")
    events, triggers = Evt2Decoder(640, 480).decode(words)
    expected_events, expected_triggers = reference_evt2(words, 640, 480)
    assert len(triggers) == 500
    np.testing.assert_array_equal(events, expected_events)
    np.testing.assert_array_equal(triggers, expected_triggers)
