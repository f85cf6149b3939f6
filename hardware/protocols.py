"""The two backlight protocols behind one interface (the "instrument" side of pymeasure).

:class:`L3DProtocol` speaks the project's own line protocol (``PROTOCOL.md``);
:class:`WLEDProtocol` speaks WLED's JSON API over serial. Both work on a
:class:`~hardware.adapter.SerialAdapter`, retry their (idempotent) requests a bounded number of
times, skip and count noise, and raise :class:`DeviceReset` when the device rebooted, so that
the driver can re-apply the last state.
"""

from __future__ import annotations

import json
import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from hardware import codec
from hardware.adapter import Transport
from hardware.errors import (
    BacklightTimeout,
    DeviceError,
    FrameError,
    NotSupportedError,
    WrongProtocolError,
)


@dataclass(frozen=True)
class DeviceInfo:
    """What the device reports about itself.

    Parameters
    ----------
    protocol : str
        ``"l3d/<revision>"`` or ``"wled"``.
    firmware : str
        Firmware version string.
    pwm_max : int
        Largest PWM level (brightness 100 %).
    capabilities : tuple of str
        Optional features (``fade``, ``persist``, ``gamma``, ...).
    name : str
        Device name where the protocol has one.
    """

    protocol: str
    firmware: str
    pwm_max: int
    capabilities: tuple[str, ...] = ()
    name: str = ""


@dataclass(frozen=True)
class DeviceState:
    """Device state in device units.

    Parameters
    ----------
    power : bool
        Whether the output is switched on.
    level : int
        Set PWM level, 0..pwm_max (kept while switched off).
    output : int
        PWM level driven right now (differs from ``level`` while fading or when off).
    uptime_s : float or None
        Seconds since the device booted, where reported.
    gamma : int or None
        Gamma exponent of the output curve in hundredths (100: linear), where the device
        has one (l3d revision 2).
    """

    power: bool
    level: int
    output: int
    uptime_s: float | None = None
    gamma: int | None = None


@dataclass
class LinkStats:
    """Counters of what the driver saw on the line (for diagnostics and tests)."""

    requests: int = 0
    retries: int = 0
    timeouts: int = 0
    garbage: int = 0
    bad_checksum: int = 0
    stale: int = 0
    unattributed_errors: int = 0
    events: int = 0
    banners: int = 0
    resyncs: int = 0
    reconnects: int = 0
    last_events: list[str] = field(default_factory=list)


class DeviceReset(Exception):
    """Internal signal: the device rebooted (banner seen, or its uptime went backwards)."""

    def __init__(self, info: DeviceInfo | None = None) -> None:
        super().__init__("device reset")
        self.info = info


class Protocol(ABC):
    """Common interface of the backlight protocols.

    Parameters
    ----------
    adapter : Transport
        The open transport.
    stats : LinkStats
        Counters to update.
    timeout : float
        Seconds to wait for each reply.
    retries : int
        Extra attempts for a request that got no valid reply.
    """

    #: Protocol name as the CLI spells it.
    name: str = ""
    #: Baud rate the protocol uses unless told otherwise.
    default_baudrate: int = 57600
    #: Per-exchange timeout in seconds unless told otherwise.
    default_timeout: float = 0.5

    def __init__(
        self, adapter: Transport, stats: LinkStats, timeout: float, retries: int
    ) -> None:
        self.adapter = adapter
        self.stats = stats
        self.timeout = timeout
        self.retries = retries

    @abstractmethod
    def connect(self, boot_timeout: float) -> DeviceInfo:
        """Synchronise with a freshly opened device and return what it reports."""

    @abstractmethod
    def get_state(self) -> DeviceState:
        """Query the device state."""

    @abstractmethod
    def set_power(self, on: bool, fade_ms: int) -> DeviceState:
        """Switch the output on or off; returns the state the device confirms."""

    @abstractmethod
    def set_level(self, level: int, fade_ms: int, power: bool) -> DeviceState:
        """Set the PWM level (``power`` is the power state to keep); returns the new state."""

    @property
    def supports_gamma(self) -> bool:
        """Whether the device has a settable gamma curve."""
        return False

    def set_gamma(self, gamma: int) -> DeviceState:
        """Set the output's gamma exponent (hundredths); returns the new state.

        Raises
        ------
        NotSupportedError
            The device has no gamma curve (nothing is sent).
        """
        raise NotSupportedError(f"{self.adapter.port}: the device does not support gamma "
                                f"({self.name} protocol)")

    def restore(self, power: bool, level: int) -> DeviceState:
        """Re-apply a state after a device reset (no fade)."""
        self.set_level(level, 0, power)
        return self.set_power(power, 0)


# ---------------------------------------------------------------------------------------------
class L3DProtocol(Protocol):
    """The project's own ASCII line protocol (sequence numbers, CRC-8, banner)."""

    name = "l3d"
    default_baudrate = 57600
    default_timeout = 0.5

    def __init__(
        self, adapter: Transport, stats: LinkStats, timeout: float, retries: int
    ) -> None:
        super().__init__(adapter, stats, timeout, retries)
        self._seq = 0
        self._last_uptime_ms: int | None = None
        self._last_bad = False
        self.info: DeviceInfo | None = None
        #: Sequence numbers of accepted replies, in order (each equals its request's number).
        self.accepted: list[tuple[int, int]] = []

    # -- lines ---------------------------------------------------------------------------
    def _next_seq(self) -> int:
        self._seq = self._seq % codec.MAX_SEQ + 1
        return self._seq

    def _banner_info(self, reply: codec.Reply) -> DeviceInfo:
        try:
            pwm_max = int(reply.get("pwm_max", "255") or "255")
        except ValueError:
            pwm_max = 255
        return DeviceInfo(
            protocol=reply.text,
            firmware=reply.get("fw", "?") or "?",
            pwm_max=max(1, pwm_max),
        )

    def _parse(self, line: bytes) -> codec.Reply | None:
        """Parse one line; count and drop noise; raise DeviceReset on a banner."""
        self._last_bad = False
        try:
            reply = codec.parse_reply(line)
        except FrameError as exc:
            if exc.code == codec.E_CHECKSUM and b"*" in line:
                self.stats.bad_checksum += 1
                self._last_bad = True
            else:
                self.stats.garbage += 1
            return None
        if reply.kind == "READY":
            self.stats.banners += 1
            self._last_uptime_ms = None
            raise DeviceReset(self._banner_info(reply))
        if reply.kind == "EVT":
            self.stats.events += 1
            self.stats.last_events = [*self.stats.last_events[-9:], reply.text]
            return None
        return reply

    def _drain(self) -> None:
        data = self.adapter.discard_input(keep_partial=True)  # a line still arriving stays
        for line in data.split(b"\n")[:-1]:
            if self._parse(line) is not None:
                self.stats.stale += 1  # a late reply to an earlier request

    def exchange(self, verb: str, *args: int) -> codec.Reply:
        """Send one request and return the ``OK`` reply that echoes its sequence number.

        Parameters
        ----------
        verb : str
            ``VER``, ``GET``, ``PWR`` or ``PWM``.
        *args : int
            Its arguments.

        Returns
        -------
        codec.Reply

        Raises
        ------
        DeviceReset
            When a banner shows the device rebooted.
        DeviceError
            When the device answers ``ERR`` to this request.
        BacklightTimeout
            When no attempt got a valid reply.
        """
        attempts = self.retries + 1
        for attempt in range(attempts):
            if attempt:
                self.stats.retries += 1
            self._drain()
            seq = self._next_seq()
            self.stats.requests += 1
            self.adapter.write(codec.encode_request(codec.Request(seq, verb, tuple(args))))
            deadline = time.monotonic() + self.timeout
            while True:
                line = self.adapter.read_line(deadline)
                if line is None:
                    self.stats.timeouts += 1
                    break
                reply = self._parse(line)
                if reply is None:
                    if self._last_bad:
                        break  # most likely our reply, damaged: ask again at once
                    continue
                if reply.seq is None:  # ERR -: a request the device could not read
                    self.stats.unattributed_errors += 1
                    break
                if reply.seq != seq:
                    self.stats.stale += 1  # a late reply to an earlier attempt
                    continue
                self.accepted.append((seq, reply.seq))
                if reply.kind == "ERR":
                    raise DeviceError(
                        f"{self.adapter.port}: device refused '{verb}"
                        f"{''.join(f' {a}' for a in args)}': error {reply.code} {reply.text}",
                        reply.code or 0,
                    )
                return reply
        raise BacklightTimeout(
            f"no valid reply from {self.adapter.port} to {verb} after {attempts} attempts "
            f"of {self.timeout:g} s (is the device powered and running l3d firmware?)"
        )

    # -- interface -----------------------------------------------------------------------
    def connect(self, boot_timeout: float) -> DeviceInfo:
        """Wait for the ``READY`` banner, then query ``VER``.

        Opening the port resets Uno-class boards (DTR), which then need ~1.5–2 s; a board
        that does not reset sends no banner, so after ``boot_timeout`` the driver asks ``VER``.
        """
        banner: DeviceInfo | None = None
        deadline = time.monotonic() + boot_timeout
        garbage_before, bad_before = self.stats.garbage, self.stats.bad_checksum
        while banner is None:
            line = self.adapter.read_line(deadline)
            if line is None:
                break
            try:
                self._parse(line)
            except DeviceReset as reset:
                banner = reset.info
        for _ in range(3):
            try:
                reply = self.exchange("VER")
                break
            except DeviceReset as reset:
                banner = reset.info
            except BacklightTimeout as exc:
                garbage = self.stats.garbage - garbage_before
                bad = self.stats.bad_checksum - bad_before
                if banner is not None or bad:
                    # it speaks l3d (a banner, or l3d frames with bad checksums): the line
                    # is what fails, not the protocol
                    seen = ("sent its READY banner" if banner is not None
                            else f"sent {bad} l3d frame(s) with bad checksums")
                    raise BacklightTimeout(
                        f"{self.adapter.port}: the l3d device {seen} but gave no valid reply "
                        f"to VER: the serial line loses or corrupts data ({bad} bad "
                        f"checksum(s), {garbage} unreadable line(s) since opening); check "
                        "the cable and USB hub, or try a lower --baud on both ends"
                    ) from exc
                noise = garbage + bad
                hint = (
                    f"; received {noise} lines that are not l3d frames (wrong baud rate?)"
                    if noise
                    else ""
                )
                raise WrongProtocolError(
                    f"{self.adapter.port}: no READY banner within {boot_timeout:g} s and no "
                    f"reply to VER at {self.adapter.baudrate} baud{hint}: not an l3d device "
                    "(try --protocol wled)"
                ) from exc
        else:  # pragma: no cover - device resetting continuously
            raise WrongProtocolError(f"{self.adapter.port}: device keeps resetting")
        base = banner or DeviceInfo(protocol="l3d/?", firmware="?", pwm_max=255)
        try:
            pwm_max = int(reply.get("pwm_max") or base.pwm_max)
        except ValueError:
            pwm_max = base.pwm_max
        caps = tuple(c for c in (reply.get("caps") or "").split(",") if c)
        self.info = DeviceInfo(
            protocol=f"l3d/{reply.get('proto', '?')}",
            firmware=reply.get("fw") or base.firmware,
            pwm_max=max(1, pwm_max),
            capabilities=caps,
        )
        return self.info

    def _state(self, reply: codec.Reply) -> DeviceState:
        try:
            power = reply.get("pwr") == "1"
            level = int(reply.get("lvl") or "0")
            output = int(reply.get("out") or "0")
            up = reply.get("up")
            uptime_ms = int(up) if up is not None else None
            gam = reply.get("gam")
            gamma = int(gam) if gam is not None else None
        except ValueError as exc:
            raise DeviceError(
                f"{self.adapter.port}: malformed state reply {reply.fields}", codec.E_SYNTAX
            ) from exc
        if uptime_ms is not None:
            last = self._last_uptime_ms
            self._last_uptime_ms = uptime_ms
            if last is not None and uptime_ms < last:
                raise DeviceReset(self.info)  # rebooted, banner lost
        return DeviceState(power, level, output, None if uptime_ms is None else uptime_ms / 1000,
                           gamma)

    def get_state(self) -> DeviceState:
        """Query ``GET``."""
        return self._state(self.exchange("GET"))

    def set_power(self, on: bool, fade_ms: int) -> DeviceState:
        """Send ``PWR 0|1 <fade_ms>``."""
        return self._state(self.exchange("PWR", int(bool(on)), fade_ms))

    def set_level(self, level: int, fade_ms: int, power: bool) -> DeviceState:
        """Send ``PWM <level> <fade_ms>`` (the power state is left as it is)."""
        return self._state(self.exchange("PWM", level, fade_ms))

    @property
    def supports_gamma(self) -> bool:
        """Whether ``VER`` listed the capability ``gamma`` (revision 2, firmware 1.1)."""
        return self.info is not None and "gamma" in self.info.capabilities

    def set_gamma(self, gamma: int) -> DeviceState:
        """Send ``GAM <gamma>`` (hundredths).

        Raises
        ------
        NotSupportedError
            The device did not list the capability ``gamma`` (firmware 1.0: nothing is sent),
            or answered ``GAM`` with "unknown command".
        """
        info = self.info
        if not self.supports_gamma:
            what = "" if info is None else f" (firmware {info.firmware}, {info.protocol}"\
                f" without the capability 'gamma')"
            raise NotSupportedError(f"{self.adapter.port}: the device does not support gamma"
                                    f"{what}; update it to l3d/2 firmware 1.1 or later")
        try:
            return self._state(self.exchange("GAM", gamma))
        except DeviceError as exc:
            if exc.code != codec.E_UNKNOWN:
                raise
            raise NotSupportedError(f"{self.adapter.port}: the device does not support gamma "
                                    "(it answered GAM with 'unknown command')") from exc


# ---------------------------------------------------------------------------------------------
class JSONStream:
    """Splits a byte stream into top-level JSON objects, skipping bytes outside them.

    Parameters
    ----------
    max_size : int
        Largest object kept; a longer one is dropped as garbage.
    """

    def __init__(self, max_size: int = 16384) -> None:
        self.max_size = max_size
        self._buf = bytearray()
        self._depth = 0
        self._in_string = False
        self._escape = False
        #: Bytes outside objects and objects that failed to parse.
        self.garbage_bytes = 0
        self.bad_objects = 0

    def feed(self, data: bytes) -> list[object]:
        """Consume ``data``; return the complete JSON values found."""
        out: list[object] = []
        for byte in data:
            if self._depth == 0:
                if byte == 0x7B:  # '{'
                    self._buf = bytearray(b"{")
                    self._depth = 1
                    self._in_string = self._escape = False
                elif byte not in b"\r\n \t":
                    self.garbage_bytes += 1
                continue
            self._buf.append(byte)
            if self._in_string:
                if self._escape:
                    self._escape = False
                elif byte == 0x5C:  # backslash
                    self._escape = True
                elif byte == 0x22:
                    self._in_string = False
            elif byte == 0x22:
                self._in_string = True
            elif byte == 0x7B:
                self._depth += 1
            elif byte == 0x7D:
                self._depth -= 1
                if self._depth == 0:
                    try:
                        out.append(json.loads(self._buf.decode("utf-8")))
                    except (UnicodeDecodeError, ValueError):
                        self.bad_objects += 1
                    self._buf = bytearray()
            if len(self._buf) > self.max_size:
                self.bad_objects += 1
                self._buf = bytearray()
                self._depth = 0
        return out


class WLEDProtocol(Protocol):
    """WLED's JSON API over serial (115200 baud).

    ``{"v":true}`` returns ``{"state":...,"info":...}``; requests that change state carry
    ``"v":true`` too, so every request has a reply to check. WLED has no sequence numbers:
    the driver drops pending input before each request and accepts a reply to a change only
    if it shows the requested values. WLED treats brightness 0 as "off".
    """

    name = "wled"
    default_baudrate = 115200
    default_timeout = 1.0  # a full state+info reply is 1-3 kB: ~0.1-0.3 s at 115200 baud

    def __init__(
        self, adapter: Transport, stats: LinkStats, timeout: float, retries: int
    ) -> None:
        super().__init__(adapter, stats, timeout, retries)
        self._last_uptime: float | None = None
        self.info: DeviceInfo | None = None

    def exchange(self, request: dict, accept=None) -> dict:
        """Send ``request`` and return the first ``{"state","info"}`` reply ``accept`` takes.

        Raises
        ------
        BacklightTimeout
            When no attempt got an acceptable reply.
        """
        payload = json.dumps(request, separators=(",", ":")).encode() + b"\n"
        attempts = self.retries + 1
        for attempt in range(attempts):
            if attempt:
                self.stats.retries += 1
            stream = JSONStream()
            if self.adapter.discard_input():
                self.stats.garbage += 1
            self.stats.requests += 1
            self.adapter.write(payload)
            deadline = time.monotonic() + self.timeout
            while (remaining := deadline - time.monotonic()) > 0:
                chunk = self.adapter.read_chunk(remaining)
                docs = stream.feed(chunk)
                for doc in docs:
                    if not (
                        isinstance(doc, dict)
                        and isinstance(doc.get("state"), dict)
                        and isinstance(doc.get("info"), dict)
                    ):
                        self.stats.garbage += 1
                        continue
                    if accept is not None and not accept(doc["state"]):
                        self.stats.stale += 1
                        continue
                    return doc
            self.stats.garbage += stream.bad_objects + (1 if stream.garbage_bytes else 0)
            self.stats.timeouts += 1
        raise BacklightTimeout(
            f"no valid WLED JSON reply from {self.adapter.port} to {payload.strip().decode()} "
            f"after {attempts} attempts of {self.timeout:g} s"
        )

    def _state(self, doc: dict) -> DeviceState:
        state, info = doc["state"], doc["info"]
        power = bool(state.get("on", False))
        bri = state.get("bri", 0)
        level = int(bri) if isinstance(bri, int | float) and math.isfinite(bri) else 0
        level = min(max(level, 0), 255)
        up = info.get("uptime")
        uptime = float(up) if isinstance(up, int | float) else None
        if uptime is not None:
            last, self._last_uptime = self._last_uptime, uptime
            if last is not None and uptime < last:
                raise DeviceReset(self.info)
        return DeviceState(power, level, level if power else 0, uptime)

    def connect(self, boot_timeout: float) -> DeviceInfo:
        """Ask ``{"v":true}`` until a WLED reply arrives (within ``boot_timeout`` + retries)."""
        self._last_uptime = None  # a new connection: the device may have rebooted meanwhile
        deadline = time.monotonic() + max(boot_timeout, self.timeout)
        while True:
            try:
                doc = self.exchange({"v": True})
                break
            except BacklightTimeout as exc:
                if time.monotonic() < deadline:
                    continue
                raise WrongProtocolError(
                    f"{self.adapter.port}: no WLED JSON reply to {{\"v\":true}} at "
                    f"{self.adapter.baudrate} baud: not a WLED device, or WLED's serial "
                    "JSON is off (try --protocol l3d)"
                ) from exc
        info = doc["info"]
        self.info = DeviceInfo(
            protocol="wled",
            firmware=str(info.get("ver", "?")),
            pwm_max=255,
            capabilities=("fade",),
            name=str(info.get("name", "")),
        )
        self._state(doc)
        return self.info

    def get_state(self) -> DeviceState:
        """Query ``{"v":true}``."""
        return self._state(self.exchange({"v": True}))

    @staticmethod
    def _tt(fade_ms: int) -> dict:
        return {"tt": round(fade_ms / 100)} if fade_ms else {"tt": 0}

    def set_power(self, on: bool, fade_ms: int) -> DeviceState:
        """Send ``{"on":..., "tt":..., "v":true}``."""
        req = {"on": bool(on), **self._tt(fade_ms), "v": True}
        return self._state(self.exchange(req, lambda s: bool(s.get("on")) == bool(on)))

    def set_level(self, level: int, fade_ms: int, power: bool) -> DeviceState:
        """Send ``{"on":power, "bri":level, ...}`` (WLED: ``bri`` 0 switches off)."""
        req = {"on": bool(power) and level > 0, "bri": level, **self._tt(fade_ms), "v": True}
        if level == 0:
            req = {"on": False, **self._tt(fade_ms), "v": True}

            def accept(s: dict) -> bool:
                return not s.get("on")
        else:

            def accept(s: dict) -> bool:
                return s.get("bri") == level and bool(s.get("on")) == bool(power)

        return self._state(self.exchange(req, accept))

    def restore(self, power: bool, level: int) -> DeviceState:
        """Re-apply a state in one request."""
        return self.set_level(level, 0, power) if level else self.set_power(False, 0)


PROTOCOLS: dict[str, type[Protocol]] = {"l3d": L3DProtocol, "wled": WLEDProtocol}
