"""The AVR firmware in a simulated ATmega328P: the MOSFET pin's PWM, read from the simulated
Timer1 registers, against the brightness the driver set, gamma and fade included.

The firmware writes the level through its gamma curve to OCR1A (``l3d_curve`` in
``l3d_core.c``, ``pwm_write`` in ``main.c``; at the factory setting, gamma 1.00, OCR1A is the
level itself), fades run in the brightness domain, Timer1 runs in 10-bit fast PWM (TOP 1023),
and level 0 disconnects OC1A and drives PB1 low. So at gamma 1.00 the duty of level L > 0 is
(L + 1) / 1024, and the driver's level is round(percent / 100 * 1023), at least 1 above 0;
with a gamma G, OCR1A is ``hardware.gamma.curve(L, 1023, G)``, the Python emulator's value.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hardware.avrsim import AVRBuild, AVRDevice, PWMSample, parse_pwm_line
from hardware.driver import Backlight
from hardware.emulator import Emulator
from hardware.gamma import curve

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def chip(avr_sim: AVRBuild, fast: dict):
    device = AVRDevice(avr_sim)
    with Emulator(device) as emu, Backlight(emu.port, **fast) as light:
        yield light, device


def _expected(level: int) -> tuple[int, str, float]:
    """(OCR1A, pin mode, duty) the firmware should produce for ``level`` (OCR1A is left as it
    was when the output is disconnected)."""
    if level == 0:
        return 0, "low", 0.0
    return level, "pwm", (level + 1) / 1024


@pytest.mark.parametrize("percent", [0.0, 1.0, 50.0, 100.0, 0.01])
def test_pwm_duty_matches_the_brightness_set(chip, percent: float):
    light, device = chip
    light.on()
    st = light.set_brightness(percent)
    level = max(1, round(percent / 100 * 1023)) if percent > 0 else 0  # the driver's mapping
    assert st.level == level
    ocr, mode, duty = _expected(level)
    pin = device.wait_pwm(lambda s: s.mode == mode and (mode == "low" or s.ocr == ocr))
    assert pin.top == 1023  # Timer1 mode 7: 10-bit fast PWM
    assert pin.duty == pytest.approx(duty, abs=1e-12)
    if percent == 0.0:
        assert pin.duty == 0.0  # OC1A disconnected: not even the 1-count spike of OCR1A = 0
    elif percent < 100 / 1023:
        assert pin.duty == 2 / 1024  # above zero lights at least the first step
    else:
        # one PWM step of quantisation (plus fast PWM's +1 count), never more
        assert abs(pin.duty * 100 - percent) <= 100 * 1.5 / 1024
    if percent == 100.0:
        assert pin.duty == 1.0


def test_power_off_drives_the_gate_low_and_on_restores_the_duty(chip):
    light, device = chip
    light.set_brightness(30)
    light.on()
    lit = device.wait_pwm(lambda s: s.mode == "pwm")
    assert lit.ocr == round(0.3 * 1023)
    light.off()
    assert device.wait_pwm(lambda s: s.mode == "low").duty == 0.0
    light.on()
    assert device.wait_pwm(lambda s: s.mode == "pwm").ocr == lit.ocr


def _fade_samples(device: AVRDevice, start: int, settle: float) -> list[PWMSample]:
    time.sleep(settle)
    return device.pwm_history()[start:]


@pytest.mark.parametrize(("from_pct", "to_pct", "fade_s"), [(100, 0, 0.5), (10, 90, 0.3)])
def test_fade_moves_the_duty_monotonically_over_the_fade_time(chip, from_pct, to_pct, fade_s):
    light, device = chip
    light.set_brightness(from_pct)
    light.on()
    a, b = light._to_level(from_pct), light._to_level(to_pct)
    device.wait_pwm(lambda s: s.mode == "pwm" and s.ocr == a)
    start = len(device.pwm_history())
    light.set_brightness(to_pct, fade=fade_s)
    fade = _fade_samples(device, start, fade_s + 0.3)
    assert fade, "the PWM did not move"
    final_mode = "low" if b == 0 else "pwm"
    assert (fade[-1].mode, fade[-1].ocr if b else 0) == (final_mode, b)
    duties = [s.duty for s in fade]
    step = 1 if b > a else -1
    assert all((y - x) * step >= 0 for x, y in itertools.pairwise(duties)), duties
    assert len({s.ocr for s in fade}) > 50  # a ramp, not a jump
    # The ramp ends fade_s after the command (the firmware's millisecond clock is simulated
    # time) and is linear in the level in between. Its first step comes a few ms late: the
    # firmware's main loop is busy sending the reply (uart_write waits for the UART), so no
    # l3d_tick runs until the ~40-byte reply is out (7 ms at 57600 baud).
    t_last = fade[-1].t_us
    t0 = t_last - fade_s * 1e6
    assert 0 < fade[0].t_us - t0 < 15_000
    for s in fade:
        want = a + (b - a) * (s.t_us - t0) / (fade_s * 1e6)
        assert s.ocr == pytest.approx(want, abs=0.01 * 1023) or s.mode == "low", (s, want)


def test_the_eeprom_keeps_the_state_across_a_reset(avr_sim: AVRBuild, tmp_path: Path,
                                                   fast: dict):
    """Opening the port resets the chip (DTR); the firmware restores power and level from its
    EEPROM and lights the strip before the host says anything."""
    device = AVRDevice(avr_sim, eeprom=tmp_path / "ee.bin")
    with Emulator(device) as emu:
        with Backlight(emu.port, **fast) as light:
            assert "persist" in light.info.capabilities
            light.set_brightness(33)
            light.on()
        time.sleep(0.1)  # the emulator sees the port closed (and resets on the next open)
        boots = emu.stats.boots
        with Backlight(emu.port, **fast) as light:
            assert emu.stats.boots == boots + 1
            booted = device.wait_pwm(lambda s: s.mode == "pwm")
            st = light.status()
    assert st.power and st.level == round(0.33 * 1023) == booted.ocr
    assert booted.t_us < 50_000  # lit by the firmware's own start-up, not by the driver
    image = (tmp_path / "ee.bin").read_bytes()
    assert len(image) == 1024 and image[:2] == b"\xb1\x01"  # magic, power on


def _drive(s: PWMSample) -> tuple[str, int | None]:
    """What the pin does: ("pwm", OCR1A) or ("low", None) (OCR1A does not matter then)."""
    return (s.mode, s.ocr if s.mode == "pwm" else None)


def _dedup(items: list) -> list:
    return [x for i, x in enumerate(items) if i == 0 or x != items[i - 1]]


@pytest.mark.parametrize("gamma", [2.2, 3.0])
def test_pwm_duty_follows_the_gamma_curve(chip, gamma: float):
    light, device = chip
    assert light.set_gamma(gamma).gamma == gamma
    light.on()
    for percent in (0.01, 1.0, 25.0, 50.0, 99.0, 100.0):
        level = light.set_brightness(percent).level
        ocr = curve(level, 1023, round(gamma * 100))
        pin = device.wait_pwm(lambda s, ocr=ocr: s.mode == "pwm" and s.ocr == ocr)
        # the duty of the exact power, within half a count (never 0: above 0 lights)
        exact = 1023 * (level / 1023) ** gamma
        assert abs(pin.ocr - max(exact, 1)) <= 0.51 and pin.top == 1023
        assert pin.duty == pytest.approx((ocr + 1) / 1024, abs=1e-12)
    assert device.wait_pwm(lambda s: s.ocr == 1023).duty == 1.0


def test_the_emulator_and_the_avr_binary_agree_on_ocr1a(chip):
    """A dense sample of levels at three gammas: OCR1A from the simulated Timer1, in order,
    is the Python emulator's curve (every low level, where rounding matters, then a stride)."""
    light, device = chip
    levels = [*range(21), *range(21, 1023, 43), 1022, 1023]
    light.on()
    for g in (150, 220, 300):
        light.protocol.set_level(0, 0, True)
        light.protocol.set_gamma(g)
        device.wait_pwm(lambda s: s.mode == "low")
        start = len(device.pwm_history())
        for level in levels:
            light.protocol.set_level(level, 0, True)
        device.wait_pwm(lambda s: s.mode == "pwm" and s.ocr == 1023)
        seen = _dedup([_drive(s) for s in device.pwm_history()[start - 1:]])
        want = _dedup([("pwm", curve(v, 1023, g)) if v else ("low", None) for v in levels])
        assert seen == want, g


@pytest.mark.parametrize(("from_pct", "to_pct", "fade_s"), [(10, 90, 0.4), (100, 0, 0.3)])
def test_fade_runs_in_the_brightness_domain_through_the_curve(chip, from_pct, to_pct, fade_s):
    """With gamma 2.2 the brightness moves linearly in time and OCR1A follows it through the
    curve: each value is the curve's at a level on the linear ramp, monotonic, ending
    exactly at the target's."""
    light, device = chip
    light.set_gamma(2.2)
    light.set_brightness(from_pct)
    light.on()
    a, b = light._to_level(from_pct), light._to_level(to_pct)
    device.wait_pwm(lambda s: s.mode == "pwm" and s.ocr == curve(a, 1023, 220))
    start = len(device.pwm_history())
    light.set_brightness(to_pct, fade=fade_s)
    fade = _fade_samples(device, start, fade_s + 0.3)
    assert len({s.ocr for s in fade}) > 50  # a ramp, not a jump
    assert _drive(fade[-1]) == (("pwm", curve(b, 1023, 220)) if b else ("low", None))
    step = 1 if b > a else -1
    assert all((y.duty - x.duty) * step >= 0 for x, y in itertools.pairwise(fade))
    # the levels that give each OCR1A value; the ramp's level at the sample's time must be
    # one of them (within 1 % of the range: the firmware's millisecond steps)
    levels_of: dict[int, list[int]] = {}
    for v in range(min(a, b), max(a, b) + 1):
        levels_of.setdefault(curve(v, 1023, 220), []).append(v)
    t0 = fade[-1].t_us - fade_s * 1e6
    for s in fade:
        if s.mode != "pwm":
            continue
        assert s.ocr in levels_of, s
        want = a + (b - a) * (s.t_us - t0) / (fade_s * 1e6)
        lo, hi = min(levels_of[s.ocr]), max(levels_of[s.ocr])
        assert lo - 0.01 * 1023 <= want <= hi + 0.01 * 1023, (s, want, lo, hi)


def test_the_eeprom_keeps_the_gamma_across_a_reset(avr_sim: AVRBuild, tmp_path: Path,
                                                   fast: dict):
    """The firmware restores its gamma at boot and lights the strip through it before the
    host says anything; an EEPROM written by firmware 1.0 (no gamma) boots linear."""
    image = tmp_path / "ee.bin"
    device = AVRDevice(avr_sim, eeprom=image)
    with Emulator(device) as emu:
        with Backlight(emu.port, **fast) as light:
            light.set_gamma(2.5)
            light.set_brightness(40)
            light.on()
        time.sleep(0.1)  # the emulator sees the port closed (and resets on the next open)
        with Backlight(emu.port, **fast) as light:
            booted = device.wait_pwm(lambda s: s.mode == "pwm")
            st = light.status()
    level = round(0.4 * 1023)
    assert (st.gamma, st.level, booted.ocr) == (2.5, level, curve(level, 1023, 250))
    assert booted.t_us < 50_000  # lit by the firmware's own start-up
    assert image.read_bytes()[:6] == b"\xb1\x01" + level.to_bytes(2, "little") + b"\xfa\x00"

    old = tmp_path / "old.bin"  # firmware 1.0's layout: magic, power, level; the rest erased
    old.write_bytes(b"\xb1\x01" + (300).to_bytes(2, "little") + b"\xff" * 1020)
    device = AVRDevice(avr_sim, eeprom=old)
    with Emulator(device) as emu, Backlight(emu.port, **fast) as light:
        assert device.wait_pwm(lambda s: s.mode == "pwm").ocr == 300
        assert light.status().gamma == 1.0


def test_parse_pwm_line():
    assert parse_pwm_line("pwm 12 512 1023 pwm") == PWMSample(12, 512, 1023, "pwm")
    for bad in ("Loaded 220 .data", "pwm 1 2 3", "pwm 1 2 3 blink", "pwm a 2 3 low"):
        assert parse_pwm_line(bad) is None
    assert PWMSample(0, 1023, 1023, "pwm").duty == 1.0
    assert PWMSample(0, 2000, 1023, "pwm").duty == 1.0  # never matches: always high
    assert PWMSample(0, 255, 1023, "inv").duty == pytest.approx(0.75)
    assert PWMSample(0, 9, 1023, "high").duty == 1.0
    assert PWMSample(0, 9, 0, "input").duty == 0.0


def test_the_emulator_command_serves_the_avr_firmware(avr_sim: AVRBuild, fast: dict):
    """``python -m hardware.emulator --avr`` prints a port that the driver can use."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "hardware.emulator", "--avr", "--avr-build",
         str(avr_sim.elf.parent), "--boot-delay", "0.05"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )
    try:
        assert proc.stdout is not None
        port = proc.stdout.readline().strip()
        assert port, proc.stderr.read() if proc.stderr else ""
        with Backlight(port, **fast) as light:
            assert light.info.firmware == "1.1.0"
            assert light.set_brightness(20).level == round(0.2 * 1023)
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0


def test_the_emulator_command_names_what_is_missing(tmp_path: Path):
    env = dict(os.environ, PYTHONPATH=str(ROOT), PATH=str(tmp_path))  # no make, no compilers
    proc = subprocess.run(
        [sys.executable, "-m", "hardware.emulator", "--avr", "--avr-build", str(tmp_path)],
        capture_output=True, text=True, env=env, timeout=30,
    )
    assert proc.returncode == 1
    assert "missing make, cc, avr-gcc" in proc.stderr and "libsimavr-dev" in proc.stderr
