"""FISTA: accelerated projected gradient on SART's weighted log-domain problem.

Minimises ``f(alpha) = ½ Σ (b − P alpha)² / r`` over ``0 ≤ alpha ≤ −log t_min`` — the
problem SART solves — with SART's diagonal preconditioner ``C = diag(1/column sums)``:

``x_{k+1} = clamp(y_k + s C Pᵀ R (b − P y_k))``,
``y_{k+1} = clamp(x_{k+1} + β_k (x_{k+1} − x_k))``, ``β_k = (t_k − 1)/t_{k+1}``,
``t_{k+1} = (1 + √(1 + 4 t_k²)) / 2``.

Since ``‖R^½ P C^½‖ ≤ 1`` the step ``s`` must lie in ``(0, 1]`` (above 1 it diverges).
Momentum restarts (O'Donoghue & Candès 2015, gradient scheme) whenever the step opposes the
momentum, ``⟨y_k − x_{k+1}, x_{k+1} − x_k⟩ > 0``, which removes the ripples of plain FISTA.

Each iteration costs one fused pass at ``y_k`` (forward projection, error, back projection);
the extrapolated point is clamped to the bounds, so every ``y_k`` is a feasible set of layers
and the history records the error of exactly the layers returned if the solve stopped there.
"""

from __future__ import annotations

import math

import numpy as np

from optimize.problem import Problem
from optimize.solvers.base import (
    Callback,
    Recorder,
    SolveResult,
    StopRules,
    initial_absorbance,
    relative_change,
)


def validate_step(step: float) -> float:
    """Return ``step`` if it lies in (0, 1], else raise ``ValueError``."""
    if not isinstance(step, int | float) or not math.isfinite(step) or not 0.0 < step <= 1.0:
        raise ValueError(f"FISTA step must lie in (0, 1], got {step!r}")
    return float(step)


def fista(problem: Problem, *, rules: StopRules | None = None, relaxation: float = 1.0,
          initial: np.ndarray | None = None, callback: Callback | None = None,
          restart: bool = True) -> SolveResult:
    """Solve ``problem`` with SART-preconditioned FISTA and adaptive restart.

    Parameters
    ----------
    problem
        From :func:`optimize.problem.prepare_problem`.
    rules
        Stopping rules (default: 50 iterations).
    relaxation
        Step ``s`` in (0, 1] relative to the preconditioned Lipschitz bound.
    initial
        Starting absorbance ``(N, H, W, C)``; default all zero (clear layers).
    callback
        Called with a :class:`~optimize.solvers.base.Step` after every iteration (and for
        iteration 0); returning ``True`` stops the solve.
    restart
        Restart the momentum when it opposes the gradient step (default ``True``).

    Returns
    -------
    SolveResult
        ``info["weighted_residual"]``: ``Σ (b − P y_k)² / r`` per iteration;
        ``info["restarts"]``: the iterations at which the momentum restarted.
    """
    s = validate_step(relaxation)
    rules = rules or StopRules()
    proj = problem.projector
    x = initial_absorbance(problem, initial)
    y = x.copy()
    x_new = np.empty_like(x)
    diff = np.empty_like(x)
    track = rules.tolerance is not None  # the relative change costs three passes: only if asked
    previous_y = np.empty_like(x) if track else None
    step = (s * problem.inverse_column_sums).astype(proj.dtype)
    rec = Recorder(rules, callback)
    weighted: list[float] = []
    restarts: list[int] = []
    t = 1.0
    iteration = 0
    seconds = 0.0
    change: float | None = None
    while True:
        pr = problem.residual_backprojection(y)
        weighted.append(pr.weighted_residual)
        rmse, psnr_db = problem.error(pr.squared_error)
        if rec.record(iteration, seconds, rmse, psnr_db, y, change):
            break
        # gradient step from the extrapolated point
        np.multiply(step, pr.backprojection, out=x_new)
        x_new += y
        problem.clamp(x_new)
        np.subtract(x_new, x, out=diff)
        # ⟨y − x_new, x_new − x⟩ > 0: the step opposes the momentum (no temporary array)
        if restart and iteration > 0 and \
                float(np.vdot(y, diff)) - float(np.vdot(x_new, diff)) > 0.0:
            t = 1.0
            restarts.append(iteration)
        t_next = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        beta = (t - 1.0) / t_next
        t = t_next
        if track:
            np.copyto(previous_y, y)
        np.multiply(diff, proj.dtype.type(beta), out=y)
        y += x_new
        problem.clamp(y)
        x, x_new = x_new, x
        iteration += 1
        seconds = rec.elapsed()
        if track:
            change = relative_change(y, previous_y, scratch=previous_y)
    return problem.result(y, rec, {"name": "fista", "step": s, "restart": restart},
                          weighted_residual=weighted, restarts=restarts)
