"""The solver registry: name → solver function with one signature, shared by the CLI,
the pipeline and ``compare-solvers``.

Every solver is called as ``function(problem, *, rules, relaxation, initial, callback,
**options)`` and returns a :class:`~optimize.solvers.base.SolveResult` whose history holds
the error of the displayed light field against the input, with wall seconds from the start of
the solve (set-up excluded), iteration 0 being the starting point.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from optimize.problem import Problem
from optimize.solvers.base import Callback, SolveResult, StopRules
from optimize.solvers.fista import fista
from optimize.solvers.lsq import lsq
from optimize.solvers.os_sart import os_sart
from optimize.solvers.sart import sart
from optimize.solvers.transmittance import transmittance_solver

SolverFunction = Callable[..., SolveResult]


@dataclass(frozen=True)
class SolverSpec:
    """A registered solver.

    Attributes
    ----------
    name
        Registry name (``--solver NAME``).
    function
        The solver.
    summary
        One line for help texts.
    relaxation
        ``(low, high, high_included)`` of the relaxation / step parameter, or ``None`` if the
        solver takes none.
    options
        Names of the solver-specific keyword options it accepts.
    """

    name: str
    function: SolverFunction
    summary: str
    relaxation: tuple[float, float, bool] | None
    options: tuple[str, ...] = ()

    def check_relaxation(self, value: float | None) -> float | None:
        """Return ``value`` if valid for this solver, else raise ``ValueError``."""
        if value is None:
            return None
        if self.relaxation is None:
            raise ValueError(f"solver {self.name} takes no relaxation, got {value!r}")
        low, high, closed = self.relaxation
        ok = isinstance(value, int | float) and math.isfinite(value) and low < value and (
            value <= high if closed else value < high)
        if not ok:
            interval = f"({low:g}, {high:g}{']' if closed else ')'}"
            raise ValueError(f"relaxation of {self.name} must lie in {interval}, got {value!r}")
        return float(value)


SOLVERS: dict[str, SolverSpec] = {
    s.name: s for s in (
        SolverSpec("sart", sart, "SART, thesis eq. 3.16 (the reference)", (0.0, 2.0, False)),
        SolverSpec("os-sart", os_sart, "SART over ordered subsets of view rows",
                   (0.0, 2.0, False), ("subsets", "ordering", "seed", "decay")),
        SolverSpec("fista", fista, "accelerated projected gradient (FISTA, restart) on "
                   "SART's weighted problem", (0.0, 1.0, True), ("restart",)),
        SolverSpec("transmittance", transmittance_solver, "the displayed error "
                   "‖exp(−Pα) − L‖²: Gauss–Newton-preconditioned FISTA after a few log-domain "
                   "FISTA iterations (or method lbfgsb: L-BFGS-B after SART)", (0.0, 2.0, False),
                   ("warm_start", "method", "memory")),
        SolverSpec("lsq", lsq, "scipy lsq_linear (trust-region reflective), small problems "
                   "only", None, ("tol", "max_unknowns")),
    )
}

#: Registered solver names, in a stable order.
SOLVER_NAMES: tuple[str, ...] = tuple(SOLVERS)


def get_solver(name: str) -> SolverSpec:
    """The :class:`SolverSpec` called ``name``; ``ValueError`` listing the choices otherwise."""
    try:
        return SOLVERS[name]
    except KeyError:
        raise ValueError(f"unknown solver {name!r}; choose one of {', '.join(SOLVER_NAMES)}") \
            from None


def check_options(name: str, options: dict | None) -> dict:
    """Return ``options`` if ``name`` accepts every key, else raise ``ValueError``."""
    spec = get_solver(name)
    opts = dict(options or {})
    unknown = sorted(set(opts) - set(spec.options))
    if unknown:
        accepted = ", ".join(spec.options) or "none"
        raise ValueError(f"solver {name} takes no option {', '.join(unknown)} "
                         f"(it accepts: {accepted})")
    return opts


def run_solver(name: str, problem: Problem, *, rules: StopRules | None = None,
               relaxation: float | None = None, initial: np.ndarray | None = None,
               callback: Callback | None = None, options: dict | None = None) -> SolveResult:
    """Run the solver ``name`` on ``problem``.

    Parameters
    ----------
    name
        A key of :data:`SOLVERS`.
    problem
        From :func:`optimize.problem.prepare_problem`.
    rules
        Stopping rules (default: 50 iterations).
    relaxation
        The solver's relaxation / step; ``None`` uses its default (and is the only value
        solvers without one accept).
    initial
        Starting absorbance, where the solver takes one.
    callback
        Receives every :class:`~optimize.solvers.base.Step`; ``True`` stops the solve.
    options
        Solver-specific keyword options (see :attr:`SolverSpec.options`).
    """
    spec = get_solver(name)
    lam = spec.check_relaxation(relaxation)
    kwargs = check_options(name, options)
    if lam is not None:
        kwargs["relaxation"] = lam
    return spec.function(problem, rules=rules, initial=initial, callback=callback, **kwargs)
