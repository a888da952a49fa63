"""The real .raw samples mutated (hypothesis, a fixed budget): FormatError or sound events.

Each example cuts a sample to its header and its first 48 KiB of words, damages the
header or the words (bit flips, words overwritten, bytes inserted or cut, a cut
end), and reads the file strictly, leniently and in chunks. Whatever the bytes:

- strict reading gives events or a FormatError naming the byte offset (inside the file);
- lenient reading fails only on the header, and never yields an event outside the
  sensor's geometry;
- reading in chunks of any size gives exactly what reading the whole file gives.

atheris is no use here: it does not instrument numba kernels, where the decoding is.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldrig.errors import FormatError
from fieldrig.formats import iter_raw, read_header, read_raw
from fieldrig.formats.decode import ADDRESS_LIMIT

from .conftest import shared_sample

DATA_BYTES = 48 << 10
BUDGET = settings(max_examples=120, deadline=None, derandomize=True,
                  suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
HEADER_LINES = [b"% format EVT3;height=0;width=1280", b"% format EVT3;height=99999999999999999999;width=1",
                b"% format EVT2;height=480;width=640", b"% format EVT21;height=720;width=1280",
                b"% geometry 0x0", b"% geometry 640x", b"% evt 9.9", b"% evt 2.0", b"% evt 3.0",
                b"% format EVT3;height=16;width=16", b"% end", b"%", b"% \xff\xfe", b"% plugin_name gen3"]


def _cut_sample(name: str) -> tuple[bytes, bytes]:
    path = shared_sample(name)
    offset = read_header(path).data_offset
    content = path.read_bytes()
    return content[:offset], content[offset:offset + DATA_BYTES]


@st.composite
def damaged(draw, header: bytes, data: bytes) -> bytes:
    lines = header.splitlines(keepends=True)
    if draw(st.booleans()):
        at = draw(st.integers(0, len(lines) - 1))
        lines[at:at + draw(st.integers(0, 1))] = [draw(st.sampled_from(HEADER_LINES)) + b"\n"]
    words = bytearray(data)
    for _ in range(draw(st.integers(1, 6))):
        kind = draw(st.sampled_from(["flip", "word", "insert", "cut", "end"]))
        at = draw(st.integers(0, max(0, len(words) - 1)))
        if kind == "flip" and words:
            words[at] ^= 1 << draw(st.integers(0, 7))
        elif kind == "word":
            words[at:at + 4] = draw(st.binary(min_size=4, max_size=4))
        elif kind == "insert":
            words[at:at] = draw(st.binary(min_size=1, max_size=7))
        elif kind == "cut":
            del words[at:at + draw(st.integers(1, 64))]
        else:
            del words[at:]
    return b"".join(lines) + bytes(words)


def _offset_of(error: FormatError) -> int:
    found = re.search(r": byte offset (\d+): ", str(error))
    assert found, f"no byte offset in {error}"
    return int(found.group(1))


def _read(path, strict: bool):
    try:
        recording = read_raw(path, strict=strict)
    except FormatError as error:
        return error
    return recording


def _read_chunked(path, strict: bool, chunk_bytes: int):
    chunks = iter_raw(path, chunk_bytes=chunk_bytes, strict=strict)
    events, triggers = [], []
    try:
        for e, t in chunks:
            events.append(e)
            triggers.append(t)
    except FormatError as error:
        return error
    return np.concatenate(events) if events else None, np.concatenate(triggers) if triggers else None, \
        chunks.decoder.skipped


def _check(path, size: int, chunk_bytes: int) -> None:
    strict = _read(path, strict=True)
    lenient = _read(path, strict=False)
    if isinstance(strict, FormatError):
        assert 0 <= _offset_of(strict) <= size, strict
        assert "\n" not in str(strict)
    if isinstance(lenient, FormatError):  # only the header can stop a lenient read
        assert _offset_of(lenient) <= read_header_size(path), lenient
        assert isinstance(strict, FormatError) and str(strict) == str(lenient)
        return
    width = lenient.header.width or ADDRESS_LIMIT
    height = lenient.header.height or ADDRESS_LIMIT
    assert np.all(lenient.events["x"] < width) and np.all(lenient.events["y"] < height)
    assert np.all((lenient.events["p"] == 0) | (lenient.events["p"] == 1))
    if not isinstance(strict, FormatError):
        np.testing.assert_array_equal(strict.events, lenient.events)
    for mode, whole in ((True, strict), (False, lenient)):
        chunked = _read_chunked(path, mode, chunk_bytes)
        if isinstance(whole, FormatError):
            assert isinstance(chunked, FormatError) and str(chunked) == str(whole)
            continue
        assert not isinstance(chunked, FormatError), chunked
        events, triggers, skipped = chunked
        np.testing.assert_array_equal(events if events is not None else whole.events[:0], whole.events)
        np.testing.assert_array_equal(triggers if triggers is not None else whole.triggers[:0],
                                      whole.triggers)
        assert skipped == whole.skipped


def read_header_size(path) -> int:
    """Where the header ends: up to the first byte not in a '%' line."""
    content = path.read_bytes()
    end = 0
    while content[end:end + 1] == b"%":
        newline = content.find(b"\n", end)
        if newline < 0:
            return len(content)
        end = newline + 1
    return end


@pytest.mark.parametrize("sample", ["evt3_sample.raw", "evt2_sample.raw"])
def test_a_damaged_real_recording_gives_format_errors_or_sound_events(tmp_path, sample):
    header, data = _cut_sample(sample)

    @BUDGET
    @given(content=damaged(header, data), chunk_bytes=st.integers(61, 9000))
    def check(content, chunk_bytes):
        path = tmp_path / "damaged.raw"
        path.write_bytes(content)
        _check(path, len(content), chunk_bytes)

    check()
