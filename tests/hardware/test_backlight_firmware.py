"""Reference firmware: the AVR build fits the chip; its portable core matches the Python model."""

from __future__ import annotations

import os
import re
import select
import subprocess
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hardware import codec
from hardware.emulator import L3DDevice
from tests.support import require_tool

FIRMWARE = Path(__file__).resolve().parents[2] / "hardware" / "firmware"


def test_avr_build_fits_the_atmega328p(tmp_path: Path):
    require_tool("avr-gcc", "apt-get install gcc-avr avr-libc")
    proc = subprocess.run(
        ["make", "-C", str(FIRMWARE), f"BUILD={tmp_path}"], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = re.search(r"flash (\d+)/(\d+) bytes, ram (\d+)/(\d+) bytes", proc.stdout)
    assert m, proc.stdout
    flash, flash_max, ram, ram_max = map(int, m.groups())
    assert 0 < flash <= flash_max and 0 < ram <= ram_max
    hex_lines = (tmp_path / "l3d.hex").read_text().splitlines()
    assert hex_lines[0].startswith(":") and hex_lines[-1] == ":00000001FF"


def test_host_build_is_warning_free(host_core: Path):
    assert host_core.is_file() and os.access(host_core, os.X_OK)


class _Core:
    """The host build on pipes, for lock-step comparison with the Python model."""

    def __init__(self, binary: Path) -> None:
        self.proc = subprocess.Popen(
            [str(binary)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, bufsize=0
        )
        self.buf = b""
        banner = self.line()
        assert codec.parse_reply(banner).kind == "READY"

    def line(self, timeout: float = 5.0) -> bytes:
        assert self.proc.stdout is not None
        while b"\n" not in self.buf:
            ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
            assert ready, "host core did not answer"
            data = os.read(self.proc.stdout.fileno(), 4096)
            assert data, f"host core exited with {self.proc.wait()}"
            self.buf += data
        line, _, self.buf = self.buf.partition(b"\n")
        return line + b"\n"

    def ask(self, data: bytes) -> list[bytes]:
        sync = codec.encode_request(codec.Request(65535, "VER"))
        assert self.proc.stdin is not None
        self.proc.stdin.write(data + sync)
        out = []
        while True:
            line = self.line()
            if line.startswith(b"OK 65535 proto="):
                return out
            out.append(line)

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        assert self.proc.wait(5) == 0  # ASan/UBSan findings make it exit non-zero


@pytest.fixture(scope="module")
def core(host_core: Path):
    c = _Core(host_core)
    yield c
    c.close()


def _normalise(line: bytes) -> object:
    try:
        reply = codec.parse_reply(line)
    except ValueError:
        return ("unparsable", line)
    fields = tuple((k, v) for k, v in reply.fields if k not in ("up", "out", "fw", "caps"))
    return (reply.kind, reply.seq, reply.code, reply.text, fields)


def _valid_line() -> st.SearchStrategy[bytes]:
    verbs = st.sampled_from(["VER", "GET", "PWR", "PWM", "GAM", "FOO", "PW"])
    args = st.lists(st.one_of(st.integers(0, 70000), st.integers(95, 305)), max_size=5)
    return st.builds(
        lambda seq, verb, a: (
            b"%d %s" % (seq, verb.encode()) + b"".join(b" %d" % x for x in a)
        ),
        # 65534 and 65535 are the harness's own GET and VER sync requests: a generated copy of
        # one would end ``ask`` early and desynchronise every later example
        st.integers(0, 70000).filter(lambda s: s not in (65534, 65535)),
        verbs,
        args,
    ).map(lambda p: p + b"*%02X" % codec.crc8(p))


LINES = st.one_of(
    _valid_line(),
    _valid_line().map(lambda b: b.replace(b" ", b"  ", 1)),
    st.binary(max_size=100),
    st.text(alphabet="0123456789 *ABCDEFGPRVWMOK\r", max_size=30).map(str.encode),
).map(lambda b: b.replace(b"\n", b""))


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(LINES, min_size=1, max_size=4))
def test_firmware_core_answers_like_the_python_model(core: _Core, lines: list[bytes]):
    """Random and near-valid lines get identical replies from l3d_core.c and L3DDevice."""
    model = L3DDevice()
    model.level, model.power, model.gamma = _state(core)
    got: list[bytes] = []
    model.emit = got.append
    data = b"".join(line + b"\n" for line in lines)
    buf = bytearray(data)
    for unit in model.split(buf):
        model.handle(unit)
    assert [_normalise(x) for x in core.ask(data)] == [_normalise(x) for x in got]


def _state(core: _Core) -> tuple[int, bool, int]:
    lines = core.ask(codec.encode_request(codec.Request(65534, "GET")))
    reply = codec.parse_reply(lines[-1])
    return int(reply.get("lvl") or 0), reply.get("pwr") == "1", int(reply.get("gam") or 0)
