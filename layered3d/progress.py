"""Terminal progress for solves: a tqdm bar on a terminal, sparse log lines otherwise, and
nothing under ``-q``.

A solve sends two kinds of event (:mod:`optimize.solvers.base`): a :class:`Step` after every
completed iteration and, from solvers with long iterations (``lsq``: one per colour
channel), :class:`Progress` heartbeats within one. The bar shows both; off a terminal a
heartbeat line is printed at most every :data:`LINE_INTERVAL` seconds, and every completed
iteration of a solve that sent heartbeats gets its line.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import NamedTuple

from layered3d import console
from optimize.solvers.base import Progress, Step

#: Least seconds between two heartbeat lines off a terminal.
LINE_INTERVAL = 1.0


class SolveProgress(NamedTuple):
    """What :func:`solver_progress` returns: the two callbacks of a solve and ``close``."""

    on_step: Callable[[Step], object]
    on_progress: Callable[[Progress], object]
    close: Callable[[], None]


def progress_text(p: Progress) -> str:
    """One line about a heartbeat: ``channel 1/3: 7/50 trust-region steps,
    1,234 operator applications, 3.2 s``."""
    of = f"/{p.total}" if p.total is not None else ""
    counts = "".join(f", {v:,} {k}" for k, v in p.counts.items()
                     if k not in ("channel", "channels"))
    return f"{p.part}: {p.done}{of} {p.unit}{counts}, {p.seconds:.1f} s"


def solver_progress(total: int | None, label: str = "SART") -> SolveProgress:
    """Return the callbacks of a bar (or log lines) showing iteration, PSNR and heartbeats.

    ``total`` ``None`` (a time-budgeted solve) shows a counter, and off a terminal prints a
    line about once a second. A :class:`Step` that carries its solve's own iteration count
    (:attr:`Step.iterations`, e.g. ``lsq``'s one per channel) replaces ``total``. Under
    ``-q`` (:func:`layered3d.console.quiet`) all do nothing.
    """
    if console.quiet():
        return SolveProgress(lambda step: None, lambda p: None, lambda: None)
    if sys.stderr.isatty():
        return _bar(total, label)
    return _lines(total, label)


def _bar(total: int | None, label: str) -> SolveProgress:
    from tqdm import tqdm

    bar = tqdm(total=total, desc=label, unit="it", leave=True, dynamic_ncols=True)
    psnr = [""]

    def set_total(n: int | None) -> None:
        if n is not None and bar.total is not None and n != bar.total:
            bar.total = n
            bar.refresh()

    def on_step(step: Step) -> None:
        set_total(step.iterations)
        if step.iteration > 0:
            bar.update(step.iteration - bar.n)
        psnr[0] = f"psnr={step.psnr_db:.2f} dB"
        bar.set_postfix_str(psnr[0], refresh=False)

    def on_progress(p: Progress) -> None:
        set_total(p.iterations)
        bar.set_postfix_str(f"{psnr[0]}; {progress_text(p)}", refresh=True)

    return SolveProgress(on_step, on_progress, bar.close)


def _lines(total: int | None, label: str) -> SolveProgress:
    lines = _Lines(total, label)
    return SolveProgress(lines.on_step, lines.on_progress, lambda: None)


class _Lines:
    """Progress lines off a terminal (a log, a pipe)."""

    def __init__(self, total: int | None, label: str) -> None:
        self.total = total
        self.label = label
        self.last_step = time.perf_counter()
        self.last_beat = 0.0
        self.beats = False  # heartbeats came since the last step line

    def _of(self) -> str:
        return f"/{self.total}" if self.total is not None else ""

    def on_step(self, step: Step) -> None:
        if self.total is not None and step.iterations is not None:
            self.total = step.iterations
        now = time.perf_counter()
        if self.total is None:
            shown = step.iteration == 0 or now - self.last_step >= 1.0
        else:
            every = max(1, self.total // 5)
            shown = step.iteration % every == 0 or step.iteration == self.total
        if shown or self.beats:  # a long iteration that sent heartbeats: say it ended
            self.last_step = now
            self.beats = False
            console.progress(f"  {self.label} iteration {step.iteration:4d}{self._of()}: "
                             f"{step.psnr_db:6.2f} dB after {step.seconds:.2f} s")

    def on_progress(self, p: Progress) -> None:
        if self.total is not None:
            self.total = p.iterations
        self.beats = True
        now = time.perf_counter()
        if now - self.last_beat >= LINE_INTERVAL:
            self.last_beat = now
            console.progress(f"  {self.label} iteration {p.iteration:4d}{self._of()} under "
                             f"way: {progress_text(p)}")
