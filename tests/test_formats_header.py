"""The ``%`` header of .raw files: every way the format and geometry are written."""

from __future__ import annotations

import re

import pytest

from fieldrig.errors import FormatError
from fieldrig.formats import decoder_for, format_header, iter_raw, read_header, read_raw

from .conftest import shared_sample


def header_of(tmp_path, text: str, data: bytes = b"\x00\x80"):
    path = tmp_path / "h.raw"
    path.write_bytes(text.encode() + data)
    return read_header(path)


def test_format_line_gives_format_and_geometry(tmp_path):
    header = header_of(tmp_path, "% camera_integrator_name Prophesee\n"
                                 "% format EVT3;height=720;width=1280\n% end\n")
    assert (header.format, header.width, header.height) == ("EVT3", 1280, 720)
    assert header.geometry_source == "format"
    assert header.integrator_name == "Prophesee"
    assert header.data_offset == len("% camera_integrator_name Prophesee\n"
                                     "% format EVT3;height=720;width=1280\n% end\n")


def test_legacy_evt_line_with_geometry_line(tmp_path):
    header = header_of(tmp_path, "% evt 2.0\r\n% geometry 640x480\r\n")
    assert (header.format, header.width, header.height) == ("EVT2", 640, 480)
    assert header.geometry_source == "geometry"


@pytest.mark.parametrize(("plugin", "geometry"), [
    ("hal_plugin_gen41_evk3", (1280, 720)),
    ("hal_plugin_gen3_fx3", (640, 480)),
    ("hal_plugin_imx636_evk4", (1280, 720)),
    ("hal_plugin_gen4_evk2", (1280, 720)),
    ("hal_plugin_gen31_fx3", (640, 480)),
])
def test_legacy_geometry_from_the_plugin_name(tmp_path, plugin, geometry):
    header = header_of(tmp_path, f"% evt 3.0\n% plugin_name {plugin}\n")
    assert (header.width, header.height) == geometry
    assert header.plugin_name == plugin and header.geometry_source == "plugin_name"


def test_unknown_geometry_is_none(tmp_path):
    header = header_of(tmp_path, "% evt 3.0\n% plugin_name some_future_camera\n")
    assert (header.width, header.height, header.geometry_source) == (None, None, None)


def test_real_sample_headers():
    evt3 = read_header(shared_sample("evt3_sample.raw"))
    assert (evt3.format, evt3.width, evt3.height, evt3.data_offset) == ("EVT3", 1280, 720, 166)
    assert evt3.serial_number == "00000307" and evt3.date == "2020-09-25 07:48:29"
    assert evt3.entries["firmware_version"] == "3.2.3"
    evt2 = read_header(shared_sample("evt2_sample.raw"))
    assert (evt2.format, evt2.width, evt2.height, evt2.data_offset) == ("EVT2", 640, 480, 164)


def test_written_header_reads_back(tmp_path):
    text = format_header("EVT3", 1280, 720, {"serial_number": "42", "camera": "middle"})
    assert text.endswith(b"% end\n")
    header = header_of(tmp_path, text.decode(), data=b"%\x80")  # data may begin with '%'
    assert (header.format, header.width, header.height) == ("EVT3", 1280, 720)
    assert header.entries["camera"] == "middle" and header.serial_number == "42"
    assert header.data_offset == len(text)
    with pytest.raises(FormatError):
        format_header("EVT3", 1280, 720, {"bad key": "x"})


def test_malformed_headers(tmp_path):
    with pytest.raises(FormatError, match="byte offset 10: header width 'a' is not a whole number"):
        header_of(tmp_path, "% evt 3.0\n% geometry axb\n")
    with pytest.raises(FormatError, match="byte offset 0: unknown event format version"):
        header_of(tmp_path, "% evt 9.0\n")
    with pytest.raises(FormatError, match="ends inside the header"):
        header_of(tmp_path, "% evt 3.0\n% geometry 1280", data=b"")


@pytest.mark.parametrize(("line", "message"), [
    ("% format EVT3;height=99999999999999999999;width=1280", "byte offset 0: header height '99999999999999999999' is not a whole number"),
    ("% format EVT3;height=0;width=1280", "byte offset 0: header height 0 is outside 1..2048"),
    ("% format EVT3;height=720;width=0", "header width 0 is outside 1..2048"),
    ("% format EVT3;height=720;width=-5", "header width '-5' is not a whole number"),
    ("% format EVT3;height=720;width=4096", "header width 4096 is outside 1..2048"),
    ("% evt 3.0\n% geometry 1280x", "byte offset 10: header height '' is not a whole number"),
    ("% format EVT21;height=720;width=1280", None),
])
def test_header_geometry_is_validated_with_its_offset(tmp_path, line, message):
    if message is None:  # parsed, but the decoder refuses it, naming where the format is
        header = header_of(tmp_path, line + "\n% end\n")
        with pytest.raises(FormatError, match="byte offset 0: format EVT21 is not supported"):
            decoder_for(header)
        return
    with pytest.raises(FormatError, match=re.escape(message)):
        header_of(tmp_path, line + "\n% end\n")


def test_a_missing_raw_file_is_one_line(tmp_path):
    for call in (read_header, read_raw, lambda p: list(iter_raw(p))):
        with pytest.raises(FormatError, match=r"missing.raw: cannot read: No such file"):
            call(tmp_path / "missing.raw")
    with pytest.raises(FormatError, match=r"cannot read: Is a directory"):
        read_header(tmp_path)


def test_a_header_line_without_end_is_bounded(tmp_path):
    path = tmp_path / "long.raw"
    path.write_bytes(b"%" + b"x" * (1 << 17))
    with pytest.raises(FormatError, match="byte offset 0: header line longer than 65536 bytes"):
        read_header(path)
