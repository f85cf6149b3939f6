"""Encoder and parser of the project's own line protocol (``l3d``), see ``PROTOCOL.md``.

Pure functions, no I/O: the driver, the emulator and the tests share them. The reference
firmware has its own C implementation (``firmware/l3d_core.c``) of the same grammar.

A frame is ``PAYLOAD*HH`` followed by ``\\n`` (``\\r\\n`` from the device), where ``HH`` is the
CRC-8 (polynomial 0x07, initial value 0, upper-case hex) of the payload bytes. Payloads are
printable ASCII, at most :data:`MAX_PAYLOAD` bytes.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from hardware.errors import FrameError

#: Protocol revision announced in the banner (``READY l3d/2 ...``) and by ``VER``; revision 2
#: added the gamma curve (``GAM``, the ``gam`` state field, capability ``gamma``).
PROTOCOL_VERSION = 2
#: Longest payload (bytes before ``*HH``); a longer line is answered with error 5.
MAX_PAYLOAD = 80
#: Largest sequence number; sequence numbers run 1..MAX_SEQ and wrap to 1 (0 is never used).
MAX_SEQ = 65535
#: Largest numeric argument or error code.
MAX_UINT = 65535

E_CHECKSUM = 1
E_SYNTAX = 2
E_UNKNOWN = 3
E_RANGE = 4
E_TOO_LONG = 5
#: Error codes and their standard texts.
ERROR_TEXTS: dict[int, str] = {
    E_CHECKSUM: "checksum",
    E_SYNTAX: "syntax",
    E_UNKNOWN: "unknown command",
    E_RANGE: "out of range",
    E_TOO_LONG: "line too long",
}

REPLY_KINDS = ("OK", "ERR", "READY", "EVT")

_UINT = re.compile(rb"0|[1-9][0-9]{0,4}")
_VERB = re.compile(rb"[A-Z]{1,8}")
_KEY = re.compile(rb"[a-z_]{1,12}")
_VALUE = re.compile(rb"[!-)+-<>-~]{1,32}")  # printable, no space, '*' or '='
_NAME = re.compile(rb"[!-)+-<>-~]{1,16}")
_TEXT = re.compile(rb"[ -)+-~]{1,40}")  # printable incl. space, no '*'


def crc8(data: bytes) -> int:
    """CRC-8 with polynomial 0x07 and initial value 0 (CRC-8/SMBUS).

    Parameters
    ----------
    data : bytes
        The payload.

    Returns
    -------
    int
        The checksum, 0..255.
    """
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


@dataclass(frozen=True)
class Request:
    """A host request: ``<seq> <VERB>[ <arg>]...``.

    Parameters
    ----------
    seq : int
        Sequence number, 1..65535; the reply echoes it.
    verb : str
        Command, 1–8 upper-case letters (``VER``, ``GET``, ``PWR``, ``PWM``, ``GAM``).
    args : tuple of int
        Unsigned decimal arguments, 0..65535 each, at most 4.
    """

    seq: int
    verb: str
    args: tuple[int, ...] = ()


@dataclass(frozen=True)
class Reply:
    """A device line: ``OK``, ``ERR``, ``READY`` banner or ``EVT`` event.

    Parameters
    ----------
    kind : str
        One of ``OK``, ``ERR``, ``READY``, ``EVT``.
    seq : int or None
        Echoed sequence number (``OK``/``ERR``); ``None`` for ``ERR -`` (the request could not
        be attributed), ``READY`` and ``EVT``.
    code : int or None
        Error code (``ERR`` only).
    text : str
        Error text (``ERR``), protocol tag (``READY``, e.g. ``l3d/2``) or event name (``EVT``).
    fields : tuple of (str, str)
        ``key=value`` pairs in order (``OK``, ``READY``, ``EVT``).
    """

    kind: str
    seq: int | None = None
    code: int | None = None
    text: str = ""
    fields: tuple[tuple[str, str], ...] = field(default_factory=tuple)

    def get(self, key: str, default: str | None = None) -> str | None:
        """Value of field ``key`` (first occurrence), or ``default``."""
        for k, v in self.fields:
            if k == key:
                return v
        return default


def _frame(payload: bytes, terminator: bytes) -> bytes:
    if len(payload) > MAX_PAYLOAD:
        raise FrameError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}", E_TOO_LONG)
    return payload + b"*%02X" % crc8(payload) + terminator


def _unframe(line: bytes) -> bytes:
    """Check length, characters and checksum of one line; return the payload."""
    if line.endswith(b"\n"):
        line = line[:-1]
    if line.endswith(b"\r"):
        line = line[:-1]
    if len(line) > MAX_PAYLOAD + 3:
        raise FrameError(f"line of {len(line)} bytes is too long", E_TOO_LONG)
    star = line.rfind(b"*")
    if star < 0 or len(line) - star != 3:
        raise FrameError("no '*HH' checksum at the end of the line", E_CHECKSUM)
    payload, hexsum = line[:star], line[star + 1 :]
    if not re.fullmatch(rb"[0-9A-F]{2}", hexsum):
        raise FrameError(f"checksum {hexsum!r} is not two upper-case hex digits", E_CHECKSUM)
    if int(hexsum, 16) != crc8(payload):
        raise FrameError("checksum mismatch", E_CHECKSUM)
    if not payload or any(b < 0x20 or b > 0x7E for b in payload):
        raise FrameError("payload is empty or not printable ASCII", E_SYNTAX)
    return payload


def _uint(token: bytes, what: str, lo: int = 0) -> int:
    if not _UINT.fullmatch(token) or not lo <= int(token) <= MAX_UINT:
        raise FrameError(f"{what} {token!r} is not an integer {lo}..{MAX_UINT}", E_SYNTAX)
    return int(token)


def _check_fields(fields: tuple[tuple[str, str], ...]) -> bytes:
    out = b""
    for key, value in fields:
        k, v = key.encode("ascii"), value.encode("ascii")
        if not _KEY.fullmatch(k) or not _VALUE.fullmatch(v):
            raise FrameError(f"invalid field {key!r}={value!r}", E_SYNTAX)
        out += b" " + k + b"=" + v
    return out


def _parse_fields(tokens: list[bytes]) -> tuple[tuple[str, str], ...]:
    fields = []
    for token in tokens:
        key, eq, value = token.partition(b"=")
        if not eq or not _KEY.fullmatch(key) or not _VALUE.fullmatch(value):
            raise FrameError(f"invalid field {token!r}", E_SYNTAX)
        fields.append((key.decode(), value.decode()))
    return tuple(fields)


def encode_request(request: Request) -> bytes:
    """Encode a request as one line ending in ``\\n``.

    Parameters
    ----------
    request : Request
        The request; its fields are validated.

    Returns
    -------
    bytes
        The frame, e.g. ``b"7 PWM 512 250*24\\n"``.

    Raises
    ------
    FrameError
        If a field is outside the grammar.
    """
    if not 1 <= request.seq <= MAX_SEQ:
        raise FrameError(f"sequence number {request.seq} is outside 1..{MAX_SEQ}", E_SYNTAX)
    verb = request.verb.encode("ascii", "replace")
    if not _VERB.fullmatch(verb):
        raise FrameError(f"verb {request.verb!r} is not 1-8 upper-case letters", E_SYNTAX)
    if len(request.args) > 4 or any(not 0 <= a <= MAX_UINT for a in request.args):
        raise FrameError(f"arguments {request.args} are not up to 4 integers 0..65535", E_SYNTAX)
    payload = b"%d %s" % (request.seq, verb) + b"".join(b" %d" % a for a in request.args)
    return _frame(payload, b"\n")


def parse_request(line: bytes) -> Request:
    """Parse one request line (as the device does).

    Parameters
    ----------
    line : bytes
        One line, with or without its terminator.

    Returns
    -------
    Request

    Raises
    ------
    FrameError
        With ``code`` set to the error the device answers with, and ``seq`` set where the
        sequence number could be read (``None`` otherwise).
    """
    payload = _unframe(line)
    tokens = payload.split(b" ")
    if len(tokens) < 2 or len(tokens) > 6:
        raise FrameError("expected '<seq> <VERB> [args]'", E_SYNTAX)
    seq = _uint(tokens[0], "sequence number", lo=1)
    try:
        if not _VERB.fullmatch(tokens[1]):
            raise FrameError(f"verb {tokens[1]!r} is not 1-8 upper-case letters", E_SYNTAX)
        args = tuple(_uint(t, "argument") for t in tokens[2:])
    except FrameError as exc:
        raise FrameError(str(exc), exc.code, seq) from None
    return Request(seq, tokens[1].decode(), args)


def encode_reply(reply: Reply) -> bytes:
    """Encode a device line, ending in ``\\r\\n``.

    Parameters
    ----------
    reply : Reply
        The line to encode.

    Returns
    -------
    bytes

    Raises
    ------
    FrameError
        If a field is outside the grammar.
    """
    kind = reply.kind
    if kind == "OK":
        if reply.seq is None or not 1 <= reply.seq <= MAX_SEQ:
            raise FrameError("OK needs a sequence number 1..65535", E_SYNTAX)
        payload = b"OK %d" % reply.seq + _check_fields(reply.fields)
    elif kind == "ERR":
        seq = b"-" if reply.seq is None else b"%d" % reply.seq
        if reply.seq is not None and not 1 <= reply.seq <= MAX_SEQ:
            raise FrameError("ERR sequence number outside 1..65535", E_SYNTAX)
        code = reply.code if reply.code is not None else -1
        text = reply.text.encode("ascii", "replace")
        if not 0 <= code <= MAX_UINT or not _TEXT.fullmatch(text) or reply.fields:
            raise FrameError("ERR needs a code 0..65535 and a printable text", E_SYNTAX)
        payload = b"ERR %s %d %s" % (seq, code, text)
    elif kind in ("READY", "EVT"):
        name = reply.text.encode("ascii", "replace")
        if not _NAME.fullmatch(name) or reply.seq is not None or reply.code is not None:
            raise FrameError(f"{kind} needs a name token and no seq/code", E_SYNTAX)
        payload = kind.encode() + b" " + name + _check_fields(reply.fields)
    else:
        raise FrameError(f"unknown reply kind {kind!r}", E_SYNTAX)
    return _frame(payload, b"\r\n")


def parse_reply(line: bytes) -> Reply:
    """Parse one device line (as the driver does).

    Parameters
    ----------
    line : bytes
        One line, with or without its terminator.

    Returns
    -------
    Reply

    Raises
    ------
    FrameError
        If the line is not a valid frame (noise, corrupted, truncated).
    """
    payload = _unframe(line)
    tokens = payload.split(b" ")
    kind = tokens[0].decode()
    if kind == "OK":
        if len(tokens) < 2:
            raise FrameError("OK without sequence number", E_SYNTAX)
        return Reply("OK", seq=_uint(tokens[1], "sequence number", 1),
                     fields=_parse_fields(tokens[2:]))
    if kind == "ERR":
        parts = payload.split(b" ", 3)
        if len(parts) != 4:
            raise FrameError("ERR needs '<seq> <code> <text>'", E_SYNTAX)
        seq = None if parts[1] == b"-" else _uint(parts[1], "sequence number", 1)
        code = _uint(parts[2], "error code")
        if not _TEXT.fullmatch(parts[3]):
            raise FrameError("ERR text is not printable", E_SYNTAX)
        return Reply("ERR", seq=seq, code=code, text=parts[3].decode())
    if kind in ("READY", "EVT"):
        if len(tokens) < 2 or not _NAME.fullmatch(tokens[1]):
            raise FrameError(f"{kind} without a name", E_SYNTAX)
        return Reply(kind, text=tokens[1].decode(), fields=_parse_fields(tokens[2:]))
    raise FrameError(f"unknown line kind {tokens[0][:8]!r}", E_SYNTAX)
