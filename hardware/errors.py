"""Exceptions raised by the backlight driver.

Every user-facing error derives from :class:`BacklightError` (an :class:`OSError`) or from
:class:`ValueError`, so applications can report them as one line; each message names the
port (or the input) and the problem.
"""

from __future__ import annotations


class BacklightError(OSError):
    """A problem talking to the backlight (port, link or device); the message names the port."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


class PortNotFoundError(BacklightError):
    """The serial port does not exist (wrong name, or the device is unplugged)."""


class PortPermissionError(BacklightError):
    """The serial port exists but this user may not open it (``dialout`` group)."""


class PortBusyError(BacklightError):
    """Another program holds the serial port open."""


class BacklightDisconnected(BacklightError):
    """The port vanished during a session (USB unplugged); call ``reconnect()``."""


class BacklightTimeout(BacklightError):
    """The device gave no valid reply within the timeout, after all retries."""


class WrongProtocolError(BacklightError):
    """The device does not speak the selected protocol (no banner, no JSON, wrong baud rate)."""


class DeviceError(BacklightError):
    """The device understood the request and refused it (``ERR <seq> <code> <text>``).

    Attributes
    ----------
    code : int
        The protocol's error code (see ``hardware/PROTOCOL.md``).
    """

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


class NotSupportedError(BacklightError):
    """The device lacks a feature the call needs (gamma on firmware 1.0 or on WLED); nothing
    was sent. The message names the port, the feature and the firmware."""


class FrameError(ValueError):
    """A line that is not a valid protocol frame (bad checksum, syntax, length).

    Attributes
    ----------
    code : int
        The protocol error code a device answers with (1 checksum, 2 syntax, 3 unknown
        command, 4 out of range, 5 line too long).
    seq : int or None
        The request's sequence number where it could be read, else ``None``.
    """

    def __init__(self, message: str, code: int, seq: int | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.seq = seq
