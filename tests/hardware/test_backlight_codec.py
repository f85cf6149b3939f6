"""The l3d line codec: examples and properties (hypothesis)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware import codec
from hardware.errors import FrameError

VERBS = st.from_regex(r"\A[A-Z]{1,8}\Z")
UINT = st.integers(0, codec.MAX_UINT)
SEQ = st.integers(1, codec.MAX_SEQ)
KEY = st.from_regex(r"\A[a-z_]{1,12}\Z")
VALUE = st.text(
    alphabet=st.characters(min_codepoint=0x21, max_codepoint=0x7E, exclude_characters="*="),
    min_size=1,
    max_size=8,
)
NAME = VALUE
TEXT = st.text(
    alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E, exclude_characters="*"),
    min_size=1,
    max_size=20,
)
FIELDS = st.lists(st.tuples(KEY, VALUE), max_size=3).map(tuple)


def test_crc8_check_value():
    # CRC-8/SMBUS check value of "123456789" is 0xF4.
    assert codec.crc8(b"123456789") == 0xF4
    assert codec.crc8(b"") == 0


def test_encode_example():
    assert codec.encode_request(codec.Request(7, "PWM", (512, 250))) == b"7 PWM 512 250*24\n"
    line = codec.encode_reply(codec.Reply("OK", 7, fields=(("pwr", "1"),)))
    assert line.endswith(b"\r\n") and line.startswith(b"OK 7 pwr=1*")


@pytest.mark.parametrize(
    ("line", "code"),
    [
        (b"7 GET\n", codec.E_CHECKSUM),
        (b"7 GET*00\n", codec.E_CHECKSUM),
        (b"7 GET*zz\n", codec.E_CHECKSUM),
        (b"x" * 90 + b"\n", codec.E_TOO_LONG),
    ],
)
def test_parse_request_rejects(line: bytes, code: int):
    with pytest.raises(FrameError) as err:
        codec.parse_request(line)
    assert err.value.code == code


def test_parse_request_reports_seq_of_bad_argument():
    payload = b"9 PWM 0012"
    line = payload + b"*%02X\n" % codec.crc8(payload)
    with pytest.raises(FrameError) as err:
        codec.parse_request(line)
    assert (err.value.code, err.value.seq) == (codec.E_SYNTAX, 9)


@given(SEQ, VERBS, st.lists(UINT, max_size=4).map(tuple))
def test_request_round_trip(seq: int, verb: str, args: tuple[int, ...]):
    request = codec.Request(seq, verb, args)
    assert codec.parse_request(codec.encode_request(request)) == request


@given(
    st.one_of(
        st.builds(codec.Reply, st.just("OK"), SEQ, st.none(), st.just(""), FIELDS),
        st.builds(codec.Reply, st.just("ERR"), st.one_of(st.none(), SEQ), UINT, TEXT),
        st.builds(codec.Reply, st.sampled_from(["READY", "EVT"]), st.none(), st.none(), NAME,
                  FIELDS),
    )
)
def test_reply_round_trip(reply: codec.Reply):
    try:
        line = codec.encode_reply(reply)
    except FrameError as exc:  # only over-long payloads may be refused
        assert exc.code == codec.E_TOO_LONG
        return
    assert codec.parse_reply(line) == reply


@settings(max_examples=300)
@given(st.binary(max_size=120))
def test_random_bytes_never_crash_the_parsers(data: bytes):
    for parse in (codec.parse_request, codec.parse_reply):
        try:
            parse(data)
        except FrameError as exc:
            assert exc.code in codec.ERROR_TEXTS


@given(SEQ, VERBS, st.lists(UINT, max_size=4).map(tuple), st.data())
def test_any_single_byte_change_is_detected(seq, verb, args, data):
    line = codec.encode_request(codec.Request(seq, verb, args))
    i = data.draw(st.integers(0, len(line) - 2))  # keep the newline
    new = data.draw(st.integers(0, 255).filter(lambda b: b != line[i] and b not in b"\r\n"))
    corrupted = line[:i] + bytes([new]) + line[i + 1 :]
    with pytest.raises(FrameError):
        codec.parse_request(corrupted)
