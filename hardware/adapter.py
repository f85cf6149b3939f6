"""The adapter: how bytes move over the serial line (pymeasure's adapter/instrument split).

:class:`SerialAdapter` opens a port by name or pyserial URL, maps pyserial's errors to the
driver's exceptions, and reads lines or raw chunks against deadlines, keeping partial data
across reads (``read_until`` returns what it has on timeout). :class:`MemoryAdapter` speaks
to an in-memory device model instead (tests and demos without a port).
"""

from __future__ import annotations

import contextlib
import errno
import threading
import time
from typing import Protocol

import serial

from hardware.errors import (
    BacklightDisconnected,
    BacklightError,
    PortBusyError,
    PortNotFoundError,
    PortPermissionError,
)

try:  # tcdrain on a vanished pseudo-terminal raises termios.error, not OSError
    import termios

    _IO_ERRORS: tuple[type[BaseException], ...] = (
        serial.SerialException,
        OSError,
        termios.error,
    )
except ImportError:  # pragma: no cover - Windows
    _IO_ERRORS = (serial.SerialException, OSError)

#: Longest line kept; longer runs without a newline are dropped as garbage.
MAX_LINE_BYTES = 512


def _available_ports() -> str:
    try:
        from serial.tools import list_ports

        names = sorted(p.device for p in list_ports.comports())
    except Exception:  # pragma: no cover - enumeration is best effort
        names = []
    return ", ".join(names) if names else "none found"


def open_error(port: str, exc: BaseException) -> BacklightError:
    """Translate an exception raised while opening ``port`` into a clear driver error.

    Parameters
    ----------
    port : str
        The port name or URL the user gave.
    exc : BaseException
        What pyserial raised.

    Returns
    -------
    BacklightError
        :class:`PortNotFoundError`, :class:`PortPermissionError`, :class:`PortBusyError` or
        a plain :class:`BacklightError`, with a message naming the port.
    """
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code == errno.ENOENT or "No such file" in text:
        return PortNotFoundError(
            f"serial port {port} not found (is the device plugged in? ports: {_available_ports()})"
        )
    if code in (errno.EACCES, errno.EPERM) or "Permission denied" in text:
        return PortPermissionError(
            f"permission denied opening {port}: add your user to the 'dialout' group "
            "(sudo usermod -aG dialout $USER, then log out and in again)"
        )
    if code in (errno.EBUSY, errno.EAGAIN) or "exclusively lock" in text or "busy" in text:
        return PortBusyError(
            f"serial port {port} is busy: another program (a serial monitor, another "
            "layered3d) has it open"
        )
    return BacklightError(f"cannot open serial port {port}: {text}")


class Transport(Protocol):
    """What the protocols need of an adapter (:class:`SerialAdapter`, :class:`MemoryAdapter`)."""

    port: str
    baudrate: int
    dtr_supported: bool | None
    overflow_bytes: int

    @property
    def is_open(self) -> bool:
        """Whether it is open."""
        ...

    def open(self) -> None:
        """Open (and reset the device where opening does)."""
        ...

    def close(self) -> None:
        """Close (idempotent)."""
        ...

    def write(self, data: bytes) -> None:
        """Send all of ``data``."""
        ...

    def read_chunk(self, timeout: float) -> bytes:
        """The bytes available within ``timeout`` seconds."""
        ...

    def read_line(self, deadline: float) -> bytes | None:
        """One complete line, or ``None`` once ``deadline`` (monotonic) passes."""
        ...

    def discard_input(self, keep_partial: bool = False) -> bytes:
        """Drop and return what was received."""
        ...


class SerialAdapter:
    """Byte transport over a real :class:`serial.Serial` (or any pyserial URL).

    Parameters
    ----------
    port : str
        Device name (``/dev/ttyACM0``, ``COM3``) or pyserial URL (``socket://host:port``).
    baudrate : int
        Line speed.
    dtr : bool or None
        Level to set DTR to after opening; ``None`` leaves it alone. Setting DTR is optional:
        a pseudo-terminal refuses it (``OSError`` errno 25), which is ignored.
    exclusive : bool
        Lock the port against other programs (POSIX only).
    """

    def __init__(
        self, port: str, baudrate: int, *, dtr: bool | None = None, exclusive: bool = True
    ) -> None:
        self.port = port
        self.baudrate = baudrate
        self.dtr = dtr
        self.exclusive = exclusive
        self.dtr_supported: bool | None = None
        self._serial: serial.Serial | None = None
        self._buffer = bytearray()
        #: Bytes dropped because a line grew past :data:`MAX_LINE_BYTES`.
        self.overflow_bytes = 0

    # -- opening and closing -------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        """Whether the port is open."""
        return self._serial is not None and self._serial.is_open

    def open(self) -> None:
        """Open the port.

        Raises
        ------
        PortNotFoundError, PortPermissionError, PortBusyError, BacklightError
            When the port cannot be opened; the message names the port.
        """
        self.close()
        kwargs = {"exclusive": True} if self.exclusive and "://" not in self.port else {}
        try:
            ser = serial.serial_for_url(
                self.port, baudrate=self.baudrate, timeout=0, write_timeout=2.0, **kwargs
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise open_error(self.port, exc) from exc
        self._serial = ser
        self._buffer.clear()
        if self.dtr is not None:
            try:
                ser.dtr = self.dtr
                self.dtr_supported = True
            except _IO_ERRORS:
                self.dtr_supported = False  # pseudo-terminals: OSError 25, ENOTTY

    def close(self) -> None:
        """Close the port (idempotent; errors of a vanished port are ignored)."""
        ser, self._serial = self._serial, None
        if ser is not None:
            with contextlib.suppress(*_IO_ERRORS):
                ser.close()
        self._buffer.clear()

    def _port(self) -> serial.Serial:
        if self._serial is None:
            raise BacklightError(f"serial port {self.port} is not open")
        return self._serial

    def _lost(self, exc: BaseException) -> BacklightDisconnected:
        self.close()
        return BacklightDisconnected(
            f"serial port {self.port} disconnected ({exc}); plug it back in and reconnect"
        )

    # -- I/O ----------------------------------------------------------------------------
    def write(self, data: bytes) -> None:
        """Write all of ``data``.

        Raises
        ------
        BacklightDisconnected
            If the port vanished.
        """
        ser = self._port()
        try:
            ser.write(data)
            ser.flush()
        except _IO_ERRORS as exc:
            raise self._lost(exc) from exc

    def read_chunk(self, timeout: float) -> bytes:
        """Return the bytes available within ``timeout`` seconds (possibly ``b""``).

        Buffered bytes not yet consumed by :meth:`read_line` come first.
        """
        if self._buffer:
            data = bytes(self._buffer)
            self._buffer.clear()
            return data
        ser = self._port()
        try:
            ser.timeout = max(0.0, timeout)
            first = ser.read(1)
            if not first:
                return b""
            ser.timeout = 0
            return first + ser.read(max(0, ser.in_waiting))
        except _IO_ERRORS as exc:
            raise self._lost(exc) from exc

    def read_line(self, deadline: float) -> bytes | None:
        """Return one complete line (with its ``\\n``) or ``None`` if ``deadline`` passes.

        Parameters
        ----------
        deadline : float
            ``time.monotonic()`` value after which to give up; a partial line stays buffered
            for the next call.

        Raises
        ------
        BacklightDisconnected
            If the port vanished.
        """
        ser = self._port()
        while True:
            nl = self._buffer.find(b"\n")
            if nl >= 0:
                line = bytes(self._buffer[: nl + 1])
                del self._buffer[: nl + 1]
                return line
            if len(self._buffer) > MAX_LINE_BYTES:
                self.overflow_bytes += len(self._buffer)
                self._buffer.clear()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                # Take what arrived without waiting, then give up.
                remaining = 0.0
            try:
                ser.timeout = remaining
                data = ser.read_until(b"\n", MAX_LINE_BYTES + 1)
            except _IO_ERRORS as exc:
                raise self._lost(exc) from exc
            self._buffer += data
            if b"\n" not in data and time.monotonic() >= deadline:
                return None

    def discard_input(self, keep_partial: bool = False) -> bytes:
        """Return (and drop) everything already received, without waiting.

        ``keep_partial``: bytes after the last newline (a line still arriving) stay buffered
        for the next read and are not returned.
        """
        data = bytes(self._buffer)
        self._buffer.clear()
        ser = self._port()
        try:
            waiting = ser.in_waiting
            if waiting:
                ser.timeout = 0
                data += ser.read(waiting)
        except _IO_ERRORS as exc:
            raise self._lost(exc) from exc
        if keep_partial:
            end = data.rfind(b"\n") + 1
            self._buffer += data[end:]
            data = data[:end]
        return data


class MemoryAdapter:
    """Byte transport to an in-memory device model (pymeasure's adapter split): the same
    interface as :class:`SerialAdapter`, no port and no pseudo-terminal.

    Bytes written go straight to the device (:class:`hardware.emulator.Device`: its ``split``
    and ``handle``); what it emits is read back as from a serial line. Opening the adapter
    powers the device up (``reset`` and ``boot``: a fresh banner), as an Uno-class board resets
    when its port opens. A device that answers from another thread (the firmware core as a
    subprocess, :class:`hardware.emulator.ProcessDevice`) works too: reads wait for its lines
    until their deadline.

    Parameters
    ----------
    device
        The device model; its ``emit`` is taken over.
    name
        What :attr:`port` reports (in messages).
    """

    def __init__(self, device: object, name: str | None = None) -> None:
        self.device = device
        self.port = name or f"memory://{getattr(device, 'protocol', '') or 'device'}"
        self.baudrate = 0
        self.dtr_supported: bool | None = None
        self.overflow_bytes = 0
        self._open = False
        self._rx = bytearray()  # device → host
        self._tx = bytearray()  # host → device, units not yet complete
        self._buffer = bytearray()  # host side: bytes read but not yet consumed
        self._cond = threading.Condition()
        self.written = bytearray()  #: everything the host wrote (for tests)

    def _emit(self, data: bytes) -> None:
        with self._cond:
            self._rx += data
            self._cond.notify_all()

    @property
    def is_open(self) -> bool:
        """Whether the adapter is open."""
        return self._open

    def open(self) -> None:
        """Open: connect the device and power it up (it sends its banner)."""
        self.close()
        self.device.emit = self._emit  # type: ignore[attr-defined]
        self.device.reset()  # type: ignore[attr-defined]
        self.device.boot()  # type: ignore[attr-defined]
        self._open = True

    def close(self) -> None:
        """Close (idempotent)."""
        self._open = False
        with self._cond:
            self._rx.clear()
        self._tx.clear()
        self._buffer.clear()

    def _check(self) -> None:
        if not self._open:
            raise BacklightError(f"{self.port} is not open")

    def _take(self, timeout: float) -> bytes:
        """Everything the device has sent, waiting up to ``timeout`` s for the first byte."""
        end = time.monotonic() + max(0.0, timeout)
        with self._cond:
            while True:
                self.device.tick(time.monotonic())  # type: ignore[attr-defined]
                if self._rx:
                    data = bytes(self._rx)
                    self._rx.clear()
                    return data
                remaining = end - time.monotonic()
                if remaining <= 0:
                    return b""
                self._cond.wait(min(remaining, 0.01))

    def write(self, data: bytes) -> None:
        """Hand ``data`` to the device (its replies are read back later)."""
        self._check()
        self.written += data
        self._tx += data
        for unit in self.device.split(self._tx):  # type: ignore[attr-defined]
            self.device.handle(unit)  # type: ignore[attr-defined]

    def read_chunk(self, timeout: float) -> bytes:
        """As :meth:`SerialAdapter.read_chunk`."""
        self._check()
        if self._buffer:
            data = bytes(self._buffer)
            self._buffer.clear()
            return data
        return self._take(timeout)

    def read_line(self, deadline: float) -> bytes | None:
        """As :meth:`SerialAdapter.read_line`."""
        self._check()
        while True:
            nl = self._buffer.find(b"\n")
            if nl >= 0:
                line = bytes(self._buffer[: nl + 1])
                del self._buffer[: nl + 1]
                return line
            if len(self._buffer) > MAX_LINE_BYTES:
                self.overflow_bytes += len(self._buffer)
                self._buffer.clear()
            data = self._take(deadline - time.monotonic())
            self._buffer += data
            if not data and time.monotonic() >= deadline:
                return None

    def discard_input(self, keep_partial: bool = False) -> bytes:
        """As :meth:`SerialAdapter.discard_input`."""
        self._check()
        data = bytes(self._buffer) + self._take(0.0)
        self._buffer.clear()
        if keep_partial:
            end = data.rfind(b"\n") + 1
            self._buffer += data[end:]
            data = data[:end]
        return data
