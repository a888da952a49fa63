"""Prophesee .raw file I/O: header, EVT3/EVT2 decoding, EVT3 encoding (docs/formats.md)."""

from fieldrig.formats.decode import (
    DEFAULT_TIME_TOLERANCE_US,
    ERC_COUNTER_DTYPE,
    Evt2Decoder,
    Evt3Decoder,
    RawDecodeError,
)
from fieldrig.formats.encode import Evt3Encoder, write_evt3
from fieldrig.formats.raw import (
    RawChunks,
    RawHeader,
    RawRecording,
    decoder_for,
    format_header,
    iter_raw,
    parse_header_lines,
    read_header,
    read_raw,
)

__all__ = [
    "DEFAULT_TIME_TOLERANCE_US",
    "ERC_COUNTER_DTYPE",
    "Evt2Decoder",
    "Evt3Decoder",
    "Evt3Encoder",
    "RawChunks",
    "RawDecodeError",
    "RawHeader",
    "RawRecording",
    "decoder_for",
    "format_header",
    "iter_raw",
    "parse_header_lines",
    "read_header",
    "read_raw",
    "write_evt3",
]
