"""The driver over the l3d protocol, against the Python model and the firmware itself.

Every test here runs three times (``l3d_backend``): against :class:`L3DDevice`, against the
firmware's ``l3d_core.c`` compiled for the host, and against the AVR firmware in a simulated
ATmega328P (:class:`hardware.avrsim.AVRDevice`), all behind a pseudo-terminal driven by the
real :class:`serial.Serial`.
"""

from __future__ import annotations

import math
import threading
import time

import pytest
import serial

from hardware import codec
from hardware.driver import Backlight
from hardware.errors import DeviceError


def test_open_reads_banner_and_version(light: Backlight, firmware_version: str):
    assert light.info is not None
    assert light.info.protocol == "l3d/2"
    assert light.info.pwm_max == 1023
    assert "fade" in light.info.capabilities
    assert light.info.firmware == firmware_version
    assert light.stats.banners == 1


def test_every_command(light: Backlight):
    st = light.status()
    assert (st.power, st.level, st.output) == (False, 0, 0)
    assert st.uptime_s is not None and st.uptime_s >= 0
    st = light.set_brightness(70)
    assert st.level == round(0.7 * 1023) and not st.power and st.output == 0
    assert st.brightness == pytest.approx(70, abs=100 / 1023)
    st = light.on()
    assert st.power and st.output == st.brightness
    light.brightness = 25.0
    assert light.brightness == pytest.approx(25, abs=0.1)
    assert light.power is True
    light.power = False
    assert light.power is False and light.status().output == 0
    st = light.set_brightness(0.01)  # above zero lights at least one step
    assert st.level == 1
    light.on()
    assert light.set_brightness(100).output == 100.0


def test_fade(light: Backlight):
    light.set_brightness(100)
    light.on()
    t0 = time.monotonic()
    st = light.set_brightness(0, fade=0.4)
    assert st.level == 0
    mids = []
    while time.monotonic() - t0 < 0.3:
        mids.append(light.status().output)
    assert any(0 < m < 100 for m in mids), mids
    time.sleep(0.25)
    assert light.status().output == 0


@pytest.mark.parametrize("bad", [-0.1, 100.5, math.nan, math.inf, "50", None, True])
def test_invalid_brightness_sends_nothing(light: Backlight, l3d_emulator, bad):
    before = l3d_emulator.stats.requests
    with pytest.raises(ValueError, match="brightness"):
        light.set_brightness(bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        light.brightness = bad  # type: ignore[assignment]
    assert l3d_emulator.stats.requests == before


@pytest.mark.parametrize("bad", [-1, 61, math.nan])
def test_invalid_fade_sends_nothing(light: Backlight, l3d_emulator, bad):
    before = l3d_emulator.stats.requests
    with pytest.raises(ValueError, match="fade"):
        light.set_power(True, fade=bad)
    assert l3d_emulator.stats.requests == before


def test_device_error_is_reported(light: Backlight):
    with pytest.raises(DeviceError, match="out of range") as err:
        light.protocol.exchange("PWM", 5000)
    assert err.value.code == codec.E_RANGE
    with pytest.raises(DeviceError, match="unknown command"):
        light.protocol.exchange("FOO")
    assert light.status().level == 0  # still in sync


def test_threads_share_one_backlight(light: Backlight):
    errors: list[BaseException] = []

    def worker(k: int) -> None:
        try:
            for i in range(25):
                light.set_brightness((k * 25 + i) % 101)
                light.status()
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert light.stats.stale == 0 and light.stats.timeouts == 0
    assert all(a == b for a, b in light.protocol.accepted)


# --- the wire protocol itself, with a raw serial.Serial -----------------------------------
def _raw(port: str) -> serial.Serial:
    ser = serial.Serial(port, 57600, timeout=1.0)
    line = ser.read_until(b"\n")
    assert codec.parse_reply(line).kind == "READY", line
    return ser


def _ask(ser: serial.Serial, data: bytes) -> codec.Reply:
    ser.write(data)
    line = ser.read_until(b"\n")
    assert line.endswith(b"\r\n"), line
    return codec.parse_reply(line)


def _req(seq: int, verb: str, *args: int) -> bytes:
    return codec.encode_request(codec.Request(seq, verb, args))


def test_wire_replies_echo_sequence_and_codes(l3d_emulator):
    with _raw(l3d_emulator.port) as ser:
        r = _ask(ser, _req(41, "VER"))
        assert (r.kind, r.seq, r.get("proto"), r.get("pwm_max")) == ("OK", 41, "2", "1023")
        r = _ask(ser, _req(65535, "PWM", 1023, 0))
        assert (r.kind, r.seq, r.get("lvl"), r.get("pwr")) == ("OK", 65535, "1023", "0")
        r = _ask(ser, _req(3, "PWR", 1))
        assert (r.seq, r.get("pwr"), r.get("out")) == (3, "1", "1023")
        assert _ask(ser, b"4 GET*00\n") == codec.Reply("ERR", None, 1, "checksum")
        assert _ask(ser, _req(5, "PWR", 2)) == codec.Reply("ERR", 5, 4, "out of range")
        assert _ask(ser, _req(6, "PWM", 1, 60001)) == codec.Reply("ERR", 6, 4, "out of range")
        assert _ask(ser, _req(7, "GET", 1)) == codec.Reply("ERR", 7, 2, "syntax")
        assert _ask(ser, _req(8, "PWM")) == codec.Reply("ERR", 8, 2, "syntax")
        assert _ask(ser, _req(9, "BLINK")) == codec.Reply("ERR", 9, 3, "unknown command")
        assert _ask(ser, b"A" * 200 + b"\n") == codec.Reply("ERR", None, 5, "line too long")
        # CR is ignored; garbage then a valid line: the valid line is answered
        r = _ask(ser, b"\x00\xff junk\r\n" + _req(10, "GET").replace(b"\n", b"\r\n"))
        assert r.kind == "ERR" and r.seq is None
        r = codec.parse_reply(ser.read_until(b"\n"))
        assert (r.kind, r.seq, r.get("lvl")) == ("OK", 10, "1023")


def test_wire_partial_lines_are_assembled(l3d_emulator):
    with _raw(l3d_emulator.port) as ser:
        frame = _req(12, "GET")
        for i in range(0, len(frame), 3):
            ser.write(frame[i : i + 3])
            ser.flush()
            time.sleep(0.005)
        r = codec.parse_reply(ser.read_until(b"\n"))
        assert (r.kind, r.seq) == ("OK", 12)
