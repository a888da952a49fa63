"""The pulse-box protocol parser and formatter, fed bytes and lines (no I/O)."""

import pytest

from fieldrig.pulsebox.protocol import (
    MAX_LINE,
    Command,
    ErrorCode,
    FaultCode,
    LineSplitter,
    Notification,
    ProtocolError,
    Reply,
    format_command,
    format_notification,
    format_reply,
    parse_command,
    parse_reply,
)


def test_commands_round_trip_through_bytes():
    for command in [Command("ID?"), Command("MODE", {"role": "slave"}),
                    Command("TRAIN", {"period_us": 1000, "width_us": 100, "code": "lfsr20"}),
                    Command("LED", {"hz": 1000}), Command("ARM")]:
        data = format_command(command)
        assert data.endswith(b"\n")
        (line,) = LineSplitter().feed(data)
        assert parse_command(line) == command


def test_replies_and_notifications_round_trip():
    messages = [Reply(ok=True, verb="STATUS", fields={"state": "armed", "pulses": 12}),
                Reply(ok=False, code=ErrorCode.STATE, text="TRAIN needs state idle"),
                Notification("FIRE", {"pulse": 5, "offset_us": 321}),
                Notification("COUNT", {"pulses": 1000}),
                Notification("FAULT", code=FaultCode.REF_LOST, text="no reference edge")]
    for message in messages:
        data = format_reply(message) if isinstance(message, Reply) else format_notification(message)
        assert parse_reply(data.decode().rstrip("\n")) == message


@pytest.mark.parametrize(("line", "code"), [
    ("FOO", ErrorCode.UNKNOWN),
    ("arm", ErrorCode.SYNTAX),
    ("ARM  ", ErrorCode.SYNTAX),
    ("TRAIN period_us=1000", ErrorCode.ARGUMENT),
    ("TRAIN period_us=1000 width_us=300", ErrorCode.ARGUMENT),  # a 1 bit would not fit
    ("TRAIN period_us=10 width_us=1", ErrorCode.ARGUMENT),
    ("TRAIN period_us=abc width_us=100", ErrorCode.ARGUMENT),
    ("TRAIN period_us=1000 width_us=100 width_us=100", ErrorCode.SYNTAX),
    ("MODE role=boss", ErrorCode.ARGUMENT),
    ("LED hz=1000 colour=red", ErrorCode.ARGUMENT),
    ("ARM now", ErrorCode.SYNTAX),
    ("LED hz=1000\x00", ErrorCode.SYNTAX),
    ("LED hz=" + "9" * MAX_LINE, ErrorCode.SYNTAX),
])
def test_bad_commands_name_their_error_code(line, code):
    with pytest.raises(ProtocolError) as error:
        parse_command(line)
    assert error.value.code == code


@pytest.mark.parametrize("line", ["OK", "OK FOO a=1", "ERR E_NOPE x", "!FAULT F_NOPE x",
                                  "!WHAT a=1", "hello", "OK STATUS pulses"])
def test_host_rejects_malformed_box_lines(line):
    with pytest.raises(ProtocolError):
        parse_reply(line)


def test_splitter_handles_fragments_crlf_garbage_and_overlong_lines():
    splitter = LineSplitter()
    assert splitter.feed(b"OK I") == []
    assert splitter.feed(b"D model=x\r\n!COUNT pul") == ["OK ID model=x"]
    assert splitter.feed(b"ses=1000\n") == ["!COUNT pulses=1000"]
    out = splitter.feed(b"\xff\xfe\n")
    assert len(out) == 1 and isinstance(out[0], ProtocolError)
    out = splitter.feed(b"x" * (3 * MAX_LINE) + b"\nOK ARM pulse=0\n")
    assert isinstance(out[0], ProtocolError) and "longer" in str(out[0])
    assert out[1] == "OK ARM pulse=0"


def test_formatter_refuses_lines_the_firmware_cannot_buffer():
    with pytest.raises(ValueError, match="exceeds"):
        format_command(Command("LED", {"hz": "9" * MAX_LINE}))
