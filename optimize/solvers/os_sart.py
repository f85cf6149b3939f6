"""OS-SART: SART over ordered subsets of views (Wang & Jiang 2004; TIGRE's ``OS_SART``).

One iteration is a cycle over all subsets; each subset ``s`` updates
``alpha ← clamp(alpha + λ C_s P_sᵀ R_s (b_s − P_s alpha))`` with its own column sums ``C_s``.
With one subset it is SART. The history records, per cycle, the error of the displayed light
field of the iterate at the start of the next cycle over *all* views: the first subset's pass
of a cycle measures its views, and the other subsets' errors at that same iterate cost one
extra pass over ``(S − 1)/S`` of the views. That measurement is the price of an exact history.
"""

from __future__ import annotations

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
from optimize.solvers.sart import validate_relaxation
from optimize.solvers.subsets import split_problem

#: Default number of subsets (at most the number of view rows).
DEFAULT_SUBSETS = 3


def os_sart(problem: Problem, *, rules: StopRules | None = None, relaxation: float = 1.0,
            initial: np.ndarray | None = None, callback: Callback | None = None,
            subsets: int | None = None, ordering: str = "angular-distance",
            seed: int = 0, decay: float = 1.0) -> SolveResult:
    """Solve ``problem`` with OS-SART.

    Parameters
    ----------
    problem
        From :func:`optimize.problem.prepare_problem`.
    rules
        Stopping rules (default: 50 cycles); an iteration is one cycle over all subsets.
    relaxation
        λ in (0, 2).
    initial
        Starting absorbance ``(N, H, W, C)``; default all zero (clear layers).
    callback
        Called with a :class:`~optimize.solvers.base.Step` after every cycle (and for
        iteration 0); returning ``True`` stops the solve.
    subsets
        Number of view subsets, each made of whole view rows (view columns for a light
        field with one view row); default ``min(3, view rows)``.
    ordering
        ``ordered``, ``random`` or ``angular-distance`` (see :mod:`optimize.solvers.subsets`).
    seed
        Seed of the ``random`` ordering.
    decay
        Relaxation reduction per cycle in (0, 1] (TIGRE's ``lambdared``): cycle ``k`` uses
        ``λ · decay^k``. With constant λ (``decay = 1``, default) OS-SART is fastest early but
        ends in a limit cycle a little off the least-squares solution; ``decay < 1`` removes it.

    Returns
    -------
    SolveResult
        ``info["subsets"]``: the view lines of each subset and the axis they index.
    """
    lam = validate_relaxation(relaxation)
    if not isinstance(decay, int | float) or not 0.0 < decay <= 1.0:
        raise ValueError(f"OS-SART relaxation decay must lie in (0, 1], got {decay!r}")
    rules = rules or StopRules()
    u_count, v_count = problem.projector.layout.views
    if subsets is None:
        subsets = max(1, min(DEFAULT_SUBSETS, u_count if u_count > 1 else v_count))
    rng = np.random.default_rng(seed)
    parts, axis = split_problem(problem, subsets, ordering, rng)
    steps = [(lam * p.inverse_column_sums).astype(problem.projector.dtype) for p in parts]
    alpha = initial_absorbance(problem, initial)
    track = rules.tolerance is not None  # the relative change costs three passes: only if asked
    previous = np.empty_like(alpha) if track else None
    order = list(range(len(parts)))
    rec = Recorder(rules, callback)
    iteration = 0
    seconds = 0.0
    change: float | None = None
    while True:
        if ordering == "random" and iteration > 0:
            order = list(rng.permutation(len(parts)))
        first = parts[order[0]]
        pr = first.projector.residual_backprojection(alpha, first.target, first.linear)
        squared = pr.squared_error
        for m in order[1:]:  # the error of the same iterate on the other views
            p = parts[m]
            squared += p.projector.residual_backprojection(alpha, p.target, p.linear).squared_error
        rmse, psnr_db = problem.error(squared)
        if rec.record(iteration, seconds, rmse, psnr_db, alpha, change):
            break
        if track:
            np.copyto(previous, alpha)
        factor = alpha.dtype.type(decay ** iteration)
        alpha += factor * steps[order[0]] * pr.backprojection
        problem.clamp(alpha)
        for m in order[1:]:
            p = parts[m]
            pr = p.projector.residual_backprojection(alpha, p.target, p.linear)
            alpha += factor * steps[m] * pr.backprojection
            problem.clamp(alpha)
        iteration += 1
        seconds = rec.elapsed()
        if track:
            change = relative_change(alpha, previous, scratch=previous)
    return problem.result(alpha, rec, {"name": "os-sart", "relaxation": lam, "subsets": len(parts),
                                       "ordering": ordering, "seed": seed, "decay": decay},
                          subsets={"axis": "view rows" if axis == 0 else "view columns",
                                   "lines": [p.lines.tolist() for p in parts]})
