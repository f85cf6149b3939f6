"""SART, the Simultaneous Algebraic Reconstruction Technique (thesis eq. 3.16).

``alpha ← clamp(alpha + λ C Pᵀ R (b − P alpha), 0, −log t_min)`` with ``R = diag(1/row sums)``,
``C = diag(1/column sums)`` and ``b`` the log-domain target. For ``0 < λ < 2`` every step
decreases the weighted residual ``Σ (b − P alpha)² / r`` (projected, preconditioned gradient
descent with step ≤ 2/L, since ``‖R^½ P C^½‖ ≤ 1``). All colour channels are solved together.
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


def validate_relaxation(relaxation: float) -> float:
    """Return ``relaxation`` if it lies in (0, 2), else raise ``ValueError``."""
    if not isinstance(relaxation, int | float) or not math.isfinite(relaxation) \
            or not 0.0 < relaxation < 2.0:
        raise ValueError(f"relaxation λ must lie in (0, 2), got {relaxation!r}")
    return float(relaxation)


def sart(problem: Problem, *, rules: StopRules | None = None, relaxation: float = 1.0,
         initial: np.ndarray | None = None, callback: Callback | None = None) -> SolveResult:
    """Solve ``problem`` with SART.

    Parameters
    ----------
    problem
        From :func:`optimize.problem.prepare_problem`.
    rules
        Stopping rules (default: 50 iterations).
    relaxation
        λ in (0, 2).
    initial
        Starting absorbance ``(N, H, W, C)``; default all zero (clear layers).
    callback
        Called with a :class:`~optimize.solvers.base.Step` after every iteration (and for
        iteration 0); returning ``True`` stops the solve.

    Returns
    -------
    SolveResult
        With ``info["weighted_residual"]``: the weighted residual before each update.
    """
    lam = validate_relaxation(relaxation)
    rules = rules or StopRules()
    proj = problem.projector
    alpha = initial_absorbance(problem, initial)
    step = (lam * problem.inverse_column_sums).astype(proj.dtype)
    rec = Recorder(rules, callback)
    weighted: list[float] = []
    iteration = 0
    seconds = 0.0
    change: float | None = None
    track = rules.tolerance is not None  # the relative change costs three passes: only if asked
    previous = np.empty_like(alpha) if track else None
    update = np.empty_like(alpha)
    while True:
        pr = problem.residual_backprojection(alpha)
        weighted.append(pr.weighted_residual)
        rmse, psnr_db = problem.error(pr.squared_error)
        if rec.record(iteration, seconds, rmse, psnr_db, alpha, change):
            break
        if track:
            np.copyto(previous, alpha)
        alpha += np.multiply(step, pr.backprojection, out=update)
        problem.clamp(alpha)
        iteration += 1
        seconds = rec.elapsed()
        if track:
            change = relative_change(alpha, previous, scratch=previous)
    return problem.result(alpha, rec, {"name": "sart", "relaxation": lam}, weighted_residual=weighted)
