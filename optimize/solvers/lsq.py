"""``lsq``: scipy's bounded linear least squares as an exactness reference for small problems.

Solves SART's weighted log-domain problem ``min Σ (b − P alpha)² / r`` over
``0 ≤ alpha ≤ −log t_min`` with ``scipy.optimize.lsq_linear(method='trf')`` — the
trust-region reflective algorithm the thesis used through MATLAB's ``lsqlin`` — one channel at
a time, on ``R^½ P`` as a ``LinearOperator`` (the projector's, explicit or matrix-free). It is
slow (minutes for what SART does in a second), so larger problems are refused.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.optimize import lsq_linear
from scipy.sparse.linalg import LinearOperator

from optimize.problem import Problem
from optimize.projector import log_target
from optimize.solvers.base import Callback, Recorder, SolveResult, StopRules
from optimize.validation import require_int_at_least, require_positive

#: Largest problem ``lsq`` accepts by default: layer pixels per channel.
LSQ_MAX_UNKNOWNS = 20_000


class ProblemTooLargeError(ValueError):
    """The problem exceeds what a solver accepts."""


def _weighted_operator(problem: Problem) -> tuple[LinearOperator, np.ndarray]:
    """``R^½ P`` for one channel (float64 vectors) and the per-ray weights ``R^½``."""
    proj = problem.projector
    rs = proj.row_sums().astype(np.float64)
    w = np.zeros(rs.shape)
    np.divide(1.0, np.sqrt(rs, where=rs > 0, out=np.zeros_like(rs)), out=w, where=rs > 0)
    w = w.ravel()
    base = proj.as_linear_operator()

    def matvec(x: np.ndarray) -> np.ndarray:
        return w * base.matvec(np.asarray(x, dtype=proj.dtype).ravel()).astype(np.float64)

    def rmatvec(y: np.ndarray) -> np.ndarray:
        yy = (w * np.asarray(y, dtype=np.float64).ravel()).astype(proj.dtype)
        return base.rmatvec(yy).astype(np.float64)

    return LinearOperator(base.shape, matvec=matvec, rmatvec=rmatvec, dtype=np.float64), w


def lsq(problem: Problem, *, rules: StopRules | None = None, relaxation: float | None = None,
        initial: np.ndarray | None = None, callback: Callback | None = None,
        tol: float = 1e-10, max_unknowns: int = LSQ_MAX_UNKNOWNS) -> SolveResult:
    """Solve ``problem``'s weighted log-domain least squares exactly with ``lsq_linear``.

    Parameters
    ----------
    problem
        From :func:`optimize.problem.prepare_problem`.
    rules
        ``iterations`` caps the trust-region iterations per channel; ``target_psnr`` and
        ``time_budget`` are checked between channels; ``tolerance`` is passed as ``tol``.
    relaxation, initial
        Not used by ``lsq``: must be ``None`` (``lsq_linear`` takes no starting point).
    callback
        Called after iteration 0 (clear layers) and after each channel is solved.
    tol
        ``lsq_linear``'s tolerance (when ``rules.tolerance`` is not set).
    max_unknowns
        Refuse problems with more layer pixels per channel than this.

    Returns
    -------
    SolveResult
        History: iteration 0, then one entry per solved channel (iteration = channels
        solved). ``info["trf_iterations"]``: trust-region iterations per channel;
        ``info["objective"]``: ``Σ (b − P alpha)² / r`` at the result;
        ``info["status"]``: ``lsq_linear``'s status per channel.

    Raises
    ------
    ProblemTooLargeError
        If the problem has more than ``max_unknowns`` unknowns per channel.
    """
    if relaxation is not None:
        raise ValueError("lsq takes no relaxation (lsq_linear has no step size)")
    if initial is not None:
        raise ValueError("lsq takes no initial absorbance (lsq_linear chooses its start)")
    require_int_at_least("max_unknowns", max_unknowns, 1)
    rules = rules or StopRules()
    tol = require_positive("tol", rules.tolerance if rules.tolerance is not None else tol)
    n_rays, n_unknowns = problem.projector.shape
    if n_unknowns > max_unknowns:
        raise ProblemTooLargeError(
            f"lsq (scipy lsq_linear) is an exactness reference for small problems: this one has "
            f"{n_unknowns:,} layer pixels per channel, more than the limit of {max_unknowns:,}; "
            f"use fista or sart, or fewer/smaller layers")
    proj = problem.projector
    operator, w = _weighted_operator(problem)
    alpha = np.zeros(problem.layer_array_shape, dtype=proj.dtype)
    unreached = (problem.inverse_column_sums[..., 0] == 0)
    rec = Recorder(replace(rules, iterations=problem.channels), callback)
    pr = problem.residual_backprojection(alpha)
    statuses: list[int] = []
    iterations: list[int] = []
    stop = rec.record(0, 0.0, *problem.error(pr.squared_error), alpha)
    # the log-domain target, built here and not through problem.target, which would keep it on
    # the shared problem and hand it to every later solver's passes
    target = log_target(problem.linear, problem.projector.row_sums(), problem.max_absorbance)
    for c in range(problem.channels):
        if stop:
            break
        b = w * target[..., c].astype(np.float64).ravel()
        res = lsq_linear(operator, b, bounds=(0.0, problem.max_absorbance), method="trf",
                         tol=tol, lsq_solver="lsmr", max_iter=max(rules.iterations, 1))
        x = res.x.reshape(problem.projector.layer_shape)
        x[unreached] = 0.0  # columns no ray reaches do not enter the objective; keep them clear
        alpha[..., c] = x
        problem.clamp(alpha)
        statuses.append(int(res.status))
        iterations.append(int(res.nit))
        pr = problem.residual_backprojection(alpha)
        stop = rec.record(c + 1, rec.elapsed(), *problem.error(pr.squared_error), alpha)
    if len(statuses) == problem.channels and rec.stopped_by == "iterations" and \
            all(s > 0 for s in statuses):
        rec.stopped_by = "converged"
    return problem.result(alpha, rec, {"name": "lsq", "method": "trf", "tol": tol},
                          objective=pr.weighted_residual, status=statuses,
                          trf_iterations=iterations, rays=n_rays)
