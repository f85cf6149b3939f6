"""Transmittance-domain solver: minimise the displayed error itself, under the bounds.

The log-domain solvers (SART, OS-SART, FISTA, lsq) minimise ``Σ (b − P alpha)² / r``, which
weights dark and bright rays alike; the viewer sees ``exp(−P alpha)``. This solver minimises

``g(alpha) = ½ ‖exp(−P alpha) − L‖²``  subject to  ``0 ≤ alpha ≤ −log t_min``,

whose gradient is ``∇g = −Pᵀ[(e − L) ⊙ e]`` with ``e = exp(−P alpha)``. ``g`` is not convex,
so both methods start from a few iterations of a log-domain solver (part of the history and
of the time). Layer pixels no ray reaches are fixed at 0.

``method="fista"`` (default, fast)
    After ``warm_start`` iterations of log-domain FISTA, accelerated projected gradient
    (FISTA with gradient and function restart) on ``g`` in the projector's dtype, one fused
    pass per iteration (:meth:`~optimize.problem.Problem.transmittance_backprojection`). It is
    preconditioned by the Gauss–Newton majorizer: ``Pᵀ E² P ≼ D = diag(Pᵀ [e² ⊙ r])`` (``r``
    the row sums; ``P ≥ 0``), the transmittance analogue of SART's ``diag(Pᵀ R P 1)``, so the
    step is ``s / D`` per layer pixel and channel. ``D`` carries the factor ``e²`` — a pixel
    seen only through dark rays gets a large step, its gradient being small by the same
    factor; ``D`` is floored at ``10⁻³ ×`` the pixel's column sum. It is computed once, in
    the first pass after the warm start (from that iterate's ``e``). A rise of ``g``
    restarts the momentum; a second rise within two iterations halves ``s`` and recomputes
    ``D`` at the current iterate (the steps overshoot).

    The warm start matters because ``D`` is built from its ``e``. Measured (PSNR after a fixed number of
    iterations in all, built-in perspective and oblique RGB scenes, 9×9 views at 128² and
    256²): switching after 3 log-domain iterations was best at 40–70 iterations in all four
    cases; after 5 or 8 it lost 0.003–0.01 and 0.01–0.02 dB at 50, after 10/15/20 0.01/0.02/
    0.03 dB, and switching at once (``D`` from clear layers, far too large) 0.2 dB. The step
    ``s = 1`` never restarted there; ``s = 1.3`` restarted every 10–15 iterations and ended
    0.03 dB lower.
``method="lbfgsb"``
    scipy's L-BFGS-B (float64, one transmittance pass per evaluation) on the
    variables ``x = alpha / d`` with ``d = √(1 / column sums)``, after ``warm_start`` SART
    iterations. Slower per iteration; kept for small problems and as a reference.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize

from optimize.problem import Problem
from optimize.solvers.base import (
    Callback,
    Recorder,
    SolveResult,
    StopRules,
    initial_absorbance,
    relative_change,
)
from optimize.solvers.fista import _extrapolate, _gradient_step, fista, warm_up_updates
from optimize.solvers.sart import sart, validate_relaxation
from optimize.validation import require_int_at_least

#: Log-domain iterations (FISTA, or SART for L-BFGS-B) before the transmittance stage (default;
#: see the module docstring for the measurements behind it).
DEFAULT_WARM_START = 3

#: The methods of :func:`transmittance_solver`.
METHODS = ("fista", "lbfgsb")

#: Relative rise of the displayed error that counts as an increase (function restart); below
#: it, float32 rounding of the error sum could restart the momentum near convergence.
INCREASE_TOLERANCE = 1e-5

#: A rise of the error within this many iterations of the previous one halves the step: the
#: momentum had no time to build up, so the steps themselves overshoot.
OSCILLATION_WINDOW = 2

#: Floor of the Gauss–Newton majorizer ``D``, relative to the pixel's column sum.
CURVATURE_FLOOR = 1e-3


class _Objective:
    """``g`` and its gradient in the scaled variables, on float64 vectors (scipy's side)."""

    def __init__(self, problem: Problem, scale: np.ndarray) -> None:
        self.problem = problem
        self.scale = scale  # (N, H, W, C) float64, 0 where no ray reaches
        self.shape = problem.layer_array_shape
        self.evaluations = 0

    def alpha(self, x: np.ndarray) -> np.ndarray:
        a = (x.reshape(self.shape) * self.scale).astype(self.problem.projector.dtype)
        return self.problem.clamp(a)

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        tp = self.problem.transmittance_backprojection(self.alpha(x))  # one (fused) pass
        value = 0.5 * tp.squared_error
        grad = tp.backprojection.astype(np.float64)
        np.negative(grad, out=grad)  # ∇g = −Pᵀ[(e − L) ⊙ e], since ∂e/∂q = −e
        grad *= self.scale
        self.evaluations += 1
        if not math.isfinite(value) or not np.isfinite(grad).all():
            raise FloatingPointError("non-finite objective or gradient in the transmittance solver")
        return value, grad.ravel()


def transmittance_solver(problem: Problem, *, rules: StopRules | None = None,
                         relaxation: float = 1.0, initial: np.ndarray | None = None,
                         callback: Callback | None = None, warm_start: int = DEFAULT_WARM_START,
                         method: str = "fista", memory: int = 10) -> SolveResult:
    """Minimise the displayed error ``½ ‖exp(−P alpha) − L‖²`` under the bounds.

    Parameters
    ----------
    problem
        From :func:`optimize.problem.prepare_problem`.
    rules
        Stopping rules (default: 50 iterations, counting the warm start). The relative change
        is that of the returned iterate, also during the warm start.
    relaxation
        In (0, 2). ``method="fista"``: the step ``s`` relative to the Gauss–Newton majorizer
        (default 1; above ~1.3 it can oscillate and is then halved). ``method="lbfgsb"``:
        λ of the SART warm start.
    initial
        Starting absorbance ``(N, H, W, C)`` (before the warm start); default all zero.
    callback
        Called with a :class:`~optimize.solvers.base.Step` after every iteration (and for
        iteration 0); returning ``True`` stops the solve.
    warm_start
        Log-domain iterations first (≥ 0): FISTA (``"fista"``) or SART (``"lbfgsb"``).
    method
        ``"fista"`` (default) or ``"lbfgsb"``, see the module docstring.
    memory
        L-BFGS memory (corrections kept, ≥ 1; ``"lbfgsb"`` only).

    Returns
    -------
    SolveResult
        ``info["warm_start"]``: log-domain iterations run first. ``"fista"``:
        ``info["restarts"]`` (iterations at which the momentum restarted),
        ``info["step_reductions"]`` (iterations at which ``s`` was halved), ``info["step"]``
        (the final ``s``). ``"lbfgsb"``: ``info["evaluations"]`` (objective evaluations, each
        one transmittance pass) and ``info["message"]`` (scipy's, when L-BFGS-B
        stopped by itself).
    """
    if method not in METHODS:
        raise ValueError(f"transmittance method must be one of {', '.join(METHODS)}, "
                         f"got {method!r}")
    if method == "fista":
        return _fista_method(problem, rules=rules, relaxation=relaxation, initial=initial,
                             callback=callback, warm_start=warm_start)
    return _lbfgsb_method(problem, rules=rules, relaxation=relaxation, initial=initial,
                          callback=callback, warm_start=warm_start, memory=memory)


def _warm_recorder(rec: Recorder, track: bool) -> tuple[Callback, dict]:
    """A callback that records the warm start's steps in ``rec`` (with the relative change
    of its iterates when ``track``); ``state["stopped"]`` tells whether ``rec`` said stop."""
    state: dict = {"stopped": False, "previous": None}

    def on_step(step) -> bool | None:
        change = None
        if track:
            if state["previous"] is not None:
                change = relative_change(step.alpha, state["previous"])
            state["previous"] = step.alpha.copy()
        seconds = rec.elapsed() if step.iteration > 0 else 0.0
        if rec.record(step.iteration, seconds, step.rmse, step.psnr_db, step.alpha, change):
            state["stopped"] = True
            return True
        return None

    return on_step, state


def _fista_method(problem: Problem, *, rules: StopRules | None, relaxation: float,
                  initial: np.ndarray | None, callback: Callback | None,
                  warm_start: int) -> SolveResult:
    """``method="fista"``: log-domain FISTA warm start, then Gauss–Newton-preconditioned FISTA
    on the displayed error (see the module docstring)."""
    s = validate_relaxation(relaxation)
    require_int_at_least("warm_start", warm_start, 0)
    rules = rules or StopRules()
    proj = problem.projector
    dtype = np.dtype(proj.dtype)
    alpha0 = initial_absorbance(problem, initial)
    warm_up_updates(dtype)
    rec = Recorder(rules, callback)
    track = rules.tolerance is not None
    solver_desc = {"name": "transmittance", "method": "fista", "warm_start": warm_start,
                   "step": s}

    # 1. log-domain FISTA, recorded as this solver's first iterations
    on_step, warm_state = _warm_recorder(rec, track)
    warm = fista(problem, rules=StopRules(iterations=warm_start), initial=alpha0,
                 callback=on_step)
    done = warm.final.iteration
    reached = problem.inverse_column_sums > 0  # (N, H, W, 1)
    x = np.where(reached, warm.absorbance, 0).astype(dtype)
    if warm_state["stopped"]:
        return problem.result(x, rec, solver_desc, warm_start=done, restarts=[],
                              step_reductions=[], step=s)

    # 2. FISTA on the displayed error, step s / D
    chans = x.shape[3]
    amax = dtype.type(problem.max_absorbance)
    column_sums = np.divide(1.0, problem.inverse_column_sums,
                            out=np.zeros(problem.inverse_column_sums.shape, dtype=np.float64),
                            where=reached)
    floor = (CURVATURE_FLOOR * column_sums).astype(dtype)

    def steps_from(curvature: np.ndarray, size: float) -> np.ndarray:
        d = np.maximum(curvature, floor)
        out = np.zeros(curvature.shape, dtype=dtype)
        np.divide(dtype.type(size), d, out=out, where=np.broadcast_to(reached, d.shape))
        return out.reshape(-1, chans)

    def flat(a: np.ndarray) -> np.ndarray:
        return a.reshape(-1, chans)

    y = x.copy()
    x_new = np.empty_like(x)
    diff = np.empty_like(x)
    previous_y = np.empty_like(x) if track else None
    tp = problem.transmittance_backprojection(y, curvature=True)
    step = steps_from(tp.curvature, s)
    restarts: list[int] = []
    reductions: list[int] = []
    t = 1.0
    refresh = False
    last_rise = -OSCILLATION_WINDOW - 1  # iteration of the last rise of the error
    previous_error = tp.squared_error
    iteration = done
    while True:
        test = _gradient_step(flat(y), step, flat(tp.backprojection), flat(x), amax,
                              flat(x_new), flat(diff))
        if test > 0.0:  # gradient restart: the step opposes the momentum
            t = 1.0
            if not restarts or restarts[-1] != iteration:
                restarts.append(iteration)
        t_next = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        beta = (t - 1.0) / t_next
        t = t_next
        if track:
            np.copyto(previous_y, y)
        _extrapolate(flat(x_new), flat(diff), dtype.type(beta), amax, flat(y))
        x, x_new = x_new, x
        iteration += 1
        seconds = rec.elapsed()
        change = relative_change(y, previous_y, scratch=previous_y) if track else None
        tp = problem.transmittance_backprojection(y, curvature=refresh)
        if refresh:  # the majorizer at the current iterate, for the reduced step
            step = steps_from(tp.curvature, s)
            refresh = False
        rmse, psnr_db = problem.error(tp.squared_error)
        if rec.record(iteration, seconds, rmse, psnr_db, y, change):
            break
        if tp.squared_error > previous_error * (1.0 + INCREASE_TOLERANCE):
            # function restart: the error went up, the next step is a plain one
            t = 1.0
            restarts.append(iteration)
            if iteration - last_rise <= OSCILLATION_WINDOW:  # rising again: the step is too long
                s *= 0.5
                step *= dtype.type(0.5)
                reductions.append(iteration)
                refresh = True
            last_rise = iteration
        previous_error = tp.squared_error
    return problem.result(y, rec, solver_desc, warm_start=done, restarts=restarts,
                          step_reductions=reductions, step=s)


def _lbfgsb_method(problem: Problem, *, rules: StopRules | None, relaxation: float,
                   initial: np.ndarray | None, callback: Callback | None, warm_start: int,
                   memory: int) -> SolveResult:
    """``method="lbfgsb"``: SART warm start, then scipy's L-BFGS-B on scaled variables."""
    lam = validate_relaxation(relaxation)
    require_int_at_least("warm_start", warm_start, 0)
    require_int_at_least("memory", memory, 1)
    rules = rules or StopRules()
    alpha0 = initial_absorbance(problem, initial)
    rec = Recorder(rules, callback)
    solver_desc = {"name": "transmittance", "method": "lbfgsb", "warm_start": warm_start,
                   "relaxation": lam, "memory": memory}
    info: dict = {}

    # 1. the SART warm start, recorded as this solver's first iterations
    warm_step, warm_state = _warm_recorder(rec, rules.tolerance is not None)
    warm = sart(problem, rules=StopRules(iterations=warm_start), relaxation=lam,
                initial=alpha0, callback=warm_step)
    alpha = warm.absorbance
    done = warm.final.iteration
    if warm_state["stopped"]:
        return problem.result(alpha, rec, solver_desc, evaluations=0, warm_start=done)

    # 2. L-BFGS-B on the scaled variables
    inv = problem.inverse_column_sums.astype(np.float64)
    scale = np.broadcast_to(np.sqrt(inv), problem.layer_array_shape).copy()
    reached = scale > 0
    objective = _Objective(problem, scale)
    x0 = np.zeros(scale.shape)
    np.divide(alpha, scale, out=x0, where=reached)
    upper = np.zeros(scale.shape)
    np.divide(problem.max_absorbance, scale, out=upper, where=reached)
    bounds = np.stack([np.zeros(x0.size), upper.ravel()], axis=1)
    state = {"iteration": done, "alpha": alpha, "stopped": False}

    def on_iteration(intermediate_result) -> None:
        a = objective.alpha(intermediate_result.x)
        state["iteration"] += 1
        change = relative_change(a, state["alpha"])
        state["alpha"] = a
        rmse, psnr_db = problem.error(2.0 * float(intermediate_result.fun))
        if rec.record(state["iteration"], rec.elapsed(), rmse, psnr_db, a, change):
            state["stopped"] = True
            raise StopIteration

    remaining = rules.iterations - done
    result = minimize(objective, x0.ravel(), jac=True, method="L-BFGS-B", bounds=bounds,
                      callback=on_iteration,
                      options={"maxiter": remaining + 1, "maxcor": memory, "ftol": 1e-15,
                               "gtol": 0.0, "maxls": 30, "maxfun": 10 * remaining + 20})
    if not state["stopped"]:  # L-BFGS-B ended by itself (converged or line search failed)
        rec.stopped_by = "converged"
        info["message"] = str(result.message)
    alpha = state["alpha"]
    return problem.result(alpha, rec, solver_desc, **info, evaluations=objective.evaluations,
                          warm_start=done)
