"""The pulse-controller serial protocol: a pure line parser and formatter.

Line based ASCII (docs/pulsebox.md is the specification). The host sends one
command and waits for its reply (``OK <VERB> key=value ...`` or
``ERR <CODE> <text>``); the box may send notifications (``!FIRE``, ``!COUNT``,
``!FAULT``, ``!BOOT``) at any time, between or before replies. Nothing here does
I/O: :class:`LineSplitter` turns bytes into lines, :func:`parse_command` and
:func:`parse_reply` turn lines into messages, and the ``format_*`` functions go
the other way. The driver, the simulated box and a firmware's unit tests all use
this one definition.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from enum import StrEnum

from fieldrig.errors import FieldrigError

PROTOCOL_VERSION = 1
MAX_LINE = 160
"""Longest line in characters, without the terminator (the firmware's buffer size)."""

_TOKEN = re.compile(r"[A-Z][A-Z0-9_]*\??")
_KEY = re.compile(r"[a-z][a-z0-9_]*")
_VALUE = re.compile(r"[A-Za-z0-9_.+-]+")


class ProtocolError(FieldrigError):
    """A line that does not follow the pulse-box protocol; names the line and the problem.

    ``code`` is the ``ERR`` code a box answers a bad command with.
    """

    def __init__(self, message: str, code: ErrorCode | None = None) -> None:
        super().__init__(message)
        self.code = code if code is not None else ErrorCode.SYNTAX


class ErrorCode(StrEnum):
    """Codes of ``ERR`` replies: why the box refused a command."""

    SYNTAX = "E_SYNTAX"
    """Not a well-formed line (non-ASCII, too long, bad token or key=value)."""
    UNKNOWN = "E_UNKNOWN"
    """No such command."""
    ARGUMENT = "E_ARGUMENT"
    """Missing, unknown, repeated or out-of-range argument."""
    STATE = "E_STATE"
    """Not allowed in the current state (e.g. TRAIN while the train runs)."""
    FAULT = "E_FAULT"
    """A latched fault prevents it (ARM with the fire input already asserted); CLEAR first."""


class FaultCode(StrEnum):
    """Codes of ``!FAULT`` notifications: conditions the box detects by itself."""

    FIRE_STUCK = "F_FIRE_STUCK"
    """Fire input asserted when arming, or held longer than 1 s."""
    REF_LOST = "F_REF_LOST"
    """Slave mode: no reference edge for 3 periods; the box holds its own timing."""
    OUTPUT = "F_OUTPUT"
    """A trigger output is shorted or overloaded (driver current limit)."""
    LED_OPEN = "F_LED_OPEN"
    """LED current below 10 % of set point while it should be on: open circuit."""
    OVERRUN = "F_OVERRUN"
    """Receive buffer overflow: a command line was lost."""


# Commands: verb -> {argument: (kind, required)}. Kinds: "int" or a set of words.
ROLES = ("master", "slave")
COMMANDS: dict[str, dict[str, tuple[object, bool]]] = {
    "ID?": {},
    "STATUS?": {},
    "MODE": {"role": (ROLES, True)},
    "TRAIN": {"period_us": ("int", True), "width_us": ("int", True), "code": (("lfsr20",), False)},
    "LED": {"hz": ("int", True)},
    "START": {},
    "STOP": {},
    "ARM": {},
    "DISARM": {},
    "CLEAR": {},
}
REPLY_VERBS = frozenset(verb.removesuffix("?") for verb in COMMANDS)
"""A reply names its command without the question mark: ``ID?`` -> ``OK ID ...``."""
NOTIFICATIONS = ("FIRE", "COUNT", "FAULT", "BOOT")

# Limits the box enforces (E_ARGUMENT outside them); the station model is stricter.
PERIOD_RANGE_US = (100, 1_000_000)
LED_RANGE_HZ = (0, 100_000)


@dataclass(frozen=True)
class Command:
    """A host -> box command: ``VERB key=value ...``."""

    verb: str
    args: dict[str, str | int] = field(default_factory=dict)


@dataclass(frozen=True)
class Reply:
    """A box -> host answer to the last command: ``OK`` with fields, or ``ERR`` with a code."""

    ok: bool
    verb: str = ""
    """Verb of the command answered (OK replies)."""
    fields: dict[str, str | int] = field(default_factory=dict)
    code: ErrorCode | None = None
    text: str = ""


@dataclass(frozen=True)
class Notification:
    """An unsolicited box -> host line: ``!KIND key=value ...`` or ``!FAULT CODE text``."""

    kind: str
    fields: dict[str, str | int] = field(default_factory=dict)
    code: FaultCode | None = None
    text: str = ""


def _check_line(line: str) -> str:
    if len(line) > MAX_LINE:
        raise ProtocolError(f"line of {len(line)} characters exceeds {MAX_LINE}: {line[:40]!r}...")
    if not line:
        raise ProtocolError("empty line")
    if any(not (" " <= ch <= "~") for ch in line):
        raise ProtocolError(f"non-printable or non-ASCII character in {line!r}")
    if line != line.strip() or "  " in line:
        raise ProtocolError(f"extra whitespace in {line!r}")
    return line


def _value(text: str) -> str | int:
    return int(text) if re.fullmatch(r"[+-]?[0-9]+", text) else text


def _pairs(tokens: list[str], line: str) -> dict[str, str | int]:
    out: dict[str, str | int] = {}
    for token in tokens:
        key, sep, value = token.partition("=")
        if not sep or not _KEY.fullmatch(key) or not _VALUE.fullmatch(value):
            raise ProtocolError(f"{token!r} is not key=value in {line!r}")
        if key in out:
            raise ProtocolError(f"key {key!r} repeated in {line!r}")
        out[key] = _value(value)
    return out


def parse_command(line: str) -> Command:
    """Parse and validate a command line (the box's side). Raises :class:`ProtocolError`.

    The error's ``code`` says which ``ERR`` code the box answers with.
    """
    _check_line(line)
    verb, *rest = line.split(" ")
    if not _TOKEN.fullmatch(verb):
        raise _coded(ErrorCode.SYNTAX, f"bad command word {verb!r}")
    if verb not in COMMANDS:
        raise _coded(ErrorCode.UNKNOWN, f"unknown command {verb!r}")
    try:
        args = _pairs(rest, line)
    except ProtocolError as error:
        raise _coded(ErrorCode.SYNTAX, str(error)) from None
    spec = COMMANDS[verb]
    for key in args:
        if key not in spec:
            raise _coded(ErrorCode.ARGUMENT, f"{verb} takes no argument {key!r}")
    for key, (kind, required) in spec.items():
        if key not in args:
            if required:
                raise _coded(ErrorCode.ARGUMENT, f"{verb} needs {key}=")
            continue
        value = args[key]
        if kind == "int" and not isinstance(value, int):
            raise _coded(ErrorCode.ARGUMENT, f"{key} must be an integer, got {value!r}")
        if isinstance(kind, tuple) and value not in kind:
            raise _coded(ErrorCode.ARGUMENT, f"{key} must be one of {'|'.join(kind)}, got {value!r}")
    _check_ranges(verb, args)
    return Command(verb, args)


def _check_ranges(verb: str, args: dict[str, str | int]) -> None:
    if verb == "TRAIN":
        period, width = int(args["period_us"]), int(args["width_us"])
        low, high = PERIOD_RANGE_US
        if not low <= period <= high:
            raise _coded(ErrorCode.ARGUMENT, f"period_us={period} outside {low}..{high}")
        if width < 1 or 4 * width > period:
            raise _coded(ErrorCode.ARGUMENT,
                         f"width_us={width} must be 1..period_us/4 (a 1 bit is 2*width_us)")
    if verb == "LED":
        low, high = LED_RANGE_HZ
        if not low <= int(args["hz"]) <= high:
            raise _coded(ErrorCode.ARGUMENT, f"hz={args['hz']} outside {low}..{high}")


def _coded(code: ErrorCode, message: str) -> ProtocolError:
    return ProtocolError(message, code)


def parse_reply(line: str) -> Reply | Notification:
    """Parse a box -> host line (the host's side). Raises :class:`ProtocolError`."""
    _check_line(line)
    head, _, rest = line.partition(" ")
    if head == "OK":
        verb, *tokens = rest.split(" ") if rest else [""]
        if verb not in REPLY_VERBS:
            raise ProtocolError(f"OK for unknown command {verb!r} in {line!r}")
        return Reply(ok=True, verb=verb, fields=_pairs(tokens, line))
    if head == "ERR":
        code, _, text = rest.partition(" ")
        try:
            return Reply(ok=False, code=ErrorCode(code), text=text)
        except ValueError:
            raise ProtocolError(f"unknown error code {code!r} in {line!r}") from None
    if head.startswith("!") and head[1:] in NOTIFICATIONS:
        kind = head[1:]
        if kind == "FAULT":
            code, _, text = rest.partition(" ")
            try:
                return Notification(kind, code=FaultCode(code), text=text)
            except ValueError:
                raise ProtocolError(f"unknown fault code {code!r} in {line!r}") from None
        return Notification(kind, fields=_pairs(rest.split(" ") if rest else [], line))
    raise ProtocolError(f"not a reply or notification: {line!r}")


def _join(head: str, fields: dict[str, str | int]) -> str:
    parts = [head, *(f"{k}={v}" for k, v in fields.items())]
    return " ".join(parts)


def _encode(line: str) -> bytes:
    if len(line) > MAX_LINE:
        raise ValueError(f"line of {len(line)} characters exceeds the protocol's {MAX_LINE}: {line[:40]!r}")
    return (line + "\n").encode("ascii")


def format_command(command: Command) -> bytes:
    return _encode(_join(command.verb, command.args))


def format_reply(reply: Reply) -> bytes:
    if reply.ok:
        line = _join(f"OK {reply.verb}", reply.fields)
    else:
        assert reply.code is not None
        line = f"ERR {reply.code.value} {_sanitize(reply.text)}"[:MAX_LINE].rstrip()
    return _encode(line)


def format_notification(note: Notification) -> bytes:
    if note.kind == "FAULT":
        assert note.code is not None
        line = f"!FAULT {note.code.value} {_sanitize(note.text)}"[:MAX_LINE].rstrip()
    else:
        line = _join(f"!{note.kind}", note.fields)
    return _encode(line)


def _sanitize(text: str) -> str:
    text = "".join(ch if " " <= ch <= "~" else "?" for ch in text)
    return " ".join(text.split())


class LineSplitter:
    """Bytes in, complete lines out; ``\\n`` ends a line, a ``\\r`` before it is dropped.

    Overlong lines are not kept: once a line passes ``MAX_LINE`` its bytes are
    discarded up to the next ``\\n`` and reported as one :class:`ProtocolError`
    in its place, so garbage cannot grow the buffer or hide the next good line.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self._overlong = False

    def feed(self, data: bytes) -> list[str | ProtocolError]:
        out: list[str | ProtocolError] = []
        for piece in data.split(b"\n")[:-1] if b"\n" in data else []:
            out.append(self._finish(piece))
        tail = data.rsplit(b"\n", 1)[-1] if b"\n" in data else data
        self._take(tail)
        return out

    def _take(self, data: bytes) -> None:
        if self._overlong:
            return
        self._buffer += data
        if len(self._buffer) > MAX_LINE + 1:
            self._overlong = True
            self._buffer.clear()

    def _finish(self, piece: bytes) -> str | ProtocolError:
        self._take(piece)
        if self._overlong:
            self._overlong = False
            return ProtocolError(f"line longer than {MAX_LINE} characters discarded")
        raw = bytes(self._buffer).removesuffix(b"\r")
        self._buffer.clear()
        try:
            return raw.decode("ascii")
        except UnicodeDecodeError:
            return ProtocolError(f"non-ASCII bytes on the line: {raw[:40]!r}")
