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
from numba import njit, prange

from optimize.problem import Problem
from optimize.solvers.base import (
    Callback,
    Recorder,
    SolveResult,
    StopRules,
    initial_absorbance,
    relative_change,
)


@njit(cache=True, parallel=True, fastmath=True)
def _gradient_step(y, step, g, x, amax, x_new, diff):
    """``x_new = clamp(y + step·g, 0, amax)``, ``diff = x_new − x``; returns
    ``⟨y − x_new, diff⟩`` (the restart test). Flat ``(P, C)`` views; ``step`` is ``(P, 1)``
    (one step per layer pixel) or ``(P, C)`` (one per pixel and channel)."""
    zero = y.dtype.type(0)
    test = 0.0
    per_channel = step.shape[1] > 1
    for p in prange(y.shape[0]):
        for c in range(y.shape[1]):
            s = step[p, c] if per_channel else step[p, 0]
            v = min(max(y[p, c] + s * g[p, c], zero), amax)
            d = v - x[p, c]
            x_new[p, c] = v
            diff[p, c] = d
            test += (y[p, c] - v) * d
    return test


@njit(cache=True, parallel=True, fastmath=True)
def _extrapolate(x_new, diff, beta, amax, y):
    """``y = clamp(x_new + beta·diff, 0, amax)`` (flat ``(P, C)`` views)."""
    zero = y.dtype.type(0)
    for p in prange(y.shape[0]):
        for c in range(y.shape[1]):
            y[p, c] = min(max(x_new[p, c] + beta * diff[p, c], zero), amax)


_WARMED: set[np.dtype] = set()


def warm_up_updates(dtype: np.dtype) -> None:
    """Compile the update kernels for ``dtype`` before the solve's clock starts."""
    if dtype in _WARMED:
        return
    _WARMED.add(dtype)
    a = np.zeros((2, 3), dtype=dtype)
    _gradient_step(a, np.ones((2, 1), dtype=dtype), a, a, dtype.type(1), a.copy(), a.copy())
    _extrapolate(a, a, dtype.type(0.5), dtype.type(1), a.copy())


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
    chans = x.shape[3]
    flat_step = step.reshape(-1, 1)
    amax = proj.dtype.type(problem.max_absorbance)

    def flat(a: np.ndarray) -> np.ndarray:
        return a.reshape(-1, chans)

    warm_up_updates(np.dtype(proj.dtype))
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
        # gradient step from the extrapolated point, fused with the restart test
        # ⟨y − x_new, x_new − x⟩ > 0: the step opposes the momentum
        test = _gradient_step(flat(y), flat_step, flat(pr.backprojection), flat(x), amax,
                              flat(x_new), flat(diff))
        if restart and iteration > 0 and test > 0.0:
            t = 1.0
            restarts.append(iteration)
        t_next = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        beta = (t - 1.0) / t_next
        t = t_next
        if track:
            np.copyto(previous_y, y)
        _extrapolate(flat(x_new), flat(diff), proj.dtype.type(beta), amax, flat(y))
        x, x_new = x_new, x
        iteration += 1
        seconds = rec.elapsed()
        if track:
            change = relative_change(y, previous_y, scratch=previous_y)
    return problem.result(y, rec, {"name": "fista", "step": s, "restart": restart},
                          weighted_residual=weighted, restarts=restarts)
