"""What every solver shares: history, stopping rules, callbacks, the result, and the
:class:`Solver` base class whose one :meth:`Solver.run` drives every solver.

A solver is an object with a set-up (:meth:`Solver.setup`, untimed: scratch, compiled
kernels), an update (:meth:`Solver.step`, one iteration) and an objective
(:meth:`Solver.objective`, the displayed error of the current iterate). :meth:`Solver.run`
owns everything around them (the clock, the history, the stopping rules, the callbacks and
cancellation), so a solve can be stepped by hand, stopped, resumed (run again, or
:meth:`Solver.state` into a new solver with :meth:`Solver.restore`) and observed.

Observers get two kinds of event: a :class:`Step` after every completed iteration (the
history records these, one entry each), and, from solvers whose iterations are long (``lsq``
solves a whole colour channel in one), :class:`Progress` heartbeats while an iteration is
under way (throttled; never recorded). A solver sends those through :meth:`Solver.heartbeat`,
which also ends the iteration early (:class:`StepCancelled`) once the run's ``cancel`` is set.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np

from optimize.atomic import atomic_path
from optimize.validation import require_int_at_least

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from optimize.problem import Problem


@dataclass(frozen=True)
class HistoryEntry:
    """Error of the displayed light field ``exp(−P alpha)`` against the input, after ``iteration``.

    ``seconds`` is the wall time since the solve started (set-up excluded) at which that
    iterate existed; iteration 0 is the starting point.
    """

    iteration: int
    seconds: float
    rmse: float
    psnr_db: float


@dataclass(frozen=True)
class Step:
    """What a callback receives after each iteration (``alpha`` must not be modified).

    ``iterations`` is the most iterations the solve takes under its rules as the solver
    applies them (``lsq``: one per colour channel, whatever was asked); ``None`` where unknown.
    """

    iteration: int
    seconds: float
    rmse: float
    psnr_db: float
    alpha: np.ndarray
    iterations: int | None = None


#: A callback returns ``True`` to stop the solve (early stop); anything else continues.
Callback = Callable[[Step], object]


@dataclass(frozen=True)
class Progress:
    """A heartbeat while an iteration is under way: how far it has got (no iterate, no error).

    Attributes
    ----------
    iteration
        The iteration in progress (one more than those completed).
    iterations
        The most iterations the solve takes (as :attr:`Step.iterations`).
    seconds
        Solve time so far (set-up excluded).
    part
        What the iteration is doing, for people (``"channel 2/3"``).
    done, total, unit
        How far that part has got: ``done`` of ``total`` (``None``: not known) ``unit``.
    counts
        Further counters, e.g. ``{"operator applications": 1234}``.
    """

    iteration: int
    iterations: int
    seconds: float
    part: str
    done: int
    total: int | None
    unit: str
    counts: dict[str, int] = field(default_factory=dict)


#: Receives :class:`Progress` heartbeats; what it returns is ignored (``cancel`` stops a solve).
ProgressCallback = Callable[[Progress], object]


class StepCancelled(Exception):
    """Raised by :meth:`Solver.heartbeat` inside an iteration once the run's ``cancel`` is set;
    :meth:`Solver.run` catches it and ends the solve at the last completed iterate."""


@dataclass(frozen=True)
class StopRules:
    """When to stop; the first rule that holds ends the solve.

    Parameters
    ----------
    iterations
        Maximum number of iterations (≥ 0).
    time_budget
        Wall seconds after which no new iteration starts (``None``: no limit).
    target_psnr
        Stop once the PSNR reaches this many dB.
    tolerance
        Stop once ``‖alpha_k − alpha_{k−1}‖ / ‖alpha_k‖`` falls below this.
    """

    iterations: int = 50
    time_budget: float | None = None
    target_psnr: float | None = None
    tolerance: float | None = None

    def __post_init__(self) -> None:
        require_int_at_least("iterations", self.iterations, 0)
        for name in ("time_budget", "target_psnr", "tolerance"):
            v = getattr(self, name)
            positive = name != "target_psnr"
            if v is not None and (not math.isfinite(v) or (positive and v <= 0)):
                raise ValueError(f"{name} must be a finite number{' > 0' if positive else ''}, got {v!r}")


@dataclass
class SolveResult:
    """Layers found by a solver and how it got there.

    Attributes
    ----------
    transmittance
        ``(N, H, W, C)`` float32 in ``[t_min, 1]``; layer 0 nearest the backlight.
    absorbance
        ``−log transmittance`` as iterated, same shape.
    history
        One :class:`HistoryEntry` per iteration, starting with iteration 0.
    stopped_by
        Which rule ended the solve: ``iterations``, ``time_budget``, ``target_psnr``,
        ``tolerance`` or ``callback``; ``converged`` where a solver's own convergence test
        (scipy's, for ``lsq`` and ``transmittance``) ended it first.
    solver
        Solver name and parameters.
    info
        What was left out and counted: ``unreached_pixels``, ``missed_rays``.
    """

    transmittance: np.ndarray
    absorbance: np.ndarray
    history: list[HistoryEntry]
    stopped_by: str
    solver: dict
    info: dict = field(default_factory=dict)

    @property
    def final(self) -> HistoryEntry:
        """The last history entry (the returned layers' error)."""
        return self.history[-1]

    def history_csv(self) -> str:
        """The history as CSV text with columns ``iteration,seconds,rmse_model,psnr_model_db``
        (the error of the solver's own model of the display against the input)."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["iteration", "seconds", "rmse_model", "psnr_model_db"])
        for h in self.history:
            w.writerow([h.iteration, f"{h.seconds:.6f}", f"{h.rmse:.8g}", f"{h.psnr_db:.6f}"])
        return buf.getvalue()


class Recorder:
    """Records history, calls the callback and applies the stopping rules for a solver loop.

    ``history`` and ``offset`` (seconds already spent) continue an earlier run of the same
    solve: the clock then reads ``offset`` plus the time since this recorder was created.
    """

    def __init__(self, rules: StopRules, callback: Callback | None = None,
                 history: list[HistoryEntry] | None = None, offset: float = 0.0) -> None:
        self.rules = rules
        self.callback = callback
        self.history: list[HistoryEntry] = history if history is not None else []
        self.offset = float(offset)
        self.start = time.perf_counter()
        self.stopped_by = "iterations"

    def elapsed(self) -> float:
        """Seconds of the solve so far: ``offset`` plus those since the recorder was created."""
        return self.offset + time.perf_counter() - self.start

    def record(self, iteration: int, seconds: float, rmse: float, psnr_db: float,
               alpha: np.ndarray, change: float | None = None) -> bool:
        """Add an entry; return ``True`` if the solve must stop after it."""
        if not (math.isfinite(rmse) and math.isfinite(psnr_db)):
            raise FloatingPointError(f"non-finite error at iteration {iteration}: rmse={rmse}")
        self.history.append(HistoryEntry(iteration, seconds, rmse, psnr_db))
        step = Step(iteration, seconds, rmse, psnr_db, alpha, self.rules.iterations)
        if self.callback is not None and self.callback(step) is True:
            self.stopped_by = "callback"
            return True
        return self.check(iteration, psnr_db, change)

    def check(self, iteration: int, psnr_db: float, change: float | None = None) -> bool:
        """Apply the stopping rules to the iterate just measured (without recording it);
        return ``True`` if the solve must stop, with the rule in ``stopped_by``."""
        r = self.rules
        if r.target_psnr is not None and psnr_db >= r.target_psnr:
            self.stopped_by = "target_psnr"
            return True
        if r.tolerance is not None and change is not None and change < r.tolerance:
            self.stopped_by = "tolerance"
            return True
        if iteration >= r.iterations:
            self.stopped_by = "iterations"
            return True
        if r.time_budget is not None and self.elapsed() >= r.time_budget:
            self.stopped_by = "time_budget"
            return True
        return False


def initial_absorbance(problem: Problem, initial: np.ndarray | None) -> np.ndarray:
    """A fresh, clamped starting absorbance in the projector's dtype (zeros: clear layers).

    Raises ``ValueError`` if ``initial`` has the wrong shape or holds NaN/Inf.
    """
    shape = problem.layer_array_shape
    dtype = problem.projector.dtype
    if initial is None:  # (the fixed layers, if any, at their values)
        return problem.clamp(np.zeros(shape, dtype=dtype))
    a = np.asarray(initial)
    if a.shape != shape:
        raise ValueError(f"initial absorbance must have shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("initial absorbance holds NaN or Inf values")
    return problem.clamp(np.array(a, dtype=dtype))


def relative_change(current: np.ndarray, previous: np.ndarray,
                    scratch: np.ndarray | None = None) -> float:
    """``‖current − previous‖ / ‖current‖`` (0 when both are 0).

    ``scratch`` (same shape and dtype) avoids a temporary array; the norms use BLAS in the
    arrays' dtype (float32 norms are accurate to ~1e-7 relative, ample for a stopping rule).
    """
    diff = np.subtract(current, previous, out=scratch)
    d = diff.ravel()
    c = current.ravel()
    norm = math.sqrt(max(float(np.dot(c, c)), 0.0))
    change = math.sqrt(max(float(np.dot(d, d)), 0.0))
    if norm > 0:
        return change / norm
    return 0.0 if change == 0 else math.inf


class Cancel(Protocol):
    """What :meth:`Solver.run` accepts as ``cancel`` (a :class:`threading.Event` is one)."""

    def is_set(self) -> bool:
        """``True`` once the solve must stop."""
        ...


#: ``(low, high, high_included)``: the open or half-open interval of a relaxation parameter.
Interval = tuple[float, float, bool]


def check_relaxation(solver: str, value: object, interval: Interval) -> float:
    """Return ``value`` as float if it lies in ``interval``, else raise ``ValueError`` naming
    the solver and the interval (the one relaxation check of every solver)."""
    low, high, closed = interval
    if (isinstance(value, int | float) and not isinstance(value, bool)
            and math.isfinite(value) and low < value and (value <= high if closed else value < high)):
        return float(value)
    right = "]" if closed else ")"
    raise ValueError(f"relaxation of {solver} must lie in ({low:g}, {high:g}{right}, "
                     f"got {value!r}")


@dataclass
class _Beat:
    """Where :meth:`Solver.heartbeat` sends its events during one :meth:`Solver.run`."""

    callback: ProgressCallback | None
    cancel: Cancel | None
    recorder: Recorder
    last: float


class Solver(ABC):
    """An iterative solver of a :class:`~optimize.problem.Problem`, one update per step.

    Subclasses set :attr:`name` (and :attr:`relaxation_interval`, :attr:`default_relaxation`)
    and implement :meth:`_setup`, :meth:`evaluate`, :meth:`update`, :attr:`iterate` and
    :meth:`describe`; optionally :meth:`info`, :meth:`final_absorbance`, :meth:`adapt_rules`,
    :meth:`ended_by` and :meth:`_state` / :meth:`_restore` (resuming). A solver whose
    iterations are long calls :meth:`heartbeat` while one is under way.

    Parameters
    ----------
    problem
        From :func:`optimize.problem.prepare_problem`.
    relaxation
        The relaxation or step parameter in :attr:`relaxation_interval` (``None``: the default).
    initial
        Starting absorbance ``(N, H, W, C)``; default all zero (clear layers).

    Attributes
    ----------
    iteration
        Updates done so far (0: the starting point).
    seconds
        Solve time (set-up excluded) at which the current iterate existed, over all runs.
    history
        One :class:`HistoryEntry` per iterate measured by :meth:`run`, over all runs.
    stopped_by
        The rule that ended the last :meth:`run` (``None`` before one).
    progress_interval
        Least seconds between two :class:`Progress` events (default 0.5: two a second).
    """

    #: Registry name.
    name: ClassVar[str] = ""
    #: Interval of the relaxation parameter, ``None`` if the solver takes none.
    relaxation_interval: ClassVar[Interval | None] = (0.0, 2.0, False)
    #: The relaxation used when none is given.
    default_relaxation: ClassVar[float | None] = 1.0
    #: The projector operations the solve runs (:meth:`~optimize.projectors.Projector.prepare`
    #: compiles their kernels in :meth:`setup`, before the clock starts, and only theirs).
    operations: ClassVar[tuple[str, ...]] = ("forward", "adjoint", "fused")
    #: Least seconds between two :class:`Progress` events (an instance may set its own).
    progress_interval: float = 0.5

    def __init__(self, problem: Problem, *, relaxation: float | None = None,
                 initial: np.ndarray | None = None) -> None:
        self.problem = problem
        if self.relaxation_interval is None:
            if relaxation is not None:
                raise ValueError(f"solver {self.name} takes no relaxation, got {relaxation!r}")
            self.relaxation: float | None = None
        else:
            value = self.default_relaxation if relaxation is None else relaxation
            self.relaxation = check_relaxation(self.name, value, self.relaxation_interval)
        self.initial = initial
        self.iteration = 0
        self.seconds = 0.0
        self.history: list[HistoryEntry] = []
        self.stopped_by: str | None = None
        self._ready = False
        self._beat: _Beat | None = None

    @property
    def _required_relaxation(self) -> float:
        """:attr:`relaxation` of a solver that takes one (``RuntimeError`` otherwise)."""
        if self.relaxation is None:
            raise RuntimeError(f"solver {self.name} takes no relaxation")
        return self.relaxation

    # ------------------------------------------------------------------ what a solver is

    @abstractmethod
    def _setup(self) -> None:
        """Allocate the iterate and scratch, compile kernels (not timed)."""

    @abstractmethod
    def evaluate(self) -> float:
        """Sum of squared linear-domain errors of :attr:`iterate` (the displayed light field
        against the input). May keep the pass it ran for the next :meth:`update`."""

    @abstractmethod
    def update(self) -> bool:
        """One iteration: replace :attr:`iterate` by the next one. Return ``False`` (and
        change nothing) where the solver has ended by itself (converged)."""

    @property
    @abstractmethod
    def iterate(self) -> np.ndarray:
        """The absorbance ``(N, H, W, C)`` the history measures (do not modify)."""

    @abstractmethod
    def describe(self) -> dict:
        """Solver name and parameters (``SolveResult.solver``)."""

    def info(self) -> dict:
        """The solver's own entries of ``SolveResult.info``."""
        return {}

    def final_absorbance(self) -> np.ndarray:
        """The layers a result returns (a copy: the solve may go on)."""
        return self.iterate.copy()

    def adapt_rules(self, rules: StopRules) -> StopRules:
        """The rules :meth:`run` applies, given the caller's (a solver may read some itself)."""
        return rules

    def ended_by(self, rule: str) -> str:
        """``stopped_by`` of the result, given the rule that ended the loop."""
        return rule

    def _state(self) -> dict:
        """The solver's own state: arrays and JSON values (see :meth:`state`)."""
        return {"alpha": self.iterate.copy()}

    def _restore(self, state: dict) -> None:
        """Load :meth:`_state`'s output (after :meth:`_setup`)."""
        np.copyto(self.iterate, state["alpha"])

    # ------------------------------------------------------------------ driving it

    def setup(self) -> None:
        """Set the solver up once (idempotent; :meth:`run` and :meth:`step` call it)."""
        if not self._ready:
            log.debug("%s: set-up (scratch, kernel compile/warm-up) starts", self.name)
            t0 = time.perf_counter()
            self.problem.projector.prepare(self.operations)
            self._setup()
            self._ready = True
            log.debug("%s: set-up done in %.2f s", self.name, time.perf_counter() - t0)

    def objective(self) -> tuple[float, float]:
        """RMSE and PSNR (dB) of the displayed light field of the current iterate."""
        self.setup()
        return self.problem.error(self.evaluate())

    def heartbeat(self, part: str, done: int, total: int | None = None, unit: str = "",
                  counts: dict[str, int] | None = None) -> None:
        """Report how far the iteration under way has got, from inside :meth:`update`.

        Cheap enough to call from every operator application: the run's progress callback
        gets a :class:`Progress` at most every :attr:`progress_interval` seconds. Raises
        :class:`StepCancelled` once the run's ``cancel`` is set (:meth:`update` must then
        leave :attr:`iterate` as it was, the last completed iterate). Outside :meth:`run`
        (:meth:`step` called by hand) it does nothing.
        """
        beat = self._beat
        if beat is None:
            return
        if beat.callback is not None:
            # throttled on the solve's own clock, the one the heartbeats report (it leaves out
            # the time spent measuring the error between iterations)
            now = beat.recorder.elapsed()
            if now - beat.last >= self.progress_interval:
                beat.last = now
                beat.callback(Progress(self.iteration + 1, beat.recorder.rules.iterations,
                                       now, part, int(done), total, unit,
                                       dict(counts or {})))
        if beat.cancel is not None and beat.cancel.is_set():
            raise StepCancelled(f"{self.name}: cancelled during iteration {self.iteration + 1}")

    def step(self) -> bool:
        """Advance one iteration; ``False`` where the solver had ended by itself."""
        self.setup()
        if not self.update():
            return False
        self.iteration += 1
        return True

    def run(self, rules: StopRules | None = None, callback: Callback | None = None,
            cancel: Cancel | None = None, progress: ProgressCallback | None = None
            ) -> SolveResult:
        """Step until a stopping rule holds; a later call resumes where this one stopped.

        Parameters
        ----------
        rules
            Stopping rules (default: 50 iterations); ``iterations`` and ``time_budget`` count
            from the start of the solve, over all runs.
        callback
            Called with a :class:`Step` after every iteration (and for the first iterate of
            the solve); returning ``True`` stops the solve (``stopped_by == "callback"``).
        cancel
            Checked after every measured iterate (and by :meth:`heartbeat` within an
            iteration); once set, the solve stops (``stopped_by == "cancelled"``) with the
            layers of the last iterate measured.
        progress
            Receives :class:`Progress` heartbeats while an iteration is under way, from
            solvers that send them (``lsq``); at most every :attr:`progress_interval` seconds.

        Returns
        -------
        SolveResult
            The layers of the last iterate and the whole history.
        """
        rules = self.adapt_rules(rules or StopRules())
        self.setup()
        if log.isEnabledFor(logging.INFO):
            log.info("%s: solve starts at iteration %d (%s)", self.name, self.iteration,
                     ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in asdict(rules).items()
                               if v is not None))
        rec = Recorder(rules, callback, self.history, self.seconds)
        track = rules.tolerance is not None  # the relative change costs three passes: only if asked
        previous = np.empty_like(self.iterate) if track else None
        # resumed: the iterate was measured by the run that stopped here
        measured = bool(self.history) and self.history[-1].iteration == self.iteration
        self._beat = _Beat(progress, cancel, rec, rec.elapsed())
        try:
            self._loop(rec, previous, measured, cancel)
        finally:
            self._beat = None
        self.stopped_by = rec.stopped_by = self.ended_by(rec.stopped_by)
        last = self.history[-1] if self.history else None
        log.info("%s: solve stopped by %s at iteration %d after %.2f s%s", self.name,
                 self.stopped_by, self.iteration, self.seconds,
                 f", {last.psnr_db:.2f} dB PSNR" if last is not None else "")
        return self.problem.result(self.final_absorbance(), rec, self.describe(), **self.info())

    def _loop(self, rec: Recorder, previous: np.ndarray | None, measured: bool,
              cancel: Cancel | None) -> None:
        """:meth:`run`'s measure–check–step loop; leaves the rule that ended it in ``rec``."""
        change: float | None = None
        while True:
            rmse, psnr_db = self.problem.error(self.evaluate())
            if measured:
                measured = False
                if not (math.isfinite(rmse) and math.isfinite(psnr_db)):
                    raise FloatingPointError(f"non-finite error at iteration {self.iteration}")
                stop = rec.check(self.iteration, psnr_db)
            else:
                stop = rec.record(self.iteration, self.seconds, rmse, psnr_db, self.iterate,
                                  change)
            if stop:
                break
            if cancel is not None and cancel.is_set():
                rec.stopped_by = "cancelled"
                break
            if previous is not None:
                np.copyto(previous, self.iterate)
            try:
                stepped = self.step()
            except StepCancelled:
                log.info("%s: cancelled during iteration %d", self.name, self.iteration + 1)
                rec.stopped_by = "cancelled"
                break
            if not stepped:
                rec.stopped_by = "converged"
                break
            self.seconds = rec.elapsed()
            if previous is not None:
                change = relative_change(self.iterate, previous, scratch=previous)

    # ------------------------------------------------------------------ resuming

    def state(self) -> dict:
        """Everything a new solver of the same problem and options needs to go on exactly
        where this one is: counters, history and the solver's own arrays and values."""
        self.setup()
        return {"solver": self.name, "iteration": self.iteration, "seconds": self.seconds,
                "history": [asdict(h) for h in self.history], **self._state()}

    def restore(self, state: dict) -> None:
        """Continue from ``state`` (:meth:`state` of a solver of the same problem and
        options); ``ValueError`` if it is another solver's."""
        if state.get("solver") != self.name:
            raise ValueError(f"solver state is of {state.get('solver')!r}, not {self.name!r}")
        self.setup()
        self.iteration = int(state["iteration"])
        self.seconds = float(state["seconds"])
        self.history = [HistoryEntry(**h) for h in state["history"]]
        self._restore(state)


def save_state(state: dict, path: str | os.PathLike) -> None:
    """Write a :meth:`Solver.state` to ``path`` (``.npz``: the arrays, and the other values
    as JSON), atomically."""
    arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
    values = {k: v for k, v in state.items() if not isinstance(v, np.ndarray)}
    if "_values" in arrays:
        raise ValueError("solver state must not hold an entry named '_values'")
    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
        # numpy's stub types **kwds of savez against its allow_pickle: bool keyword
        np.savez(fh, _values=np.array(json.dumps(values)), **arrays)  # type: ignore[arg-type]


def load_state(path: str | os.PathLike) -> dict:
    """Read a state written by :func:`save_state`; ``ValueError`` naming the file if it is
    not one."""
    try:
        with np.load(path, allow_pickle=False) as data:
            state = json.loads(str(data["_values"]))
            state.update({k: data[k] for k in data.files if k != "_values"})
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"{path}: not a solver state file ({exc})") from exc
    return state
