"""Prophesee .raw files: the ``%`` header, and reading whole or in chunks.

A .raw file is a text header of lines starting with ``%`` (ended by ``% end`` in
recent files, by the first binary byte in older ones) followed by EVT3 or EVT2
words. The format and sensor geometry come from ``% format EVT3;height=..;width=..``,
else from the legacy ``% evt 3.0`` plus ``% geometry WxH`` or the camera plugin name.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np

from fieldrig.errors import FormatError
from fieldrig.formats.decode import (
    ADDRESS_LIMIT,
    DEFAULT_TIME_TOLERANCE_US,
    Evt2Decoder,
    Evt3Decoder,
)

SUPPORTED_FORMATS = ("EVT3", "EVT2")
_LEGACY_EVT_VERSIONS = {"3.0": "EVT3", "2.0": "EVT2", "2.1": "EVT21"}

# Sensor geometry by a fragment of the camera plugin name, most specific first.
_PLUGIN_GEOMETRIES = (
    ("gen41", (1280, 720)),
    ("gen4", (1280, 720)),
    ("imx636", (1280, 720)),
    ("evk4", (1280, 720)),
    ("gen31", (640, 480)),
    ("gen3", (640, 480)),
    ("genx320", (320, 320)),
)
_SENSOR_GENERATION_GEOMETRIES = {
    "3.0": (640, 480), "3.1": (640, 480), "4.0": (1280, 720), "4.1": (1280, 720),
}


@dataclass(frozen=True)
class RawHeader:
    """What the ``%`` header of a .raw file says."""

    format: str
    """Word format: "EVT3" or "EVT2" (others are parsed but cannot be decoded)."""
    width: int | None
    """Sensor width in pixels, None where the header does not tell."""
    height: int | None
    data_offset: int
    """Byte offset of the first event word."""
    geometry_source: str | None = None
    """Where the geometry came from: "format", "geometry", "plugin_name", "sensor_generation"."""
    plugin_name: str | None = None
    serial_number: str | None = None
    integrator_name: str | None = None
    date: str | None = None
    entries: dict[str, str] = field(default_factory=dict)
    """Every ``% key value`` line as written (the last one wins for repeated keys)."""
    offsets: dict[str, int] = field(default_factory=dict)
    """Byte offset of the line each entry comes from (where the file was read)."""


def parse_header_lines(lines: list[str], data_offset: int, source: str = "<header>",
                       line_offsets: list[int] | None = None) -> RawHeader:
    """Build a RawHeader from header lines with their leading ``%`` removed.

    ``line_offsets`` (the byte offset of each line) lets errors name where they are.
    """
    entries: dict[str, str] = {}
    offsets: dict[str, int] = {}
    for i, line in enumerate(lines):
        key, _, value = line.strip().partition(" ")
        if key:
            entries[key] = value.strip()
            offsets[key] = line_offsets[i] if line_offsets else 0

    def at(key: str) -> str:
        return f"{source}: byte offset {offsets.get(key, 0)}"

    format_name = None
    geometry: tuple[int, int] | None = None
    geometry_source = None
    if "format" in entries:
        name, *options = entries["format"].split(";")
        format_name = name.strip().upper()
        settings = dict(option.split("=", 1) for option in options if "=" in option)
        if "width" in settings and "height" in settings:
            geometry = _geometry(settings["width"], settings["height"], at("format"))
            geometry_source = "format"
    if format_name is None and "evt" in entries:
        format_name = _LEGACY_EVT_VERSIONS.get(entries["evt"])
        if format_name is None:
            raise FormatError(f"{at('evt')}: unknown event format version "
                              f"'% evt {entries['evt'][:40]}'")
    if format_name is None:
        raise FormatError(f"{source}: byte offset {data_offset}: header names no event format "
                          "('% format' or '% evt' line)")

    if geometry is None and "geometry" in entries:
        width, _, height = entries["geometry"].lower().partition("x")
        geometry = _geometry(width, height, at("geometry"))
        geometry_source = "geometry"
    plugin_name = entries.get("plugin_name")
    if geometry is None and plugin_name:
        for fragment, plugin_geometry in _PLUGIN_GEOMETRIES:
            if fragment in plugin_name.lower():
                geometry, geometry_source = plugin_geometry, "plugin_name"
                break
    if geometry is None and entries.get("sensor_generation") in _SENSOR_GENERATION_GEOMETRIES:
        geometry = _SENSOR_GENERATION_GEOMETRIES[entries["sensor_generation"]]
        geometry_source = "sensor_generation"

    return RawHeader(
        format=format_name,
        width=geometry[0] if geometry else None,
        height=geometry[1] if geometry else None,
        data_offset=data_offset,
        geometry_source=geometry_source,
        plugin_name=plugin_name,
        serial_number=entries.get("serial_number"),
        integrator_name=entries.get("integrator_name") or entries.get("camera_integrator_name"),
        date=entries.get("date") or entries.get("Date"),
        entries=entries,
        offsets=offsets,
    )


def _geometry(width: str, height: str, where: str) -> tuple[int, int]:
    """A header's sensor size: decimal integers the 11-bit formats can address."""
    sizes = []
    for name, text in (("width", width), ("height", height)):
        if not re.fullmatch(r"\s*[0-9]{1,9}\s*", text):
            raise FormatError(f"{where}: header {name} {text[:40]!r} is not a whole number of pixels")
        size = int(text)
        if not 1 <= size <= ADDRESS_LIMIT:
            raise FormatError(f"{where}: header {name} {size} is outside 1..{ADDRESS_LIMIT} "
                              "(the 11-bit pixel addresses of EVT2 and EVT3)")
        sizes.append(size)
    return sizes[0], sizes[1]


def read_header(path: str | os.PathLike) -> RawHeader:
    """Parse the header of a .raw file (the event words are not read)."""
    lines, offsets = [], []
    with _open(path) as f:
        while f.peek(1)[:1] == b"%":
            offset = f.tell()
            raw_line = f.readline(MAX_HEADER_LINE_BYTES)
            if not raw_line.endswith(b"\n"):
                problem = ("file ends inside the header" if len(raw_line) < MAX_HEADER_LINE_BYTES
                           else f"header line longer than {MAX_HEADER_LINE_BYTES} bytes")
                raise FormatError(f"{path}: byte offset {offset}: {problem}")
            line = raw_line[1:].decode("latin-1").rstrip("\r\n")
            if line.strip() == "end":
                break
            lines.append(line)
            offsets.append(offset)
        data_offset = f.tell()
    return parse_header_lines(lines, data_offset, str(path), offsets)


MAX_HEADER_LINE_BYTES = 1 << 16
"""Header lines are tens of bytes; a longer one is binary data starting with '%'."""


def _open(path: str | os.PathLike) -> BinaryIO:
    """The file for reading, or a FormatError naming it (missing, a directory, no access)."""
    try:
        return open(path, "rb")
    except OSError as error:
        raise FormatError(f"{path}: cannot read: {error.strerror or error}") from None


def format_header(format_name: str, width: int, height: int,
                  entries: Mapping[str, str] | None = None) -> bytes:
    """A header in OpenEB's current style, ending with ``% end``.

    ``entries`` adds ``% key value`` lines (camera, serial number, date, ...).
    """
    version = {"EVT3": "3.0", "EVT2": "2.0"}[format_name]
    lines = [
        f"% evt {version}",
        f"% format {format_name};height={height};width={width}",
        f"% geometry {width}x{height}",
    ]
    for key, value in (entries or {}).items():
        if " " in key or "\n" in key or "\n" in str(value) or key in ("evt", "format", "geometry", "end"):
            raise FormatError(f"header key {key!r} (value {value!r}) cannot be written")
        lines.append(f"% {key} {value}")
    lines.append("% end")
    return ("\n".join(lines) + "\n").encode("latin-1")


def decoder_for(header: RawHeader, *, strict: bool = True,
                time_tolerance_us: int = DEFAULT_TIME_TOLERANCE_US,
                geometry: tuple[int, int] | None = None,
                source: str = "<stream>") -> Evt3Decoder | Evt2Decoder:
    """A streaming decoder for the header's format, positioned at its data offset.

    ``geometry`` (width, height) overrides what the header says.
    """
    if geometry is not None:
        geometry = _geometry(str(geometry[0]), str(geometry[1]), f"{source}: given geometry")
    width, height = geometry or (header.width, header.height)
    decoder_class = {"EVT3": Evt3Decoder, "EVT2": Evt2Decoder}.get(header.format)
    if decoder_class is None:
        where = header.offsets.get("format", header.offsets.get("evt", 0))
        raise FormatError(f"{source}: byte offset {where}: format {header.format} is not "
                          f"supported (supported: {', '.join(SUPPORTED_FORMATS)})")
    return decoder_class(width, height, strict=strict, time_tolerance_us=time_tolerance_us,
                         source=source, byte_offset=header.data_offset)


@dataclass
class RawRecording:
    """A whole .raw file decoded."""

    path: Path
    header: RawHeader
    events: np.ndarray
    """CD events (EVENT_DTYPE), in file order."""
    triggers: np.ndarray
    """External trigger edges (TRIGGER_DTYPE)."""
    counters: np.ndarray
    """Event-rate controller counters (ERC_COUNTER_DTYPE); EVT3 only."""
    skipped: dict[str, int]
    """What was dropped, by reason (see Evt3Decoder.skipped)."""


def read_raw(path: str | os.PathLike, strict: bool = True, *,
             time_tolerance_us: int = DEFAULT_TIME_TOLERANCE_US,
             geometry: tuple[int, int] | None = None) -> RawRecording:
    """Decode a whole EVT3 or EVT2 .raw file, the format taken from its header.

    In strict mode bad bytes raise a FormatError naming file and byte offset; with
    ``strict=False`` they are skipped and counted in ``skipped``.
    """
    header = read_header(path)
    decoder = decoder_for(header, strict=strict, time_tolerance_us=time_tolerance_us,
                          geometry=geometry, source=str(path))
    with _open(path) as f:
        f.seek(header.data_offset)
        data = np.frombuffer(f.read(), np.uint8)
    events, triggers = decoder.decode(data)
    decoder.finish()
    counters = decoder.pop_counters()
    return RawRecording(Path(path), header, events, triggers, counters,
                        decoder.skipped)


DEFAULT_CHUNK_BYTES = 1 << 22


class RawChunks:
    """Iterate over a .raw file chunk by chunk, yielding (events, triggers) per chunk.

    The decoder (with its ``skipped`` counts and ``pop_counters()``) is ``.decoder``.
    Each iteration reads the file afresh from its first event word.
    """

    def __init__(self, path: str | os.PathLike, chunk_bytes: int, strict: bool,
                 time_tolerance_us: int, geometry: tuple[int, int] | None) -> None:
        if chunk_bytes <= 0:
            raise ValueError(f"chunk_bytes must be positive, got {chunk_bytes}")
        self.path = Path(path)
        self.header = read_header(path)
        self.chunk_bytes = chunk_bytes
        self._options = {"strict": strict, "time_tolerance_us": time_tolerance_us,
                         "geometry": geometry, "source": str(path)}
        self.decoder = decoder_for(self.header, **self._options)

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        self.decoder = decoder_for(self.header, **self._options)
        with _open(self.path) as f:
            f.seek(self.header.data_offset)
            while chunk := f.read(self.chunk_bytes):
                yield self.decoder.decode(chunk)
        self.decoder.finish()


def iter_raw(path: str | os.PathLike, chunk_bytes: int = DEFAULT_CHUNK_BYTES,
             strict: bool = True, *, time_tolerance_us: int = DEFAULT_TIME_TOLERANCE_US,
             geometry: tuple[int, int] | None = None) -> RawChunks:
    """Decode a .raw file in chunks of ``chunk_bytes`` without loading it whole."""
    return RawChunks(path, chunk_bytes, strict, time_tolerance_us, geometry)
