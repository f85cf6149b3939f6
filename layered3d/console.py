"""What the CLI shows besides a command's own output: log records, status lines, warnings
and progress, by verbosity (``-q``, default, ``-v``, ``-vv``).

The libraries never print: they log debug and info events to their module loggers
(``logging.getLogger(__name__)``), warn through :mod:`warnings` (or return warnings in their
results) and report progress through callbacks. Only the CLI decides what reaches the
terminal:

========== ============================================================================
verbosity  shown
========== ============================================================================
``-q``     errors and the data the command exists to print (``info``'s facts, the
           backlight's state, the plan of ``plan``); no progress, notes or warnings
default    also status lines, notes, warnings (``warning: ...``) and progress
``-v``     also the libraries' info records (``layered3d: info: ...``, on stderr)
``-vv``    also their debug records (``layered3d: debug: ...``) and, for an error, its
           traceback
========== ============================================================================

Python warnings raised while a command runs are shown like the commands' own warnings, as
one ``warning: ...`` line.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import threading
import warnings
from collections.abc import Iterator

from optimize.jit_events import KERNEL_LISTENERS, KernelSetUp

#: Verbosity of ``-q`` (errors only), the default, ``-v`` and ``-vv``.
QUIET, NORMAL, INFO, DEBUG = -1, 0, 1, 2

#: Top-level loggers of the packages whose records the CLI shows.
PACKAGE_LOGGERS: tuple[str, ...] = ("optimize", "fab", "calibration", "hardware", "layered3d")

_verbosity = NORMAL


def verbosity_level(verbosity: int) -> int:
    """The :mod:`logging` level shown at ``verbosity`` (``-q`` errors, default warnings,
    ``-v`` info, ``-vv`` and more debug)."""
    if verbosity <= QUIET:
        return logging.ERROR
    return {NORMAL: logging.WARNING, INFO: logging.INFO}.get(verbosity, logging.DEBUG)


class _Stderr(logging.StreamHandler):
    """A handler writing to whatever ``sys.stderr`` is when a record comes (a swapped stream,
    as under pytest's capture, gets it)."""

    def emit(self, record: logging.LogRecord) -> None:
        self.stream = sys.stderr
        super().emit(record)


class _Format(logging.Formatter):
    """``layered3d: info: message`` (a traceback, if any, on the lines after it)."""

    def format(self, record: logging.LogRecord) -> str:
        text = f"layered3d: {record.levelname.lower()}: {record.getMessage()}"
        if record.exc_info:
            text += "\n" + self.formatException(record.exc_info).rstrip()
        return text


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: object = None, line: str | None = None) -> None:
    warn(str(message))


@contextlib.contextmanager
def configured(verbosity: int) -> Iterator[None]:
    """Show the packages' log records and Python warnings at ``verbosity`` while the block
    runs; everything is as before afterwards (the CLI runs in-process in tests)."""
    global _verbosity
    handler = _Stderr()
    handler.setFormatter(_Format())
    level = verbosity_level(verbosity)
    loggers = [logging.getLogger(name) for name in PACKAGE_LOGGERS]
    saved = [(lg, lg.level) for lg in loggers]
    previous = _verbosity
    _verbosity = verbosity
    for lg in loggers:
        lg.addHandler(handler)
        lg.setLevel(level)
    KERNEL_LISTENERS.append(_kernel_set_up)
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            yield
    finally:
        KERNEL_LISTENERS.remove(_kernel_set_up)
        for lg, old in saved:
            lg.removeHandler(handler)
            lg.setLevel(old)
        _verbosity = previous


def _kernel_set_up(event: KernelSetUp) -> None:
    """Say so while numba compiles a kernel (the first run on a machine: seconds to tens of
    seconds each, silent otherwise), and how long it took; a cache load is not worth a line.
    Where numba's cache is known to be cold the line comes at once; otherwise after
    :data:`COMPILE_NOTICE_S` of set-up (a partly filled cache can look warm)."""
    key = (event.kind, event.dtype, event.operation)
    what = f"the {event.kind} {event.operation or 'kernels'} ({event.dtype})"
    if event.seconds is None:
        said = threading.Event()

        def say_compiling() -> None:
            said.set()
            progress(f"  compiling {what}: first run only, cached for later runs …")

        notice = threading.Timer(0.0 if event.cached is False else COMPILE_NOTICE_S,
                                 say_compiling)
        notice.daemon = True
        _notices[key] = (notice, said)
        notice.start()
        return
    pending = _notices.pop(key, None)
    if pending is not None:
        notice, said = pending
        notice.cancel()
        notice.join()
        if said.is_set():
            progress(f"  compiled {what} in {event.seconds:.0f} s")


#: Seconds of kernel set-up after which the CLI says it is compiling (a cache load is faster).
COMPILE_NOTICE_S = 2.0
_notices: dict[tuple[str, str, str], tuple[threading.Timer, threading.Event]] = {}


def verbosity() -> int:
    """The verbosity the CLI runs at (:data:`NORMAL` outside :func:`configured`)."""
    return _verbosity


def quiet() -> bool:
    """``True`` under ``-q``: only errors and a command's own data are shown."""
    return _verbosity <= QUIET


def say(text: str) -> None:
    """A status line on stdout (``wrote ...``, ``note: ...``, the plan before a solve); not
    under ``-q``."""
    if not quiet():
        print(text, flush=True)


def warn(text: str) -> None:
    """A warning line, ``warning: text``, on stdout; not under ``-q``."""
    if not quiet():
        print(f"warning: {text}", flush=True)


def progress(text: str) -> None:
    """A progress line on stderr (solver iterations, stages, tiles); not under ``-q``."""
    if not quiet():
        print(text, file=sys.stderr, flush=True)
