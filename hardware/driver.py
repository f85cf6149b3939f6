"""``Backlight``: the driver applications use (power, brightness, status)."""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from hardware.adapter import SerialAdapter, Transport
from hardware.errors import BacklightDisconnected, BacklightError
from hardware.gamma import GAMMA_MAX, GAMMA_MIN
from hardware.protocols import (
    PROTOCOLS,
    DeviceInfo,
    DeviceReset,
    DeviceState,
    LinkStats,
    Protocol,
)

log = logging.getLogger(__name__)

T = TypeVar("T")

#: Longest fade accepted, seconds.
MAX_FADE_S = 60.0
#: How often in a row a device may reset during one operation before the driver gives up.
MAX_RESYNCS = 3


@dataclass(frozen=True)
class Status:
    """Backlight status as :meth:`Backlight.status` reports it.

    Parameters
    ----------
    power : bool
        Output switched on.
    brightness : float
        Set brightness in percent (0–100), kept while switched off.
    output : float
        Brightness driven right now, percent (0 when off; between values while fading).
    level : int
        Set brightness in device PWM units.
    pwm_max : int
        The device's PWM range (level at 100 %).
    firmware : str
        Firmware version.
    protocol : str
        ``l3d/<revision>`` or ``wled``.
    uptime_s : float or None
        Seconds since the device booted, where reported.
    port : str
        The port.
    gamma : float or None
        Exponent of the device's output curve (PWM duty = (brightness / 100 %) ** gamma;
        1.0, the default, is linear); ``None`` for a device without one (l3d firmware 1.0,
        WLED).
    """

    power: bool
    brightness: float
    output: float
    level: int
    pwm_max: int
    firmware: str
    protocol: str
    uptime_s: float | None
    port: str
    gamma: float | None = None


def check_brightness(value: object) -> float:
    """Validate a brightness in percent.

    Parameters
    ----------
    value : object
        The value to check.

    Returns
    -------
    float
        ``value`` as a float.

    Raises
    ------
    ValueError
        If it is not a real number in 0..100 (NaN, infinities, bools and strings included).
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"brightness must be a number of percent in 0..100, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or not 0.0 <= v <= 100.0:
        raise ValueError(f"brightness must be in 0..100 %, got {value!r}")
    return v


def check_gamma(value: object) -> int:
    """Validate a gamma exponent.

    Parameters
    ----------
    value : object
        The exponent: a number in 1.0..3.0 in steps of 0.01 (the device's resolution).

    Returns
    -------
    int
        The exponent in hundredths, as the l3d protocol carries it (``2.2`` -> 220).

    Raises
    ------
    ValueError
        If it is not a real number, outside 1.0..3.0 (NaN, infinities, bools and strings
        included) or finer than 0.01.
    """
    lo, hi = GAMMA_MIN / 100, GAMMA_MAX / 100
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"gamma must be a number in {lo:.1f}..{hi:.1f}, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or not lo <= v <= hi:
        raise ValueError(f"gamma must be in {lo:.1f}..{hi:.1f} (1.0 is linear), got {value!r}")
    hundredths = round(v * 100)
    if abs(v * 100 - hundredths) > 1e-6:
        raise ValueError(f"gamma must be given in steps of 0.01 (the device's resolution), "
                         f"got {value!r}")
    return hundredths


def _check_fade(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"fade time must be a number of seconds, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or not 0.0 <= v <= MAX_FADE_S:
        raise ValueError(f"fade time must be in 0..{MAX_FADE_S:g} s, got {value!r}")
    return v


def _check_power(value: object) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    raise ValueError(f"power must be True/False (or 1/0), got {value!r}")


class Backlight:
    """A backlight on a serial port, speaking ``l3d`` or WLED JSON.

    Parameters
    ----------
    port : str
        Device name (``/dev/ttyACM0``, ``COM3``) or pyserial URL.
    protocol : {"l3d", "wled"}
        The device's protocol.
    baudrate : int, optional
        Line speed; default 57600 for ``l3d``, 115200 for WLED.
    timeout : float, optional
        Seconds to wait for each reply; default 0.5 (``l3d``) or 1.0 (WLED).
    retries : int
        Extra attempts for a request that got no valid reply (all requests are idempotent).
    boot_timeout : float
        Seconds to wait for the boot banner after opening (Uno-class boards reset when the
        port opens and need ~1.5–2 s).
    fade : float
        Default fade time in seconds for changes (0: immediate).
    dtr : bool or None
        DTR level to set after opening; ``None`` leaves it (pseudo-terminals refuse DTR).
    exclusive : bool
        Lock the port against other programs.
    open : bool
        Open and synchronise now (else call :meth:`open`).
    adapter : Transport, optional
        The byte transport (pymeasure's adapter split); default a :class:`SerialAdapter` on
        ``port``. A :class:`~hardware.adapter.MemoryAdapter` runs the same protocol against an
        in-memory device model (``port`` is then only its name).

    Raises
    ------
    ValueError
        For an unknown protocol or invalid numbers.
    BacklightError
        When the port cannot be opened or the device does not answer (subclasses say why).

    Examples
    --------
    >>> with Backlight("/dev/ttyACM0") as light:          # doctest: +SKIP
    ...     light.power = True
    ...     light.brightness = 70.0
    ...     print(light.status())
    """

    def __init__(
        self,
        port: str,
        protocol: str = "l3d",
        *,
        baudrate: int | None = None,
        timeout: float | None = None,
        retries: int = 3,
        boot_timeout: float = 2.5,
        fade: float = 0.0,
        dtr: bool | None = None,
        exclusive: bool = True,
        open: bool = True,
        adapter: Transport | None = None,
    ) -> None:
        if protocol not in PROTOCOLS:
            raise ValueError(f"unknown protocol {protocol!r}; choose one of {sorted(PROTOCOLS)}")
        if not isinstance(retries, int) or retries < 0:
            raise ValueError(f"retries must be an integer >= 0, got {retries!r}")
        if not isinstance(port, str) or not port:
            raise ValueError(f"port must be a non-empty string, got {port!r}")
        cls = PROTOCOLS[protocol]
        self.timeout = cls.default_timeout if timeout is None else float(timeout)
        if not math.isfinite(self.timeout) or self.timeout <= 0:
            raise ValueError(f"timeout must be > 0 s, got {timeout!r}")
        if not math.isfinite(boot_timeout) or boot_timeout < 0:
            raise ValueError(f"boot_timeout must be >= 0 s, got {boot_timeout!r}")
        self.port = port
        self.protocol_name = protocol
        self.boot_timeout = float(boot_timeout)
        self.fade = _check_fade(fade)
        self.stats = LinkStats()
        self.adapter: Transport = adapter if adapter is not None else \
            SerialAdapter(port, baudrate or cls.default_baudrate, dtr=dtr, exclusive=exclusive)
        self.protocol: Protocol = cls(self.adapter, self.stats, self.timeout, retries)
        self.info: DeviceInfo | None = None
        self._lock = threading.RLock()
        self._desired: tuple[bool, int] | None = None  # (power, level) the device confirmed
        self._gamma: int | None = None  # the gamma (hundredths) set through this driver
        self._closed = True
        if open:
            self.open()

    # -- lifecycle -----------------------------------------------------------------------
    def open(self) -> DeviceInfo:
        """Open the port and synchronise with the device (banner / handshake).

        Returns
        -------
        DeviceInfo
        """
        with self._lock:
            log.debug("opening %s (%s protocol)", self.port, self.protocol_name)
            t0 = time.monotonic()
            self.adapter.open()
            try:
                self.info = self.protocol.connect(self.boot_timeout)
            except BaseException:
                self.adapter.close()
                raise
            self._closed = False
            log.info("connected to %s in %.2f s: %s firmware %s", self.port,
                     time.monotonic() - t0, self.info.protocol, self.info.firmware)
            return self.info

    def close(self) -> None:
        """Close the port (the light keeps its state)."""
        with self._lock:
            self.adapter.close()
            self._closed = True

    def __enter__(self) -> Backlight:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Backlight({self.port!r}, protocol={self.protocol_name!r})"

    def reconnect(self, timeout: float = 5.0) -> DeviceInfo:
        """Reopen the port after a disconnect, waiting up to ``timeout`` s for it to return.

        The last confirmed state (power, brightness) is re-applied.

        Raises
        ------
        BacklightDisconnected
            If the port does not come back in time.
        """
        with self._lock:
            log.info("reconnecting to %s (waiting up to %g s)", self.port, timeout)
            self.adapter.close()
            deadline = time.monotonic() + timeout
            while True:
                try:
                    self.adapter.open()
                    break
                except BacklightError as exc:
                    if time.monotonic() >= deadline:
                        raise BacklightDisconnected(
                            f"serial port {self.port} did not come back within {timeout:g} s: "
                            f"{exc}"
                        ) from exc
                    time.sleep(0.02)
            try:
                self.info = self.protocol.connect(self.boot_timeout)
            except BaseException:
                self.adapter.close()
                raise
            self._closed = False
            self.stats.reconnects += 1
            log.info("reconnected to %s: %s firmware %s", self.port, self.info.protocol,
                     self.info.firmware)
            if self._has_state():
                self._run(self._restore_once)
            return self.info

    # -- the exchange loop ----------------------------------------------------------------
    def _has_state(self) -> bool:
        return self._desired is not None or self._gamma is not None

    def _restore_once(self) -> None:
        # the gamma first: the restored level then lights through the right curve at once
        if self._gamma is not None and self.protocol.supports_gamma:
            self.protocol.set_gamma(self._gamma)
        if self._desired is not None:
            self.protocol.restore(*self._desired)

    def _run(self, op: Callable[[], T]) -> T:
        with self._lock:
            if self._closed:
                raise BacklightError(f"backlight on {self.port} is closed; open() it first")
            if not self.adapter.is_open:
                raise BacklightDisconnected(
                    f"serial port {self.port} disconnected; call reconnect() when it is back"
                )
            for _ in range(MAX_RESYNCS + 1):
                try:
                    return op()
                except DeviceReset as reset:
                    self.stats.resyncs += 1
                    log.info("the device on %s reset; resynchronising%s", self.port,
                             " and restoring its state" if self._has_state() else "")
                    if reset.info is not None:
                        self.info = self._merge_info(reset.info)
                    if self._has_state():
                        try:
                            self._restore_once()
                        except DeviceReset:
                            continue
            raise BacklightError(
                f"{self.port}: the device reset {MAX_RESYNCS + 1} times in a row "
                "(check its power supply)"
            )

    def _merge_info(self, banner: DeviceInfo) -> DeviceInfo:
        old = self.info
        if old is None:
            return banner
        return DeviceInfo(old.protocol, banner.firmware, banner.pwm_max, old.capabilities, old.name)

    @property
    def pwm_max(self) -> int:
        """The device's PWM range (level for 100 %)."""
        return self.info.pwm_max if self.info else 255

    def _to_level(self, percent: float) -> int:
        level = round(percent / 100.0 * self.pwm_max)
        return max(1, level) if percent > 0 else 0

    def _fade_ms(self, fade: float | None) -> int:
        return round(1000 * (self.fade if fade is None else _check_fade(fade)))

    def _remember(self, state: DeviceState) -> DeviceState:
        self._desired = (state.power, state.level)
        return state

    # -- public operations -----------------------------------------------------------------
    def status(self) -> Status:
        """Query the device.

        Returns
        -------
        Status
        """
        return self._status(self._run(self.protocol.get_state))

    def _status(self, state: DeviceState) -> Status:
        info = self.info or DeviceInfo("?", "?", self.pwm_max)
        scale = 100.0 / info.pwm_max
        return Status(
            power=state.power,
            brightness=state.level * scale,
            output=state.output * scale,
            level=state.level,
            pwm_max=info.pwm_max,
            firmware=info.firmware,
            protocol=info.protocol,
            uptime_s=state.uptime_s,
            port=self.port,
            gamma=None if state.gamma is None else state.gamma / 100,
        )

    def set_power(self, on: bool, fade: float | None = None) -> Status:
        """Switch the light on or off.

        Parameters
        ----------
        on : bool
            True to switch on.
        fade : float, optional
            Fade time in seconds (default: :attr:`fade`).

        Returns
        -------
        Status
            The state after the change.
        """
        on = _check_power(on)
        fade_ms = self._fade_ms(fade)
        return self._status(
            self._run(lambda: self._remember(self.protocol.set_power(on, fade_ms)))
        )

    def set_brightness(self, percent: float, fade: float | None = None) -> Status:
        """Set the brightness in percent (mapped to the device's PWM range).

        Parameters
        ----------
        percent : float
            0–100. Values above 0 light at least one PWM step.
        fade : float, optional
            Fade time in seconds (default: :attr:`fade`).

        Returns
        -------
        Status
            The state after the change.

        Raises
        ------
        ValueError
            If ``percent`` is not a number in 0..100 (NaN included); nothing is sent.
        """
        percent = check_brightness(percent)
        fade_ms = self._fade_ms(fade)

        def op() -> DeviceState:
            level = self._to_level(percent)
            power = self._desired[0] if self._desired else self.protocol.get_state().power
            return self._remember(self.protocol.set_level(level, fade_ms, power))

        return self._status(self._run(op))

    @property
    def supports_gamma(self) -> bool:
        """Whether the device has a settable gamma curve (l3d firmware 1.1, protocol
        revision 2, capability ``gamma``)."""
        return self.protocol.supports_gamma

    def set_gamma(self, gamma: float) -> Status:
        """Set the exponent of the device's output curve: PWM duty = (brightness / 100 %) **
        gamma, fades running in the brightness domain.

        The default, 1.0, is linear (duty = brightness), what the display's linear-light
        maths assumes; 2.0–2.4 makes brightness steps perceptually even. The device keeps it
        across resets where it persists (``persist`` capability); the driver re-applies it
        after a reset otherwise.

        Parameters
        ----------
        gamma : float
            1.0–3.0 in steps of 0.01.

        Returns
        -------
        Status
            The state with the new curve (``gamma`` as the device confirmed it).

        Raises
        ------
        ValueError
            If ``gamma`` is not a number in 1.0..3.0 in steps of 0.01; nothing is sent.
        NotSupportedError
            If the device has no gamma curve (l3d firmware 1.0, WLED); nothing is sent.
        """
        hundredths = check_gamma(gamma)

        def op() -> DeviceState:
            state = self.protocol.set_gamma(hundredths)
            self._gamma = hundredths
            return state

        return self._status(self._run(op))

    @property
    def gamma(self) -> float | None:
        """The output curve's exponent (queries the device; ``None`` where the device has no
        gamma curve); assign to change (see :meth:`set_gamma`)."""
        return self.status().gamma

    @gamma.setter
    def gamma(self, value: float) -> None:
        self.set_gamma(value)

    def on(self, fade: float | None = None) -> Status:
        """Switch on (see :meth:`set_power`)."""
        return self.set_power(True, fade)

    def off(self, fade: float | None = None) -> Status:
        """Switch off (see :meth:`set_power`)."""
        return self.set_power(False, fade)

    @property
    def power(self) -> bool:
        """Whether the light is on (queries the device); assign to switch."""
        return self.status().power

    @power.setter
    def power(self, on: bool) -> None:
        self.set_power(on)

    @property
    def brightness(self) -> float:
        """Set brightness in percent (queries the device); assign to change."""
        return self.status().brightness

    @brightness.setter
    def brightness(self, percent: float) -> None:
        self.set_brightness(percent)
