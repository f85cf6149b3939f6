"""Backlight control over a serial line: driver, protocols, emulator, reference firmware.

Stands alone (no dependency on the rest of layered3d). Quick use::

    from hardware import Backlight
    with Backlight("/dev/ttyACM0") as light:       # or protocol="wled"
        light.power = True
        light.brightness = 70.0
        light.gamma = 2.2                            # l3d firmware 1.1; default 1.0 (linear)
        print(light.status())
"""

from hardware.driver import Backlight, Status, check_brightness, check_gamma
from hardware.errors import (
    BacklightDisconnected,
    BacklightError,
    BacklightTimeout,
    DeviceError,
    FrameError,
    NotSupportedError,
    PortBusyError,
    PortNotFoundError,
    PortPermissionError,
    WrongProtocolError,
)
from hardware.protocols import PROTOCOLS, DeviceInfo, L3DProtocol, LinkStats, WLEDProtocol

__all__ = [
    "PROTOCOLS",
    "Backlight",
    "BacklightDisconnected",
    "BacklightError",
    "BacklightTimeout",
    "DeviceError",
    "DeviceInfo",
    "FrameError",
    "L3DProtocol",
    "LinkStats",
    "NotSupportedError",
    "PortBusyError",
    "PortNotFoundError",
    "PortPermissionError",
    "Status",
    "WLEDProtocol",
    "WrongProtocolError",
    "check_brightness",
    "check_gamma",
]
