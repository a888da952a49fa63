"""Garbage in: never a crash, never an event outside the sensor or a clock running back."""

from __future__ import annotations

import numpy as np
import pytest

from fieldrig.formats import Evt2Decoder, Evt3Decoder, RawDecodeError

TOLERANCE_US = 1000


def garbage_words(word_dtype: str, n: int, seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    bits = 16 if word_dtype == "<u2" else 32
    words = rng.integers(0, 1 << bits, n, dtype=np.uint64).astype(word_dtype)
    # Bias towards valid TIME_HIGH words so that decoding actually starts and runs.
    time_high = (0x8 << (bits - 4)) | rng.integers(0, 64, n)
    words = np.where(rng.random(n) < 0.05, time_high, words).astype(word_dtype)
    return words.tobytes() + b"\x07"  # and a truncated last word


def check_invariants(events, width, height, time_slack):
    assert np.all(events["x"] < width) and np.all(events["y"] < height)
    assert np.all((events["p"] == 0) | (events["p"] == 1))
    times = events["t"]
    assert np.all(times >= np.maximum.accumulate(times) - TOLERANCE_US - time_slack)


@pytest.mark.parametrize(("decoder_class", "word_dtype"), [(Evt3Decoder, "<u2"), (Evt2Decoder, "<u4")])
@pytest.mark.parametrize("seed", range(4))
def test_garbage_decodes_leniently_with_sound_output(decoder_class, word_dtype, seed):
    data = garbage_words(word_dtype, 50_000, seed)
    whole = decoder_class(640, 480, strict=False, time_tolerance_us=TOLERANCE_US)
    events, _ = whole.decode(data)
    whole.finish()
    # EVT2 checks its 64 us TIME_HIGH steps; the low time bits of events vary within one.
    check_invariants(events, 640, 480, time_slack=63 if word_dtype == "<u4" else 0)
    assert whole.skipped["truncated_bytes"] == 1
    chunked = decoder_class(640, 480, strict=False, time_tolerance_us=TOLERANCE_US)
    cuts = np.sort(np.random.default_rng(seed).integers(0, len(data), 50))
    parts = [chunked.decode(data[a:b]) for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(data)], strict=True)]
    chunked.finish()
    np.testing.assert_array_equal(np.concatenate([p[0] for p in parts]), events)
    assert chunked.skipped == whole.skipped
    strict = decoder_class(640, 480, source="garbage")
    with pytest.raises(RawDecodeError, match="garbage: byte offset"):
        strict.decode(data)
        strict.finish()
