"""``layered3d backlight``: switch and dim the backlight over a serial line.

``layered3d backlight --port PORT [--protocol l3d|wled] [--gamma G] on | off | set PERCENT |
status``; ``--gamma`` sets the exponent of the firmware's output curve first (l3d firmware 1.1;
1.0, the default, is linear). ``--port emulator`` starts a built-in emulated device to try it
out; like the firmware's EEPROM, it keeps power, brightness and gamma from one call to the
next (in
``$XDG_STATE_HOME/layered3d/emulator-PROTOCOL.json``, or ``--emulator-state FILE``;
``--emulator-reset`` starts from the factory state). ``--port emulator --avr`` runs the real
firmware instead, the AVR build in a simulated ATmega328P (simavr), whose EEPROM image is
kept in ``$XDG_STATE_HOME/layered3d/emulator-avr.eeprom`` (or ``--emulator-state FILE``).
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

from hardware import Backlight, Status, avrsim, check_brightness, check_gamma
from hardware.emulator import (
    Device,
    Emulator,
    L3DDevice,
    WLEDDevice,
    default_state_path,
    load_device_state,
    save_device_state,
)
from layered3d.commands import command_help
from layered3d.console import progress
from layered3d.errors import UsageError, UserError

EMULATOR = "emulator"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``backlight`` subcommand."""
    p = subparsers.add_parser(
        "backlight",
        help=command_help("backlight"),
        description="Switch and dim the LED backlight over a serial line (l3d firmware or WLED).",
        epilog="examples: layered3d backlight --port /dev/ttyACM0 set 70\n"
        "          layered3d backlight --port emulator status",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--port", required=True,
                   help="serial port (/dev/ttyACM0, COM3), pyserial URL, or 'emulator'")
    p.add_argument("--protocol", choices=("l3d", "wled"), default="l3d",
                   help="device protocol: the project's firmware (l3d, default) or WLED JSON")
    p.add_argument("--baud", type=int, default=None,
                   help="baud rate (default 57600 for l3d, 115200 for wled)")
    p.add_argument("--timeout", type=float, default=None, help="seconds to wait per reply")
    p.add_argument("--boot-timeout", type=float, default=2.5,
                   help="seconds to wait for the boot banner after opening (default 2.5)")
    p.add_argument("--fade", type=float, default=0.0, help="fade time in seconds (default 0)")
    p.add_argument("--gamma", type=float, default=None, metavar="G",
                   help="first set the exponent of the output curve, PWM duty = brightness^G "
                        "(1.0-3.0 in steps of 0.01; 1.0 is linear, the factory setting; the "
                        "device keeps it like power and brightness; l3d firmware 1.1 or later)")
    p.add_argument("--emulator-state", metavar="FILE",
                   help="with --port emulator: the file holding the emulated device's stored "
                        "power and brightness between calls (default "
                        "$XDG_STATE_HOME/layered3d/emulator-PROTOCOL.json)")
    p.add_argument("--emulator-reset", action="store_true",
                   help="with --port emulator: forget the stored state first (factory state)")
    p.add_argument("--avr", action="store_true",
                   help="with --port emulator: run the real firmware, the AVR build in a "
                        "simulated ATmega328P (needs gcc-avr, avr-libc, simavr, "
                        "libsimavr-dev, libelf-dev); its EEPROM image is the stored state "
                        "(default $XDG_STATE_HOME/layered3d/emulator-avr.eeprom)")
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    actions.add_parser("on", help="switch on")
    actions.add_parser("off", help="switch off")
    s = actions.add_parser("set", help="set brightness in percent (0-100)")
    s.add_argument("percent", type=float, help="brightness, 0-100 %%")
    actions.add_parser("status", help="show power, brightness, firmware, uptime")
    p.set_defaults(func=run)


def _describe(st: Status) -> str:
    return (
        f"{'on' if st.power else 'off'}, brightness {st.brightness:.1f} % "
        f"(level {st.level}/{st.pwm_max}), output {st.output:.1f} %"
        + ("" if st.gamma is None else f", gamma {st.gamma:.2f}")
    )


def _gamma_line(st: Status) -> str:
    if st.gamma is None:
        return "n/a (the device has no gamma curve: linear)"
    return f"{st.gamma:.2f} ({'linear' if st.gamma == 1.0 else f'PWM duty = brightness^{st.gamma:.2f}'})"


def _model_device(protocol: str, state_file: str | None, reset: bool,
                  stack: contextlib.ExitStack) -> Device:
    """The Python model; it persists like the firmware's EEPROM: the state outlives this call."""
    device = WLEDDevice(persist=True) if protocol == "wled" else L3DDevice(persist=True)
    state = Path(state_file or default_state_path(protocol))
    if not reset:
        load_device_state(device, state)
    stack.callback(save_device_state, device, state)
    return device


def _avr_device(protocol: str, state_file: str | None, reset: bool) -> Device:
    """The AVR firmware in simavr; its EEPROM image file is the state between calls."""
    if protocol != "l3d":
        raise UsageError("--avr runs the l3d firmware: it excludes --protocol wled")
    image = Path(state_file or default_state_path("avr").with_suffix(".eeprom"))
    if reset:
        image.unlink(missing_ok=True)
    progress("building the AVR firmware and its simulator where not up to date")
    try:
        return avrsim.AVRDevice(avrsim.build_avr_sim(), eeprom=image)
    except avrsim.AVRSimUnavailable as exc:
        raise UserError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    """Execute ``layered3d backlight``; returns the exit code."""
    try:  # before touching the port
        if args.action == "set":
            check_brightness(args.percent)
        if args.gamma is not None:
            check_gamma(args.gamma)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    with contextlib.ExitStack() as stack:
        port = args.port
        if port == EMULATOR:
            if args.avr:
                device = _avr_device(args.protocol, args.emulator_state, args.emulator_reset)
            else:
                device = _model_device(args.protocol, args.emulator_state, args.emulator_reset,
                                       stack)
            emu = stack.enter_context(Emulator(device, boot_delay=0.05))
            port = emu.port
            what = "the AVR firmware in a simulated ATmega328P" if args.avr else \
                f"a built-in emulated {args.protocol} device"
            progress(f"using {what} on {port}")
        elif args.avr:
            raise UsageError("--avr applies only to --port emulator")
        light = stack.enter_context(
            Backlight(
                port,
                args.protocol,
                baudrate=args.baud,
                timeout=args.timeout,
                boot_timeout=args.boot_timeout,
                fade=args.fade,
            )
        )
        if args.gamma is not None:
            light.set_gamma(args.gamma)
        if args.action == "on":
            print(_describe(light.on()))
        elif args.action == "off":
            print(_describe(light.off()))
        elif args.action == "set":
            print(_describe(light.set_brightness(args.percent)))
        else:
            st = light.status()
            uptime = "n/a" if st.uptime_s is None else f"{st.uptime_s:.1f} s"
            print(f"port        {args.port if args.port == EMULATOR else st.port}"
                  f"{f' ({port})' if args.port == EMULATOR else ''}")
            print(f"protocol    {st.protocol}, firmware {st.firmware}")
            print(f"power       {'on' if st.power else 'off'}")
            print(f"brightness  {st.brightness:.1f} % (level {st.level}/{st.pwm_max})")
            print(f"output      {st.output:.1f} %")
            print(f"gamma       {_gamma_line(st)}")
            print(f"uptime      {uptime}")
    return 0
