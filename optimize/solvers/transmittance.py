"""Transmittance-domain solver: minimise the displayed error itself, under the bounds.

The log-domain solvers (SART, OS-SART, FISTA, lsq) minimise ``Σ (b − P alpha)² / r``, which
weights dark and bright rays alike; the viewer sees ``exp(−P alpha)``. This solver minimises

``g(alpha) = ½ ‖exp(−P alpha) − L‖²``  subject to  ``0 ≤ alpha ≤ −log t_min``,

whose gradient is ``∇g = −Pᵀ[(e − L) ⊙ e]`` with ``e = exp(−P alpha)`` (a forward and an
adjoint projection per evaluation). It runs scipy's L-BFGS-B (bounded limited-memory BFGS)
on the variables ``x = alpha / d`` with ``d = √(1 / column sums)``, the square root of SART's
preconditioner, so that pixels crossed by many rays and by few have comparable curvature;
layer pixels no ray reaches are fixed at 0. ``g`` is not convex, so it starts from a few SART
iterations (which are part of the history and of the time).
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
from optimize.solvers.sart import sart, validate_relaxation
from optimize.validation import require_int_at_least

#: SART iterations before L-BFGS-B takes over (default).
DEFAULT_WARM_START = 5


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
        proj = self.problem.projector
        q = proj.forward(self.alpha(x))
        np.negative(q, out=q)
        np.exp(q, out=q)  # e = exp(−P alpha)
        r = q - self.problem.linear  # e − L
        value = 0.5 * float(np.sum(np.square(r, dtype=np.float64)))
        np.multiply(r, q, out=r)  # (e − L) ⊙ e
        grad = proj.adjoint(r).astype(np.float64)
        np.negative(grad, out=grad)  # ∇g = −Pᵀ[(e − L) ⊙ e], since ∂e/∂q = −e
        grad *= self.scale
        self.evaluations += 1
        if not math.isfinite(value) or not np.isfinite(grad).all():
            raise FloatingPointError("non-finite objective or gradient in the transmittance solver")
        return value, grad.ravel()


def transmittance_solver(problem: Problem, *, rules: StopRules | None = None,
                         relaxation: float = 1.0, initial: np.ndarray | None = None,
                         callback: Callback | None = None, warm_start: int = DEFAULT_WARM_START,
                         memory: int = 10) -> SolveResult:
    """Minimise the displayed error ``½ ‖exp(−P alpha) − L‖²`` under the bounds (L-BFGS-B).

    Parameters
    ----------
    problem
        From :func:`optimize.problem.prepare_problem`.
    rules
        Stopping rules (default: 50 iterations, counting the SART warm start).
    relaxation
        λ in (0, 2) of the SART warm start.
    initial
        Starting absorbance ``(N, H, W, C)`` (before the warm start); default all zero.
    callback
        Called with a :class:`~optimize.solvers.base.Step` after every iteration (and for
        iteration 0); returning ``True`` stops the solve.
    warm_start
        SART iterations before L-BFGS-B (≥ 0).
    memory
        L-BFGS memory (corrections kept, ≥ 1).

    Returns
    -------
    SolveResult
        ``info["evaluations"]``: objective evaluations of L-BFGS-B (each a forward and an
        adjoint projection); ``info["warm_start"]``: SART iterations run first;
        ``info["message"]``: scipy's message when L-BFGS-B stopped by itself.
    """
    lam = validate_relaxation(relaxation)
    require_int_at_least("warm_start", warm_start, 0)
    require_int_at_least("memory", memory, 1)
    rules = rules or StopRules()
    alpha0 = initial_absorbance(problem, initial)
    rec = Recorder(rules, callback)
    solver_desc = {"name": "transmittance", "warm_start": warm_start, "relaxation": lam,
                   "memory": memory}
    info: dict = {}

    # 1. the SART warm start, recorded as this solver's first iterations
    stopped_early = False

    def warm_step(step) -> bool | None:
        nonlocal stopped_early
        if rec.record(step.iteration, step.seconds, step.rmse, step.psnr_db, step.alpha):
            stopped_early = True
            return True
        return None

    warm = sart(problem, rules=StopRules(iterations=warm_start), relaxation=lam,
                initial=alpha0, callback=warm_step)
    alpha = warm.absorbance
    done = warm.final.iteration
    if stopped_early:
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
