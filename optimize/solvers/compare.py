"""Run several solvers on one problem and compare their error against run time."""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Sequence

import numpy as np

from optimize.problem import Problem
from optimize.solvers.base import Callback, HistoryEntry, SolveResult, StopRules
from optimize.solvers.registry import check_options, get_solver, run_solver


def warm_up(problem: Problem) -> None:
    """Run each projector operation once, so compilation does not count against a solver."""
    proj = problem.projector
    alpha = np.zeros(problem.layer_array_shape, dtype=proj.dtype)
    problem.residual_backprojection(alpha)
    proj.adjoint(proj.forward(alpha))


def time_to_target(history: Sequence[HistoryEntry], target_psnr: float) -> HistoryEntry | None:
    """The first history entry whose PSNR reaches ``target_psnr`` dB, or ``None``."""
    for h in history:
        if h.psnr_db >= target_psnr:
            return h
    return None


def best_within(history: Sequence[HistoryEntry], seconds: float) -> HistoryEntry:
    """The entry with the highest PSNR among those reached within ``seconds``."""
    within = [h for h in history if h.seconds <= seconds] or [history[0]]
    return max(within, key=lambda h: h.psnr_db)


def compare_solvers(problem: Problem, names: Sequence[str], rules: StopRules, *,
                    relaxation: float | None = None, options: dict[str, dict] | None = None,
                    callback_for: Callable[[str], Callback | None] | None = None,
                    ) -> dict[str, SolveResult]:
    """Run every solver in ``names`` on ``problem`` under the same ``rules``.

    Parameters
    ----------
    problem
        From :func:`optimize.problem.prepare_problem`; every solver sees the same one.
    names
        Registered solver names, run in this order (duplicates are rejected).
    rules
        Stopping rules applied to each solver.
    relaxation
        Passed to the solvers that take a relaxation (``None``: each its default).
    options
        Per solver name, its solver-specific options.
    callback_for
        Returns the progress callback for a solver name (or ``None``).

    Every name and option is validated before the first solver runs; the projector is warmed
    up first, so no solver pays for compilation.
    """
    if not names:
        raise ValueError("no solvers to compare")
    if len(set(names)) != len(names):
        raise ValueError(f"solvers listed more than once: {', '.join(names)}")
    options = options or {}
    for name in options:
        get_solver(name)
    for name in names:
        spec = get_solver(name)
        check_options(name, options.get(name))
        if spec.relaxation is not None:
            spec.check_relaxation(relaxation)
    warm_up(problem)
    results: dict[str, SolveResult] = {}
    for name in names:
        lam = relaxation if get_solver(name).relaxation is not None else None
        cb = callback_for(name) if callback_for is not None else None
        results[name] = run_solver(name, problem, rules=rules, relaxation=lam,
                                   callback=cb, options=options.get(name))
    return results


def comparison_csv(results: dict[str, SolveResult]) -> str:
    """CSV text with columns ``solver,iteration,seconds,psnr_model_db,rmse_model`` (the solver
    model's error)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["solver", "iteration", "seconds", "psnr_model_db", "rmse_model"])
    for name, r in results.items():
        for h in r.history:
            w.writerow([name, h.iteration, f"{h.seconds:.6f}", f"{h.psnr_db:.6f}", f"{h.rmse:.8g}"])
    return buf.getvalue()


def target_table(results: dict[str, SolveResult], targets: Sequence[float]) -> list[dict]:
    """Per solver: final PSNR and seconds, and per target the seconds/iteration reaching it."""
    rows = []
    for name, r in results.items():
        row: dict = {"solver": name, "final_psnr_model_db": r.final.psnr_db,
                     "final_seconds": r.final.seconds, "iterations": r.final.iteration,
                     "stopped_by": r.stopped_by, "targets": {}}
        for t in targets:
            hit = time_to_target(r.history, t)
            row["targets"][f"{t:.2f}"] = (None if hit is None else
                                          {"seconds": hit.seconds, "iteration": hit.iteration})
        rows.append(row)
    return rows
