"""Bad bytes: strict mode names file and byte offset, lenient mode counts the skip."""

from __future__ import annotations

import numpy as np
import pytest

from fieldrig.errors import FormatError
from fieldrig.events import EVENT_DTYPE
from fieldrig.formats import Evt3Decoder, Evt3Encoder, RawDecodeError, read_raw, write_evt3

EVT3_HEADER = b"% format EVT3;height=720;width=1280\n% end\n"
EVT2_HEADER = b"% evt 2.0\n% geometry 640x480\n"


def time_high(v): return 0x8000 | v
def time_low(v): return 0x6000 | v
def addr_y(y): return y
def addr_x(x, p=1): return 0x2000 | (p << 11) | x
def base_x(x, p=1): return 0x3000 | (p << 11) | x
def vect_12(mask): return 0x4000 | mask
def others(sub_type): return 0xE000 | sub_type
def continued_12(v): return 0xF000 | v
def continued_4(v): return 0x7000 | v


GOOD = [time_high(1), time_low(5), addr_y(10), addr_x(3)]


def evt3_file(tmp_path, words, tail=b""):
    path = tmp_path / "case.raw"
    path.write_bytes(EVT3_HEADER + np.asarray(words, "<u2").tobytes() + tail)
    return path


def word_offset(index: int) -> int:
    return len(EVT3_HEADER) + 2 * index


def expect_error(path, offset: int, reason: str) -> RawDecodeError:
    with pytest.raises(RawDecodeError) as info:
        read_raw(path)
    error = info.value
    assert isinstance(error, FormatError)
    assert error.offset == offset
    assert reason in error.reason
    assert str(path) in str(error) and f"byte offset {offset}" in str(error)
    return error


def test_odd_byte_count_is_a_truncation(tmp_path):
    path = evt3_file(tmp_path, GOOD, tail=b"\x01")
    expect_error(path, word_offset(len(GOOD)), "partial word")
    lenient = read_raw(path, strict=False)
    assert len(lenient.events) == 1 and lenient.skipped["truncated_bytes"] == 1


def test_dangling_counter_sequence_is_a_truncation(tmp_path):
    path = evt3_file(tmp_path, [*GOOD, others(0x16), continued_12(1)])
    expect_error(path, word_offset(len(GOOD)), "CONTINUED")
    assert read_raw(path, strict=False).skipped["truncated_bytes"] == 4


def test_unknown_word_type(tmp_path):
    path = evt3_file(tmp_path, [*GOOD, 0x9123, addr_x(4)])
    error = expect_error(path, word_offset(4), "unknown EVT3 word type 0x9")
    assert error.word == "0x9123"
    lenient = read_raw(path, strict=False)
    assert lenient.events["x"].tolist() == [3, 4]
    assert lenient.skipped["unknown_words"] == 1


def test_x_outside_the_sensor(tmp_path):
    path = evt3_file(tmp_path, [*GOOD, addr_x(1300), base_x(1270), vect_12(0b1000_0000_0001)])
    expect_error(path, word_offset(4), "x outside")
    lenient = read_raw(path, strict=False)
    assert lenient.events["x"].tolist() == [3, 1270]  # 1281 dropped from the vector
    assert lenient.skipped["outside_sensor_events"] == 2


def test_row_outside_the_sensor(tmp_path):
    path = evt3_file(tmp_path, [*GOOD, addr_y(800), addr_x(5), base_x(0), vect_12(0b111)])
    expect_error(path, word_offset(5), "row outside")
    lenient = read_raw(path, strict=False)
    assert len(lenient.events) == 1 and lenient.skipped["outside_sensor_events"] == 4


def test_time_low_stepping_back_beyond_the_tolerance(tmp_path):
    words = [time_high(1), time_low(2000), addr_y(1), addr_x(1), time_low(500), addr_x(2)]
    path = evt3_file(tmp_path, words)
    expect_error(path, word_offset(4), "time steps back")
    lenient = read_raw(path, strict=False)
    assert lenient.events["t"].tolist() == [4096 + 2000] * 2  # the backward word is skipped
    assert lenient.skipped["time_backward_words"] == 1
    assert read_raw(path, time_tolerance_us=2000).events["t"].tolist() == [6096, 4596]


def test_small_backward_time_low_is_kept_as_the_sensor_emits_it(tmp_path):
    words = [time_high(1), time_low(2000), addr_y(1), addr_x(1), time_low(1989), addr_x(2)]
    recording = read_raw(evt3_file(tmp_path, words))
    assert recording.events["t"].tolist() == [6096, 6085]


def test_time_high_stepping_back_without_a_wrap(tmp_path):
    words = [time_high(100), time_low(0), addr_y(1), addr_x(1), time_high(90), addr_x(2)]
    path = evt3_file(tmp_path, words)
    expect_error(path, word_offset(4), "time steps back")
    assert read_raw(path, strict=False).skipped["time_backward_words"] == 1


def test_counter_without_its_continued_words(tmp_path):
    path = evt3_file(tmp_path, [*GOOD, others(0x14), addr_y(3), addr_x(3), addr_x(4)])
    expect_error(path, word_offset(4), "CONTINUED")
    lenient = read_raw(path, strict=False)
    assert lenient.events["y"].tolist() == [10, 3, 3]
    assert lenient.skipped["broken_counter_words"] == 1


def test_exposure_measurement_rows_are_dropped_and_counted(tmp_path):
    words = [*GOOD, 0x1000 | 5, addr_x(3), base_x(0), vect_12(0xFFF), addr_y(2), addr_x(9)]
    recording = read_raw(evt3_file(tmp_path, words))
    assert recording.events["x"].tolist() == [3, 9]
    assert recording.skipped["em_events"] == 13


def test_counters_and_words_before_the_first_time_high(tmp_path):
    words = [addr_y(1), addr_x(1), time_high(1), time_low(7), others(0x16),
             continued_12(0x345), continued_12(0x012), continued_4(0x3), others(0x14),
             continued_12(9), continued_12(0), continued_4(0), addr_y(2), addr_x(2)]
    recording = read_raw(evt3_file(tmp_path, words))
    assert recording.events.tolist() == [(2, 2, 1, 4103)]
    assert recording.skipped["words_before_time_high"] == 2
    assert recording.counters.tolist() == [(4103, 0x345 | 0x012 << 12 | 3 << 24, True),
                                           (4103, 9, False)]


def evt2_file(tmp_path, words, tail=b""):
    path = tmp_path / "case2.raw"
    path.write_bytes(EVT2_HEADER + np.asarray(words, "<u4").tobytes() + tail)
    return path


def cd2(x, y, dt=0, p=1):
    return (p << 28) | (dt << 22) | (x << 11) | y


def test_evt2_bad_bytes(tmp_path):
    def offset(index): return len(EVT2_HEADER) + 4 * index
    good = [0x8000_0001, cd2(3, 4, dt=5)]
    assert read_raw(evt2_file(tmp_path, good)).events.tolist() == [(3, 4, 1, 69)]
    expect_error(evt2_file(tmp_path, good, tail=b"\0\0\0"), offset(2), "partial word")
    expect_error(evt2_file(tmp_path, [*good, 0x3000_0000]), offset(2), "unknown EVT2 word type 0x3")
    expect_error(evt2_file(tmp_path, [*good, cd2(700, 4)]), offset(2), "x outside")
    expect_error(evt2_file(tmp_path, [*good, cd2(3, 500)]), offset(2), "row outside")
    path = evt2_file(tmp_path, [0x8000_0100, cd2(1, 1), 0x8000_0010, cd2(2, 2)])
    expect_error(path, offset(2), "time steps back")
    lenient = read_raw(path, strict=False)
    assert lenient.events["t"].tolist() == [0x100 << 6] * 2
    assert lenient.skipped["time_backward_words"] == 1


def test_headers_without_a_known_format(tmp_path):
    path = tmp_path / "none.raw"
    path.write_bytes(b"% date 2024\n\x00\x80")
    with pytest.raises(FormatError, match="names no event format"):
        read_raw(path)
    path.write_bytes(b"% evt 2.1\n\x00\x80")
    with pytest.raises(FormatError, match="EVT21 is not supported"):
        read_raw(path)


def test_a_failing_chunk_reports_its_offset_in_the_stream():
    decoder = Evt3Decoder(1280, 720, source="camera0", byte_offset=100)
    words = np.asarray(GOOD, "<u2").tobytes()
    decoder.decode(words[:3])
    with pytest.raises(RawDecodeError) as info:
        decoder.decode(words[3:] + np.asarray([0xC000], "<u2").tobytes())
    assert info.value.offset == 100 + 2 * len(GOOD)
    assert "camera0" in str(info.value)


def test_encoder_rejects_what_it_cannot_encode(tmp_path):
    events = np.zeros(3, EVENT_DTYPE)
    events["t"] = [5, 3, 9]
    with pytest.raises(FormatError, match=r"events\[1\] at t=3"):
        write_evt3(tmp_path / "x.raw", events, width=1280, height=720)
    events["t"] = [1 << 24, 1 << 24, 1 << 24]
    with pytest.raises(FormatError, match="relative to the recording epoch"):
        write_evt3(tmp_path / "x.raw", events, width=1280, height=720)
    events["t"] = [1, 2, 3]
    events["x"][2] = 1280
    with pytest.raises(FormatError, match=r"events x\[2\] = 1280"):
        write_evt3(tmp_path / "x.raw", events, width=1280, height=720)
    encoder = Evt3Encoder(1280, 720)
    events["x"][2] = 0
    encoder.encode(events)
    with pytest.raises(FormatError, match="already encoded"):
        encoder.encode(events[:1])


def test_encoder_rejects_negative_times(tmp_path):
    events = np.zeros(2, EVENT_DTYPE)
    events["t"] = [-5, 3]
    with pytest.raises(FormatError, match="negative time"):
        write_evt3(tmp_path / "x.raw", events, width=1280, height=720)
