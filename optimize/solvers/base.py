"""What every solver shares: history, stopping rules, callbacks and the result."""

from __future__ import annotations

import csv
import io
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from optimize.validation import require_int_at_least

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
    """What a callback receives after each iteration (``alpha`` must not be modified)."""

    iteration: int
    seconds: float
    rmse: float
    psnr_db: float
    alpha: np.ndarray


#: A callback returns ``True`` to stop the solve (early stop); anything else continues.
Callback = Callable[[Step], object]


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
    """Records history, calls the callback and applies the stopping rules for a solver loop."""

    def __init__(self, rules: StopRules, callback: Callback | None = None) -> None:
        self.rules = rules
        self.callback = callback
        self.history: list[HistoryEntry] = []
        self.start = time.perf_counter()
        self.stopped_by = "iterations"

    def elapsed(self) -> float:
        """Seconds since the recorder was created."""
        return time.perf_counter() - self.start

    def record(self, iteration: int, seconds: float, rmse: float, psnr_db: float,
               alpha: np.ndarray, change: float | None = None) -> bool:
        """Add an entry; return ``True`` if the solve must stop after it."""
        if not (math.isfinite(rmse) and math.isfinite(psnr_db)):
            raise FloatingPointError(f"non-finite error at iteration {iteration}: rmse={rmse}")
        self.history.append(HistoryEntry(iteration, seconds, rmse, psnr_db))
        r = self.rules
        step = Step(iteration, seconds, rmse, psnr_db, alpha)
        if self.callback is not None and self.callback(step) is True:
            self.stopped_by = "callback"
            return True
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
    if initial is None:
        return np.zeros(shape, dtype=dtype)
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
