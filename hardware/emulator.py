"""Backlight device emulator on a pseudo-terminal, with fault injection.

``python -m hardware.emulator --protocol {l3d,wled}`` creates a pseudo-terminal, prints the
path to open, and behaves like the device (``--avr``: the real firmware in a simulated
ATmega328P, :mod:`hardware.avrsim`): boot banner when the port is opened (Uno-class
boards reset through DTR), PWM range, state, fades. Faults can be injected at random
(``--faults 0.05``) or one at a time from Python (:meth:`Emulator.inject`):

``delay``
    the reply comes late (after :attr:`Faults.delay_s`)
``drop``
    the reply is lost
``corrupt``
    one byte of the reply changes (WLED: the reply is truncated)
``garbage``
    random bytes precede the reply
``event``
    an unsolicited event line precedes the reply
``corrupt_request``
    one byte of the request changes before the device reads it
``reset``
    the device reboots instead of answering (state lost unless ``persist``), then sends
    its banner
``hangup``
    the port vanishes like an unplugged USB adapter; it returns after
    :attr:`Faults.hangup_s` (same path: the emulator serves a stable symlink)

Tests drive the real :class:`serial.Serial` against it.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import itertools
import json
import os
import random
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from hardware import codec, gamma
from hardware.errors import FrameError

FAULT_KINDS = (
    "delay",
    "drop",
    "corrupt",
    "garbage",
    "event",
    "corrupt_request",
    "reset",
    "hangup",
)

Emit = Callable[[bytes], None]


# --------------------------------------------------------------------------------------------
# Device models
# --------------------------------------------------------------------------------------------
class Device:
    """Base of the emulated devices: bytes in through :meth:`feed`, lines out through ``emit``."""

    protocol = ""

    def __init__(self) -> None:
        self.emit: Emit = lambda data: None

    def split(self, buffer: bytearray) -> list[bytes]:
        """Remove and return the complete request units at the start of ``buffer``."""
        raise NotImplementedError

    def handle(self, unit: bytes) -> None:
        """Handle one request unit (emit replies)."""
        raise NotImplementedError

    def reset(self) -> None:
        """Power cycle: forget volatile state."""

    def boot(self) -> None:
        """Emit what the device sends when it has booted."""

    def tick(self, now: float) -> None:
        """Advance time (fades)."""

    def close(self) -> None:
        """Release resources."""

    def event_line(self, name: str) -> bytes:
        """An unsolicited line the device may send."""
        return b""

    def stored_state(self) -> dict[str, int]:
        """What the device keeps across power cycles when it persists (its EEPROM)."""
        return {}

    def restore_state(self, state: dict[str, int]) -> None:
        """Take back :meth:`stored_state`'s values (unknown keys are ignored)."""

    def _restore_ints(self, state: dict[str, int], limits: dict[str, tuple[int, int]]) -> None:
        for key, (low, high) in limits.items():
            value = state.get(key)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise ValueError(f"emulator state: {key!r} must be an integer in "
                                 f"{low}..{high}, got {value!r}")
            setattr(self, key, value)


class _LevelFade:
    """The firmware's fade (``l3d_tick``): integer brightness levels on its millisecond
    clock, ``start + (end - start) * elapsed / ms`` truncated toward ``start``."""

    def __init__(self, level: int = 0) -> None:
        self.start = self.end = level
        self.t0_ms = self.ms = 0

    def to(self, target: int, now_ms: int, fade_ms: int) -> None:
        self.start, self.end = self.value(now_ms), target
        self.t0_ms, self.ms = now_ms, fade_ms

    def value(self, now_ms: int) -> int:
        elapsed = now_ms - self.t0_ms
        if elapsed >= self.ms:
            return self.end
        step = abs(self.end - self.start) * elapsed // self.ms
        return self.start + step if self.end > self.start else self.start - step


class L3DDevice(Device):
    """The reference firmware's behaviour, in Python (same grammar as ``firmware/l3d_core.c``,
    the same integer fades and gamma curve, :mod:`hardware.gamma`).

    Parameters
    ----------
    pwm_max : int
        PWM range the device reports.
    firmware : str, optional
        Version string (default ``1.1.0-emu``, or ``1.0.0-emu`` for revision 1).
    persist : bool
        Keep power, level and gamma across resets (the firmware stores them in EEPROM).
    revision : int
        Protocol revision: 2 (firmware 1.1: ``GAM``, ``gam=``, capability ``gamma``) or 1
        (firmware 1.0, which has no gamma curve: ``GAM`` is an unknown command).
    """

    protocol = "l3d"

    def __init__(
        self, pwm_max: int = 1023, firmware: str | None = None, persist: bool = False,
        revision: int = codec.PROTOCOL_VERSION,
    ) -> None:
        super().__init__()
        if revision not in (1, 2):
            raise ValueError(f"l3d protocol revision must be 1 or 2, got {revision!r}")
        self.pwm_max = pwm_max
        self.revision = revision
        self.firmware = firmware or ("1.1.0-emu" if revision >= 2 else "1.0.0-emu")
        self.persist = persist
        self.power = False
        self.level = 0
        self.gamma = gamma.GAMMA_LINEAR
        self._out = _LevelFade()
        self._boot_time = time.monotonic()
        self._discarding = False

    def _ms(self, now: float) -> int:
        """The firmware's millisecond clock (since boot) at monotonic time ``now``."""
        return int((now - self._boot_time) * 1000)

    def output(self, now: float | None = None) -> int:
        """The brightness level driven at ``now`` (default: now): ``out`` of the replies."""
        return self._out.value(self._ms(time.monotonic() if now is None else now))

    def pwm_value(self, now: float | None = None) -> int:
        """The PWM compare value the firmware drives at ``now`` (OCR1A on the AVR; 0 is off):
        :meth:`output` through the gamma curve."""
        return gamma.curve(self.output(now), self.pwm_max, self.gamma)

    def split(self, buffer: bytearray) -> list[bytes]:
        # As the firmware: CR is ignored; a line of more than MAX_PAYLOAD + 3 bytes is
        # answered "too long" once its newline arrives.
        if b"\r" in buffer:
            buffer[:] = buffer.replace(b"\r", b"")
        units: list[bytes] = []
        limit = codec.MAX_PAYLOAD + 3
        while True:
            nl = buffer.find(b"\n")
            if nl < 0:
                if len(buffer) > limit:
                    buffer.clear()
                    self._discarding = True
                return units
            unit = bytes(buffer[: nl + 1])
            del buffer[: nl + 1]
            if self._discarding or len(unit) - 1 > limit:
                self._discarding = False
                unit = b"~" * (limit + 1) + b"\n"  # answered as too long
            units.append(unit)

    def _reply(self, reply: codec.Reply) -> None:
        self.emit(codec.encode_reply(reply))

    def _err(self, seq: int | None, code: int) -> None:
        self._reply(codec.Reply("ERR", seq=seq, code=code, text=codec.ERROR_TEXTS[code]))

    def state_fields(self) -> tuple[tuple[str, str], ...]:
        now = time.monotonic()
        fields = (
            ("pwr", "1" if self.power else "0"),
            ("lvl", str(self.level)),
            ("out", str(self.output(now))),
            ("up", str(self._ms(now))),
        )
        return fields + ((("gam", str(self.gamma)),) if self.revision >= 2 else ())

    def handle(self, unit: bytes) -> None:
        line = unit.rstrip(b"\n")
        if not line:
            return
        try:
            req = codec.parse_request(line)
        except FrameError as exc:
            self._err(exc.seq, exc.code)
            return
        now = time.monotonic()
        verb, args = req.verb, req.args
        if verb == "VER":
            if args:
                return self._err(req.seq, codec.E_SYNTAX)
            caps = "fade,persist" if self.persist else "fade"
            fields = (
                ("proto", str(self.revision)),
                ("fw", self.firmware),
                ("pwm_max", str(self.pwm_max)),
                ("caps", caps + ",gamma" if self.revision >= 2 else caps),
            )
            return self._reply(codec.Reply("OK", seq=req.seq, fields=fields))
        if verb == "GET":
            if args:
                return self._err(req.seq, codec.E_SYNTAX)
        elif verb in ("PWR", "PWM"):
            if not 1 <= len(args) <= 2:
                return self._err(req.seq, codec.E_SYNTAX)
            value, fade_ms = args[0], args[1] if len(args) == 2 else 0
            limit = 1 if verb == "PWR" else self.pwm_max
            if value > limit or fade_ms > 60000:
                return self._err(req.seq, codec.E_RANGE)
            if verb == "PWR":
                self.power = bool(value)
            else:
                self.level = value
            self._out.to(self.level if self.power else 0, self._ms(now), fade_ms)
        elif verb == "GAM" and self.revision >= 2:
            if len(args) > 1:
                return self._err(req.seq, codec.E_SYNTAX)
            if args:
                if not gamma.GAMMA_MIN <= args[0] <= gamma.GAMMA_MAX:
                    return self._err(req.seq, codec.E_RANGE)
                self.gamma = args[0]  # the output follows at once (pwm_value)
        else:
            return self._err(req.seq, codec.E_UNKNOWN)
        self._reply(codec.Reply("OK", seq=req.seq, fields=self.state_fields()))

    def stored_state(self) -> dict[str, int]:
        return {"power": int(self.power), "level": self.level, "gamma": self.gamma}

    def restore_state(self, state: dict[str, int]) -> None:
        limits = {"power": (0, 1), "level": (0, self.pwm_max)}
        if self.revision >= 2:  # a state file from before gamma existed starts linear
            limits["gamma"] = (gamma.GAMMA_MIN, gamma.GAMMA_MAX)
        self._restore_ints(state, limits)
        self.power = bool(self.power)
        self._out = _LevelFade(self.level if self.power else 0)

    def reset(self) -> None:
        if not self.persist:
            self.power, self.level, self.gamma = False, 0, gamma.GAMMA_LINEAR
        self._out = _LevelFade(self.level if self.power else 0)
        self._boot_time = time.monotonic()
        self._discarding = False

    def boot(self) -> None:
        self._reply(
            codec.Reply(
                "READY",
                text=f"l3d/{self.revision}",
                fields=(("fw", self.firmware), ("pwm_max", str(self.pwm_max))),
            )
        )

    def event_line(self, name: str) -> bytes:
        return codec.encode_reply(codec.Reply("EVT", text=name, fields=(("src", "emu"),)))


class WLEDDevice(Device):
    """A WLED controller's serial JSON API (``{"v":true}`` → ``{"state","info"}``).

    Parameters
    ----------
    version : str
        ``info.ver``.
    name : str
        ``info.name``.
    persist : bool
        Keep state across resets (else boot at on, brightness 128 like WLED's default).
    initial_uptime_s : float
        Uptime at the first boot (a device that has been running for a while).
    """

    protocol = "wled"

    def __init__(
        self,
        version: str = "0.14.4",
        name: str = "WLED",
        persist: bool = False,
        initial_uptime_s: float = 0.0,
    ) -> None:
        super().__init__()
        self.version = version
        self.name = name
        self.persist = persist
        self.bri = 128  # 0 when off
        self.bri_last = 128
        self.transition = 7
        self._initial_uptime_s = initial_uptime_s
        self._boot_time = time.monotonic() - initial_uptime_s

    def split(self, buffer: bytearray) -> list[bytes]:
        units: list[bytes] = []
        while buffer:
            if buffer[0] != 0x7B:  # '{'
                byte = bytes(buffer[:1])
                del buffer[:1]
                if byte == b"v":
                    units.append(byte)
                continue
            depth, in_str, esc, end = 0, False, False, -1
            for i, b in enumerate(buffer):
                if in_str:
                    if esc:
                        esc = False
                    elif b == 0x5C:
                        esc = True
                    elif b == 0x22:
                        in_str = False
                elif b == 0x22:
                    in_str = True
                elif b == 0x7B:
                    depth += 1
                elif b == 0x7D:
                    depth -= 1
                    if depth == 0:
                        end = i
                        break
            if end < 0:
                if len(buffer) > 4096:
                    buffer.clear()
                return units
            units.append(bytes(buffer[: end + 1]))
            del buffer[: end + 1]
        return units

    def _state(self) -> dict:
        on = self.bri > 0
        return {
            "on": on,
            "bri": self.bri if on else self.bri_last,
            "transition": self.transition,
            "ps": -1,
            "pl": -1,
            "nl": {"on": False, "dur": 60, "mode": 1, "tbri": 0, "rem": -1},
            "udpn": {"send": False, "recv": True},
            "lor": 0,
            "mainseg": 0,
            "seg": [{"id": 0, "start": 0, "stop": 60, "len": 60, "on": True, "bri": 255,
                     "col": [[255, 255, 255], [0, 0, 0], [0, 0, 0]], "fx": 0, "sx": 128}],
        }

    def _info(self) -> dict:
        return {
            "ver": self.version,
            "vid": 2405180,
            "leds": {"count": 60, "pwr": 0, "fps": 0, "maxpwr": 850, "maxseg": 32},
            "name": self.name,
            "udpport": 21324,
            "live": False,
            "arch": "esp32",
            "core": "v3.3.6",
            "freeheap": 190000,
            "uptime": int(time.monotonic() - self._boot_time),
            "brand": "WLED",
            "product": "FOSS",
            "mac": "0123456789ab",
        }

    def _toggle(self) -> None:
        if self.bri == 0:
            self.bri = self.bri_last
        else:
            self.bri_last, self.bri = self.bri, 0

    def handle(self, unit: bytes) -> None:
        if unit == b"v":
            self.emit(f"WLED {self.version}\r\n".encode())
            return
        try:
            doc = json.loads(unit)
        except ValueError:
            return  # WLED ignores JSON it cannot parse
        if not isinstance(doc, dict):
            return
        bri = doc.get("bri")
        if isinstance(bri, int) and not isinstance(bri, bool):
            self.bri = min(max(bri, 0), 255)
            if self.bri:
                self.bri_last = self.bri
        on = doc.get("on")
        if on == "t":
            on = self.bri == 0
        if not isinstance(on, bool):
            on = self.bri > 0
        if (not on) != (not self.bri):
            self._toggle()
        if isinstance(doc.get("transition"), int):
            self.transition = doc["transition"]
        if doc.get("v") is True:
            out = {"state": self._state(), "info": self._info()}
            self.emit(json.dumps(out, separators=(",", ":")).encode() + b"\r\n")

    def stored_state(self) -> dict[str, int]:
        return {"bri": self.bri, "bri_last": self.bri_last, "transition": self.transition}

    def restore_state(self, state: dict[str, int]) -> None:
        self._restore_ints(state, {"bri": (0, 255), "bri_last": (1, 255),
                                   "transition": (0, 65535)})

    def reset(self) -> None:
        if not self.persist:
            self.bri, self.bri_last = 128, 128
        # the first boot may model a device that has been running for a while
        self._boot_time = time.monotonic() - self._initial_uptime_s
        self._initial_uptime_s = 0.0

    def boot(self) -> None:
        # An ESP32's ROM prints its boot log on the same UART.
        self.emit(b"ets Jul 29 2019 12:21:46\r\n\r\nrst:0x1 (POWERON_RESET),boot:0x13\r\n")

    def event_line(self, name: str) -> bytes:
        return f"[{name}] debug output\r\n".encode()


class ProcessDevice(Device):
    """The firmware's portable core compiled for the host, run as a subprocess (stdin/stdout).

    A reset kills the process; the next boot starts a new one. Subclasses that set
    :attr:`side_channel` get each line the process writes on stderr in :meth:`side_line`.

    Parameters
    ----------
    command : list of str
        The host binary (``make -C hardware/firmware host``) and its arguments.
    """

    protocol = "l3d"
    side_channel = False

    def __init__(self, command: list[str]) -> None:
        super().__init__()
        self.command = command
        self._proc: subprocess.Popen[bytes] | None = None
        self._reader: threading.Thread | None = None
        self._inner = L3DDevice()  # only for split() and event lines

    def split(self, buffer: bytearray) -> list[bytes]:
        # The firmware does its own line handling: pass bytes through, one unit per line.
        units = []
        while (nl := buffer.find(b"\n")) >= 0:
            units.append(bytes(buffer[: nl + 1]))
            del buffer[: nl + 1]
        if len(buffer) > 256:
            units.append(bytes(buffer))
            buffer.clear()
        return units

    def _read(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        pending = b""
        fd = proc.stdout.fileno()
        while True:
            try:
                data = os.read(fd, 4096)
            except OSError:
                return
            if not data:
                return
            pending += data
            while (nl := pending.find(b"\n")) >= 0:
                line, pending = pending[: nl + 1], pending[nl + 1 :]
                if self._proc is proc:
                    self.emit(line)

    def handle(self, unit: bytes) -> None:
        proc = self._proc
        if proc is None or proc.stdin is None:
            return
        try:
            proc.stdin.write(unit)
            proc.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            pass

    def reset(self) -> None:
        self._stop()

    def boot(self) -> None:
        self._stop()
        proc = subprocess.Popen(
            self.command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE if self.side_channel else None, bufsize=0,
        )
        self._proc = proc
        self._reader = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._reader.start()
        if proc.stderr is not None:
            threading.Thread(target=self._read_side, args=(proc,), daemon=True).start()

    def _read_side(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stderr is not None
        fd, pending = proc.stderr.fileno(), b""
        while True:
            try:
                data = os.read(fd, 4096)
            except (OSError, ValueError):
                return
            if not data:
                return
            *lines, pending = (pending + data).split(b"\n")
            for line in lines:
                if self._proc is proc:
                    self.side_line(line.decode("utf-8", "replace"))

    def side_line(self, line: str) -> None:
        """One line the process wrote on stderr (only with :attr:`side_channel`)."""

    def close(self) -> None:
        self._stop()

    def _stop(self) -> None:
        proc, self._proc = self._proc, None
        if proc is not None:
            proc.kill()
            proc.wait()
            for stream in (proc.stdin, proc.stdout, proc.stderr):
                if stream is not None:
                    with contextlib.suppress(OSError):
                        stream.close()

    def event_line(self, name: str) -> bytes:
        return self._inner.event_line(name)


# --------------------------------------------------------------------------------------------
# The pseudo-terminal server
# --------------------------------------------------------------------------------------------
@dataclass
class Faults:
    """Random fault injection.

    Parameters
    ----------
    rate : float
        Probability that a request meets a fault (0..1).
    kinds : tuple of str
        Faults to draw from (see the module docstring).
    delay_s : float
        Delay of a ``delay`` fault.
    hangup_s : float or None
        How long a ``hangup`` lasts before the port returns (``None``: until
        :meth:`Emulator.plug_in`).
    seed : int or None
        Seed of the random generator.
    """

    rate: float = 0.0
    kinds: tuple[str, ...] = ("delay", "drop", "corrupt", "garbage", "event", "reset")
    delay_s: float = 0.3
    hangup_s: float | None = 0.05
    seed: int | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.rate <= 1.0:
            raise ValueError(f"fault rate must be in 0..1, got {self.rate!r}")
        unknown = set(self.kinds) - set(FAULT_KINDS)
        if unknown:
            raise ValueError(f"unknown fault kinds {sorted(unknown)}; known: {FAULT_KINDS}")


@dataclass
class EmulatorStats:
    """What the emulator did."""

    requests: int = 0
    opens: int = 0
    boots: int = 0
    faults: dict[str, int] = field(default_factory=dict)


class Emulator:
    """Serve a :class:`Device` on a pseudo-terminal.

    Parameters
    ----------
    device : Device or str
        A device, or ``"l3d"`` / ``"wled"`` for the default models.
    faults : Faults, optional
        Random fault injection.
    boot_delay : float
        Seconds from reset to banner (a real Uno: ~1.5–2 s; tests use little).
    reset_on_open : bool
        Reboot whenever the port is opened (Uno-class boards through DTR).
    link_dir : str, optional
        Folder for the stable symlink :attr:`port` (default: a new temporary folder).

    Examples
    --------
    >>> with Emulator("l3d") as emu:                         # doctest: +SKIP
    ...     light = Backlight(emu.port)
    """

    def __init__(
        self,
        device: Device | str = "l3d",
        *,
        faults: Faults | None = None,
        boot_delay: float = 0.03,
        reset_on_open: bool = True,
        link_dir: str | None = None,
    ) -> None:
        if isinstance(device, str):
            models: dict[str, type[Device]] = {"l3d": L3DDevice, "wled": WLEDDevice}
            if device not in models:
                raise ValueError(f"unknown protocol {device!r}; choose l3d or wled")
            device = models[device]()
        self.device = device
        self.faults = faults or Faults()
        self.boot_delay = boot_delay
        self.reset_on_open = reset_on_open
        self.stats = EmulatorStats()
        self._rng = random.Random(self.faults.seed)
        self._link_dir = link_dir or tempfile.mkdtemp(prefix="l3d-emu-")
        self.port = os.path.join(self._link_dir, f"tty{device.protocol.upper()}0")
        self._lock = threading.Lock()
        self._qlock = threading.Lock()
        self._oneshot: list[str] = []
        self._queue: list[tuple[float, int, object]] = []
        self._counter = itertools.count()
        self._master: int | None = None
        self._slave_name = ""
        self._connected = False
        self._booting_until = 0.0
        self._pending_fault: str | None = None
        self._rx = bytearray()
        self._running = False
        self._thread: threading.Thread | None = None
        self._plug_at: float | None = None
        self._wake_r, self._wake_w = os.pipe()  # wakes the server when another thread emits
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        device.emit = self._emit

    # -- lifecycle -----------------------------------------------------------------------
    def start(self) -> Emulator:
        """Create the pseudo-terminal and start serving (returns ``self``)."""
        self._plug()
        if not self.reset_on_open:
            self._power_cycle(self.boot_delay)
        self._running = True
        self._thread = threading.Thread(target=self._serve, name="l3d-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and remove the pseudo-terminal."""
        self._running = False
        if self._thread is not None:
            self._thread.join(2.0)
        self._unplug()
        self.device.close()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        with contextlib.suppress(OSError):
            os.rmdir(self._link_dir)

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def tty(self) -> str:
        """The current pseudo-terminal's own path (changes on each plug-in)."""
        return self._slave_name

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        self._slave_name = os.ttyname(slave)
        os.close(slave)  # the client's open is what we watch for (POLLHUP clears)
        os.set_blocking(master, False)
        tmp = self.port + ".new"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(self._slave_name, tmp)
        os.replace(tmp, self.port)
        with self._lock:
            self._master = master
            self._connected = False
            self._plug_at = None

    def _unplug(self) -> None:
        with self._lock:
            master, self._master = self._master, None
            self._connected = False
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.port)
        if master is not None:
            with contextlib.suppress(OSError):
                os.close(master)

    def unplug(self, return_after: float | None = None) -> None:
        """Make the port vanish (USB unplugged); it returns after ``return_after`` s."""
        self._unplug()
        self.device.reset()
        with self._qlock:
            self._queue.clear()
        self._plug_at = None if return_after is None else time.monotonic() + return_after

    def plug_in(self) -> None:
        """Bring an unplugged port back (same :attr:`port` path, new pseudo-terminal)."""
        if self._master is None:
            self._plug()
            if not self.reset_on_open:
                self._power_cycle(self.boot_delay)

    # -- fault control -------------------------------------------------------------------
    def inject(self, kind: str, count: int = 1) -> None:
        """Apply fault ``kind`` to the next ``count`` requests."""
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r}; known: {FAULT_KINDS}")
        with self._lock:
            self._oneshot.extend([kind] * count)

    def reset_device(self, banner: bool = True) -> None:
        """Reboot the device now (between requests); ``banner=False`` loses its banner."""
        with self._lock:
            self._power_cycle(self.boot_delay)
            if not banner:
                self._pending_fault = "drop"

    def send_event(self, name: str = "BUTTON") -> None:
        """Send an unsolicited event line now."""
        self._schedule(0.0, self.device.event_line(name))

    # -- internals -----------------------------------------------------------------------
    def _count(self, kind: str) -> None:
        self.stats.faults[kind] = self.stats.faults.get(kind, 0) + 1

    def _schedule(self, delay: float, item: object) -> None:
        with self._qlock:
            heapq.heappush(self._queue, (time.monotonic() + delay, next(self._counter), item))
        if threading.current_thread() is not self._thread:
            with contextlib.suppress(OSError):
                os.write(self._wake_w, b"!")

    def _pop_due(self, now: float) -> object | None:
        with self._qlock:
            if self._queue and self._queue[0][0] <= now:
                return heapq.heappop(self._queue)[2]
        return None

    def _power_cycle(self, delay: float) -> None:
        with self._qlock:
            self._queue.clear()
        self._pending_fault = None
        self.device.reset()
        self._booting_until = time.monotonic() + delay
        self._schedule(delay, self._boot)

    def _boot(self) -> None:
        self.stats.boots += 1
        self.device.boot()

    def _emit(self, data: bytes) -> None:
        fault, self._pending_fault = self._pending_fault, None
        if fault == "drop":
            return
        if fault == "delay":
            self._schedule(self.faults.delay_s, data)
            return
        if fault == "corrupt" and len(data) > 3:
            if self.device.protocol == "wled":
                data = data[: len(data) // 2] + b"\r\n"
            else:
                i = self._rng.randrange(len(data) - 2)
                data = data[:i] + bytes([data[i] ^ self._rng.choice((1, 2, 4, 8, 16))]) + data[
                    i + 1 :
                ]
        elif fault == "garbage":
            noise = bytes(self._rng.randrange(256) for _ in range(self._rng.randrange(1, 24)))
            self._schedule(0.0, noise + (b"\n" if self._rng.random() < 0.5 else b""))
        elif fault == "event":
            self._schedule(0.0, self.device.event_line("BUTTON"))
        self._schedule(0.0, data)

    def _next_fault(self) -> str | None:
        with self._lock:
            if self._oneshot:
                return self._oneshot.pop(0)
        if self.faults.rate and self._rng.random() < self.faults.rate:
            return self._rng.choice(self.faults.kinds)
        return None

    def _on_unit(self, unit: bytes) -> None:
        self.stats.requests += 1
        fault = self._next_fault()
        if fault is not None:
            self._count(fault)
        if fault == "reset":
            self._power_cycle(self.boot_delay)
            return
        if fault == "hangup":
            self.unplug(self.faults.hangup_s)
            return
        if fault == "corrupt_request" and len(unit) > 2:
            i = self._rng.randrange(len(unit) - 1)
            unit = unit[:i] + bytes([unit[i] ^ 0x04]) + unit[i + 1 :]
        elif fault is not None:
            self._pending_fault = fault
        self.device.handle(unit)
        if self._pending_fault is not None and not isinstance(self.device, ProcessDevice):
            self._pending_fault = None  # the request had no reply: the fault is spent

    def _write(self, data: bytes) -> None:
        master = self._master
        if master is None or not self._connected:
            return  # nobody listening: bytes are lost, as on a real line
        with contextlib.suppress(OSError):
            os.write(master, data)

    def _serve(self) -> None:
        poller_fd: int | None = None
        poller = select.poll()
        poller.register(self._wake_r, select.POLLIN)
        while self._running:
            now = time.monotonic()
            if self._master is None:
                if self._plug_at is not None and now >= self._plug_at:
                    self.plug_in()
                else:
                    time.sleep(0.002)
                    continue
            master = self._master
            if master is None:
                continue
            if poller_fd != master:
                if poller_fd is not None:
                    with contextlib.suppress(KeyError, ValueError):
                        poller.unregister(poller_fd)
                poller.register(master, select.POLLIN)
                poller_fd = master
            while (item := self._pop_due(now)) is not None:
                if callable(item):
                    item()
                else:
                    self._write(item)  # type: ignore[arg-type]
            wait = 0.005
            with self._qlock:
                if self._queue:
                    wait = min(wait, max(0.0, self._queue[0][0] - now))
            events = poller.poll(wait * 1000)
            if any(fd == self._wake_r for fd, _ in events):
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 4096)
                events = [(fd, ev) for fd, ev in events if fd != self._wake_r]
            hup = any(ev & select.POLLHUP for _, ev in events)
            if hup:
                if self._connected:
                    self._connected = False
                    self._rx.clear()
                time.sleep(0.001)
                continue
            if not self._connected:
                self._connected = True
                self.stats.opens += 1
                self._rx.clear()
                if self.reset_on_open:
                    self._power_cycle(self.boot_delay)
            if any(ev & select.POLLIN for _, ev in events):
                try:
                    data = os.read(master, 4096)
                except OSError:
                    continue
                if time.monotonic() < self._booting_until:
                    continue  # the bootloader eats bytes sent while booting
                self._rx += data
                for unit in self.device.split(self._rx):
                    self._on_unit(unit)
            self.device.tick(time.monotonic())



# --------------------------------------------------------------------------------------------
# Stored state (the firmware's EEPROM) across runs
# --------------------------------------------------------------------------------------------
def _read_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once at import (setting it to read it is not thread-safe)


def default_state_path(protocol: str) -> Path:
    """Where ``layered3d backlight --port emulator`` keeps the emulated device's stored state:
    ``$XDG_STATE_HOME/layered3d/emulator-PROTOCOL.json`` (default ``~/.local/state``)."""
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local",
                                                             "state")
    return Path(base) / "layered3d" / f"emulator-{protocol}.json"


def load_device_state(device: Device, path: str | os.PathLike) -> bool:
    """Restore ``device``'s stored state from ``path``; ``False`` if there is no file yet.

    Raises
    ------
    ValueError
        The file is not a state file (the message names it and what is wrong).
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return False
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"{path}: not an emulator state file ({exc})") from None
    if not isinstance(data, dict) or data.get("protocol") != device.protocol \
            or not isinstance(data.get("state"), dict):
        raise ValueError(f"{path}: not a {device.protocol} emulator state file (want "
                         f'{{"protocol": "{device.protocol}", "state": {{...}}}})')
    try:
        device.restore_state(data["state"])
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return True


def save_device_state(device: Device, path: str | os.PathLike) -> None:
    """Write ``device``'s stored state to ``path`` atomically (temporary file, then rename)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    blob = json.dumps({"protocol": device.protocol, "state": device.stored_state()}, indent=1)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(blob + "\n")
        os.chmod(tmp, 0o666 & ~_UMASK)  # what open() gives a new file
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise

def main(argv: list[str] | None = None) -> int:
    """Run an emulator until interrupted (``python -m hardware.emulator``)."""
    parser = argparse.ArgumentParser(
        prog="python -m hardware.emulator",
        description="Emulate a backlight on a pseudo-terminal and print its path.",
    )
    parser.add_argument("--protocol", choices=("l3d", "wled"), default="l3d")
    parser.add_argument("--faults", type=float, default=0.0, metavar="RATE",
                        help="probability of a random fault per request (0..1)")
    parser.add_argument("--fault-kinds", default=",".join(Faults().kinds),
                        help=f"comma-separated subset of {','.join(FAULT_KINDS)}")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--boot-delay", type=float, default=1.5,
                        help="seconds from reset to banner (an Uno needs ~1.5-2 s)")
    parser.add_argument("--no-reset-on-open", action="store_true",
                        help="do not reboot when the port is opened")
    parser.add_argument("--persist", action="store_true", help="keep state across resets")
    parser.add_argument("--l3d-revision", type=int, choices=(1, 2), default=codec.PROTOCOL_VERSION,
                        help="l3d protocol revision of the Python model: 2 (firmware 1.1, "
                             "default) or 1 (firmware 1.0, no gamma curve)")
    parser.add_argument("--host-core", metavar="BINARY",
                        help="serve the firmware's host build instead of the Python model")
    parser.add_argument("--avr", action="store_true",
                        help="serve the real firmware: the AVR build in a simulated ATmega328P "
                             "(simavr; needs gcc-avr, avr-libc, simavr, libsimavr-dev, "
                             "libelf-dev); it keeps its EEPROM across resets")
    parser.add_argument("--avr-build", metavar="DIR",
                        help="with --avr: build folder (default "
                             "$XDG_CACHE_HOME/layered3d/avr-sim)")
    parser.add_argument("--eeprom", metavar="FILE",
                        help="with --avr: the chip's EEPROM image, kept between runs "
                             "(default: a fresh chip)")
    args = parser.parse_args(argv)
    if (args.avr_build or args.eeprom) and not args.avr:
        parser.error("--avr-build and --eeprom need --avr")
    if args.avr and (args.host_core or args.protocol != "l3d"):
        parser.error("--avr runs the l3d firmware: it excludes --host-core and --protocol wled")
    if args.avr:
        from hardware import avrsim  # imports this module: loaded only when asked for

        try:
            device: Device = avrsim.AVRDevice(avrsim.build_avr_sim(args.avr_build),
                                              eeprom=args.eeprom)
        except (avrsim.AVRSimUnavailable, OSError, ValueError) as exc:
            parser.exit(1, f"{parser.prog}: error: {exc}\n")
    elif args.host_core:
        device = ProcessDevice([args.host_core])
    elif args.protocol == "wled":
        device = WLEDDevice(persist=args.persist)
    else:
        device = L3DDevice(persist=args.persist, revision=args.l3d_revision)
    try:
        faults = Faults(rate=args.faults, kinds=tuple(k for k in args.fault_kinds.split(",") if k),
                        seed=args.seed)
    except ValueError as exc:
        parser.error(str(exc))
    emu = Emulator(device, faults=faults, boot_delay=args.boot_delay,
                   reset_on_open=not args.no_reset_on_open).start()
    print(emu.port, flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        stop.wait()
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
