"""``layered3d backlight`` end to end (built-in emulator and real ptys)."""

from __future__ import annotations

import pytest

from hardware.emulator import Emulator
from layered3d.cli import main


def test_status_with_builtin_emulator(capsys):
    assert main(["backlight", "--port", "emulator", "status"]) == 0
    out = capsys.readouterr().out
    assert "protocol    l3d/2" in out and "power       off" in out


@pytest.mark.parametrize(
    ("argv", "expect"),
    [
        (["on"], "on, brightness 0.0 %"),
        (["off"], "off, brightness"),
        (["set", "70"], "brightness 70.0 % (level 716/1023)"),
    ],
)
def test_actions_on_emulated_device(capsys, argv, expect):
    with Emulator("l3d") as emu:
        assert main(["backlight", "--port", emu.port, "--boot-timeout", "0.5", *argv]) == 0
    assert expect in capsys.readouterr().out


def test_wled_via_cli(capsys):
    assert main(["backlight", "--port", "emulator", "--protocol", "wled",
                 "--timeout", "0.2", "set", "50"]) == 0
    assert "level 128/255" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message", "code"),
    [
        (["--port", "/nonexistent/ttyACM7", "on"], "/nonexistent/ttyACM7 not found", 1),
        (["--port", "emulator", "set", "150"], "brightness must be in 0..100 %", 2),
        (["--port", "emulator", "set", "nan"], "brightness must be in 0..100 %", 2),
        (["--port", "emulator", "--protocol", "wled", "--timeout", "0.1",
          "--boot-timeout", "0.1", "set", "-1"], "brightness", 2),
    ],
)
def test_errors_are_one_line(capsys, argv, message, code):
    assert main(["backlight", *argv]) == code
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("layered3d backlight: error: ") and message in err


def test_wrong_protocol_message(capsys):
    with Emulator("wled") as emu:
        code = main(["backlight", "--port", emu.port, "--timeout", "0.1",
                     "--boot-timeout", "0.1", "status"])
    assert code == 1  # a device error
    assert "not an l3d device (try --protocol wled)" in capsys.readouterr().err


def _status(capsys, *extra) -> str:
    assert main(["backlight", "--port", "emulator", *extra, "status"]) == 0
    return capsys.readouterr().out


@pytest.mark.parametrize(("protocol", "level"), [("l3d", "level 614/1023"), ("wled", "level 153/255")])
def test_builtin_emulator_keeps_its_state_between_calls(capsys, tmp_path, protocol, level):
    """Like the firmware's EEPROM: `on` and `set` in one call, `status` in the next."""
    proto = ["--protocol", protocol, "--timeout", "0.3"]
    assert main(["backlight", "--port", "emulator", *proto, "set", "60"]) == 0
    assert main(["backlight", "--port", "emulator", *proto, "on"]) == 0
    capsys.readouterr()
    out = _status(capsys, *proto)
    assert "power       on" in out and level in out
    # --emulator-reset starts from the factory state; a file of one's own is kept apart
    out = _status(capsys, *proto, "--emulator-reset")
    assert level not in out
    own = tmp_path / "bench.json"
    assert level not in _status(capsys, *proto, "--emulator-state", str(own))
    assert own.is_file()


def test_a_broken_emulator_state_file_is_named(capsys, tmp_path):
    bad = tmp_path / "state.json"
    bad.write_text('{"protocol": "l3d", "state": {"level": 5000}}')
    assert main(["backlight", "--port", "emulator", "--emulator-state", str(bad), "status"]) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "'level' must be an integer in 0..1023" in err


def test_avr_firmware_via_cli_keeps_its_eeprom_between_calls(capsys, tmp_path, monkeypatch,
                                                             avr_sim):
    """``--port emulator --avr``: the real firmware; its EEPROM image outlives the call."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # the build goes here
    assert main(["backlight", "--port", "emulator", "--avr", "set", "60"]) == 0
    assert main(["backlight", "--port", "emulator", "--avr", "on"]) == 0
    out = capsys.readouterr()
    assert "the AVR firmware in a simulated ATmega328P" in out.err
    out = _status(capsys, "--avr")
    assert "firmware 1.1.0\n" in out and "power       on" in out and "level 614/1023" in out
    assert "level 614/1023" not in _status(capsys, "--avr", "--emulator-reset")
    own = tmp_path / "bench.eeprom"
    assert "level 614/1023" in main_set_and_status(capsys, own)
    assert own.stat().st_size == 1024


def main_set_and_status(capsys, image) -> str:
    assert main(["backlight", "--port", "emulator", "--avr", "--emulator-state", str(image),
                 "set", "60"]) == 0
    capsys.readouterr()
    return _status(capsys, "--avr", "--emulator-state", str(image))


@pytest.mark.parametrize(("argv", "message"), [
    (["--port", "/dev/null", "--avr", "status"], "--avr applies only to --port emulator"),
    (["--port", "emulator", "--avr", "--protocol", "wled", "status"], "excludes --protocol"),
])
def test_avr_option_misuse_is_a_usage_error(capsys, argv, message):
    assert main(["backlight", *argv]) == 2
    assert message in capsys.readouterr().err
