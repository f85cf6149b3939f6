"""The gamma curve (protocol revision 2): the integer curve in Python and in the C core, the
``GAM`` request on every backend, the driver's checks, old firmware, the CLI option.

The PWM duty the AVR binary drives through the curve (read from the simulated Timer1) is
checked in ``test_backlight_avr.py``.
"""

from __future__ import annotations

import itertools
import math
import subprocess
import time
from pathlib import Path

import pytest

from hardware import Backlight, NotSupportedError, check_gamma, codec
from hardware.emulator import Emulator, L3DDevice, load_device_state, save_device_state
from hardware.gamma import GAMMA_MAX, GAMMA_MIN, curve
from layered3d.cli import main
from tests.hardware.conftest import FAST
from tests.hardware.test_backlight_l3d import _ask, _raw, _req

GAMMAS = range(GAMMA_MIN, GAMMA_MAX + 1)


def _c_curves(host_core: Path, pwm_max: int, gammas) -> dict[int, list[int]]:
    """l3d_curve of the host build for ``gammas`` and every level (one run for many)."""
    def run(arg: str) -> list[str]:
        return subprocess.run([str(host_core), "--curve", arg, str(pwm_max)], capture_output=True,
                              text=True, check=True, timeout=60).stdout.splitlines()

    lines = dict(zip(GAMMAS, run("all"), strict=True)) if len(gammas) > 10 else \
        {g: run(str(g))[0] for g in gammas}
    return {g: [int(x) for x in lines[g].split()] for g in gammas}


@pytest.mark.parametrize(("pwm_max", "gammas", "stride", "tolerance"), [
    (1023, GAMMAS, 1, 0.51),                    # the reference firmware: every gamma, level
    (255, range(100, 301, 3), 1, 0.51),
    (4095, range(100, 301, 20), 1, 0.52),
    (65535, (101, 300), 7, 0.9),                # 16 bits: the fixed point's limit shows
])
def test_the_curve_is_the_same_in_python_and_c_and_behaves(host_core: Path, pwm_max: int,
                                                          gammas, stride: int, tolerance: float):
    """l3d_core.c (host build) == hardware.gamma (every ``stride``-th level); for every level:
    0 -> 0, top -> top, linear at 1.00, monotonic, never 0 above level 0, within
    ``tolerance`` counts of the exact power."""
    c_curves = _c_curves(host_core, pwm_max, gammas)
    for g in gammas:
        duties = c_curves[g]
        assert len(duties) == pwm_max + 1
        for level in (*range(0, pwm_max + 1, stride), pwm_max - 1, pwm_max):
            assert curve(level, pwm_max, g) == duties[level], (g, level)
        assert duties[0] == 0 and duties[-1] == pwm_max
        if g == 100:
            assert duties == list(range(pwm_max + 1))
        assert all(b >= a for a, b in itertools.pairwise(duties)), f"not monotonic at {g}"
        assert min(duties[1:]) == 1
        for level, duty in enumerate(duties[1:], start=1):  # below 1 count: 1 (it lights)
            want = max(pwm_max * (level / pwm_max) ** (g / 100), 1.0)
            assert abs(duty - want) <= tolerance, (g, level, duty, want)


def test_c_curve_refuses_bad_arguments(host_core: Path):
    for args in (["99"], ["301"], ["220", "0"], ["all", "65536"], []):
        proc = subprocess.run([str(host_core), "--curve", *args], capture_output=True, text=True)
        assert proc.returncode == 2 and "usage: l3d_host --curve" in proc.stderr


def test_wire_gam(l3d_emulator: Emulator):
    """GAM on the Python model, the host-built core and the AVR binary alike."""
    with _raw(l3d_emulator.port) as ser:
        r = _ask(ser, _req(1, "VER"))
        assert r.get("proto") == "2" and "gamma" in (r.get("caps") or "").split(",")
        assert _ask(ser, _req(2, "GET")).get("gam") == "100"  # factory setting: linear
        r = _ask(ser, _req(3, "GAM", 220))
        assert (r.kind, r.seq, r.get("gam")) == ("OK", 3, "220")
        assert _ask(ser, _req(4, "GAM")).get("gam") == "220"  # no argument: report
        for seq, args, err in ((5, (99,), (4, "out of range")), (6, (301,), (4, "out of range")),
                               (7, (220, 5), (2, "syntax"))):
            assert _ask(ser, _req(seq, "GAM", *args)) == codec.Reply("ERR", seq, *err)
        _ask(ser, _req(8, "PWM", 512))
        r = _ask(ser, _req(9, "PWR", 1))
        # the levels stay brightness: out is the level, the curve is applied after it
        assert (r.get("lvl"), r.get("out"), r.get("gam")) == ("512", "512", "220")


@pytest.fixture
def model():
    device = L3DDevice()
    with Emulator(device) as emu, Backlight(emu.port, **FAST) as light:
        yield light, device, emu


def test_set_gamma_and_read_it_back(model):
    light, device, _ = model
    assert light.supports_gamma and light.status().gamma == 1.0
    st = light.set_gamma(2.2)
    assert st.gamma == 2.2 and light.gamma == 2.2 and device.gamma == 220
    light.on()
    st = light.set_brightness(50)
    assert (st.brightness, st.output) == (pytest.approx(50, abs=0.05),) * 2  # brightness domain
    assert device.pwm_value() == curve(512, 1023, 220) == round(1023 * (512 / 1023) ** 2.2)
    light.gamma = 1
    assert device.pwm_value() == 512


@pytest.mark.parametrize("bad", [0.99, 3.01, 0, -2.2, math.nan, math.inf, "2.2", True, None, 2.205])
def test_invalid_gamma_sends_nothing(model, bad):
    light, _, _ = model
    before = light.stats.requests
    with pytest.raises(ValueError, match="gamma"):
        light.set_gamma(bad)
    assert light.stats.requests == before


def test_check_gamma():
    assert [check_gamma(g) for g in (1, 1.0, 2.2, 2.45, 3)] == [100, 100, 220, 245, 300]
    with pytest.raises(ValueError, match=r"steps of 0\.01"):
        check_gamma(1.234)


def test_old_firmware_gets_a_clear_error_not_a_hang():
    """Firmware 1.0 (revision 1) has no GAM: the driver says so at once and sends nothing."""
    device = L3DDevice(revision=1)
    with Emulator(device) as emu, Backlight(emu.port, **FAST) as light:
        assert light.info.protocol == "l3d/1" and not light.supports_gamma
        assert light.status().gamma is None and light.gamma is None
        before, t0 = light.stats.requests, time.monotonic()
        with pytest.raises(NotSupportedError, match="does not support gamma") as exc:
            light.set_gamma(2.2)
        assert time.monotonic() - t0 < 0.05 and light.stats.requests == before
        assert emu.port in str(exc.value) and "firmware 1.0.0-emu" in str(exc.value)
        # a device that lists the capability but does not know GAM: ERR 3, the same error
        light.protocol.info = light.info = type(light.info)(
            "l3d/1", "1.0.0-emu", 1023, (*light.info.capabilities, "gamma"))
        with pytest.raises(NotSupportedError, match="answered GAM with 'unknown command'"):
            light.set_gamma(2.2)
        assert light.set_brightness(40).level == round(0.4 * 1023)  # the rest still works


def test_wled_has_no_gamma_setting():
    with Emulator("wled") as emu, Backlight(emu.port, "wled", timeout=0.3) as light:
        assert light.status().gamma is None
        with pytest.raises(NotSupportedError, match="does not support gamma"):
            light.set_gamma(2.2)


def test_the_driver_reapplies_gamma_after_a_reset(model):
    """A device that does not persist forgets its gamma on reset: the driver sets it again."""
    light, device, emu = model
    light.set_gamma(2.4)
    light.set_brightness(30)
    emu.reset_device()
    time.sleep(0.1)
    assert device.gamma == 100  # it rebooted linear
    st = light.status()
    assert st.gamma == 2.4 and device.gamma == 240 and light.stats.resyncs == 1


def test_model_fades_in_the_brightness_domain_through_the_curve(model):
    light, device, _ = model
    light.set_gamma(2.2)
    light.on()
    light.set_brightness(100, fade=0.3)
    seen = []
    while (out := device.output(now := time.monotonic())) < 1023:
        seen.append((out, device.pwm_value(now)))
        time.sleep(0.005)
    assert len(seen) > 20 and device.pwm_value() == 1023
    assert all(pwm == curve(out, 1023, 220) for out, pwm in seen)
    assert all(b >= a for a, b in itertools.pairwise(seen))


def test_model_state_keeps_gamma(tmp_path: Path):
    device = L3DDevice(persist=True)
    device.gamma = 260
    state = tmp_path / "state.json"
    save_device_state(device, state)
    again = L3DDevice()
    assert load_device_state(again, state) and again.gamma == 260
    state.write_text('{"protocol": "l3d", "state": {"power": 1, "level": 7}}')  # from 1.0
    assert load_device_state(again := L3DDevice(), state) and again.gamma == 100
    state.write_text('{"protocol": "l3d", "state": {"gamma": 301}}')
    with pytest.raises(ValueError, match=r"'gamma' must be an integer in 100\.\.300"):
        load_device_state(L3DDevice(), state)


def test_cli_gamma_option(capsys, tmp_path: Path):
    state = ["--emulator-state", str(tmp_path / "emu.json")]
    assert main(["backlight", "--port", "emulator", *state, "--gamma", "2.2", "set", "50"]) == 0
    assert "brightness 50.0 % (level 512/1023), output 0.0 %, gamma 2.20" in capsys.readouterr().out
    assert main(["backlight", "--port", "emulator", *state, "status"]) == 0  # kept, as in EEPROM
    assert "gamma       2.20 (PWM duty = brightness^2.20)" in capsys.readouterr().out
    assert main(["backlight", "--port", "emulator", *state, "--gamma", "1", "status"]) == 0
    assert "gamma       1.00 (linear)" in capsys.readouterr().out
    assert main(["backlight", "--port", "emulator", *state, "--gamma", "3.5", "status"]) == 2
    assert "gamma must be in 1.0..3.0" in capsys.readouterr().err


def test_cli_gamma_on_old_firmware(capsys):
    with Emulator(L3DDevice(revision=1)) as emu:
        assert main(["backlight", "--port", emu.port, "--boot-timeout", "0.5", "status"]) == 0
        assert "gamma       n/a" in capsys.readouterr().out
        assert main(["backlight", "--port", emu.port, "--boot-timeout", "0.5", "--gamma", "2",
                     "on"]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("layered3d backlight: error: ") and "does not support gamma" in err
