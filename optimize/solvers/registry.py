"""The solver registry: name → solver class, shared by the CLI, the pipeline and
``compare-solvers``.

Every solver is made as ``factory(problem, *, relaxation, initial, **options)``
(:func:`make_solver`), a :class:`~optimize.solvers.base.Solver` that can be stepped, run,
stopped and resumed; :func:`run_solver` makes one and runs it. The result's history holds the
error of the displayed light field against the input, with wall seconds from the start of the
solve (set-up excluded), iteration 0 being the starting point.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from optimize.choices import SOLVER_NAMES
from optimize.problem import Problem
from optimize.solvers.base import (
    Callback,
    Cancel,
    Interval,
    ProgressCallback,
    Solver,
    SolveResult,
    StopRules,
    check_relaxation,
)
from optimize.solvers.fista import FISTA
from optimize.solvers.lsq import LSQ
from optimize.solvers.os_sart import OSSART
from optimize.solvers.sart import SART
from optimize.solvers.transmittance import transmittance_solver_object

SolverFactory = Callable[..., Solver]


@dataclass(frozen=True)
class SolverSpec:
    """A registered solver.

    Attributes
    ----------
    name
        Registry name (``--solver NAME``).
    factory
        Makes the solver: ``factory(problem, *, relaxation, initial, **options)``.
    summary
        One line for help texts.
    relaxation
        ``(low, high, high_included)`` of the relaxation / step parameter, or ``None`` if the
        solver takes none.
    options
        Names of the solver-specific keyword options it accepts.
    """

    name: str
    factory: SolverFactory
    summary: str
    relaxation: Interval | None
    options: tuple[str, ...] = ()

    def check_relaxation(self, value: float | None) -> float | None:
        """Return ``value`` if valid for this solver, else raise ``ValueError``."""
        if value is None:
            return None
        if self.relaxation is None:
            raise ValueError(f"solver {self.name} takes no relaxation, got {value!r}")
        return check_relaxation(self.name, value, self.relaxation)


SOLVERS: dict[str, SolverSpec] = {
    s.name: s for s in (
        SolverSpec("sart", SART, "SART, thesis eq. 3.16 (the reference)",
                   SART.relaxation_interval),
        SolverSpec("os-sart", OSSART, "SART over ordered subsets of view rows",
                   OSSART.relaxation_interval, ("subsets", "ordering", "seed", "decay")),
        SolverSpec("fista", FISTA, "accelerated projected gradient (FISTA, restart) on "
                   "SART's weighted problem", FISTA.relaxation_interval, ("restart",)),
        SolverSpec("transmittance", transmittance_solver_object, "the displayed error "
                   "‖exp(−Pα) − L‖²: Gauss–Newton-preconditioned FISTA after a few log-domain "
                   "FISTA iterations (or method lbfgsb: L-BFGS-B after SART)", (0.0, 2.0, False),
                   ("warm_start", "method", "memory")),
        SolverSpec("lsq", LSQ, "scipy lsq_linear (trust-region reflective), small problems "
                   "only", None, ("tol", "max_unknowns")),
    )
}

# SOLVER_NAMES (the keys of SOLVERS, in this order) comes from optimize.choices, where the
# parsers read it without importing the solvers (tests/optimize/test_choices.py compares them).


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


def make_solver(name: str, problem: Problem, *, relaxation: float | None = None,
                initial: np.ndarray | None = None, options: dict | None = None) -> Solver:
    """The solver ``name`` on ``problem``, set to go (not yet set up or run).

    Parameters
    ----------
    name
        A key of :data:`SOLVERS`.
    problem
        From :func:`optimize.problem.prepare_problem`.
    relaxation
        The solver's relaxation / step; ``None`` uses its default (and is the only value
        solvers without one accept).
    initial
        Starting absorbance, where the solver takes one.
    options
        Solver-specific keyword options (see :attr:`SolverSpec.options`).
    """
    spec = get_solver(name)
    lam = spec.check_relaxation(relaxation)
    kwargs = check_options(name, options)
    if lam is not None:
        kwargs["relaxation"] = lam
    return spec.factory(problem, initial=initial, **kwargs)


def run_solver(name: str, problem: Problem, *, rules: StopRules | None = None,
               relaxation: float | None = None, initial: np.ndarray | None = None,
               callback: Callback | None = None, options: dict | None = None,
               cancel: Cancel | None = None, progress: ProgressCallback | None = None
               ) -> SolveResult:
    """Run the solver ``name`` on ``problem`` to its stopping rules.

    Parameters
    ----------
    name, problem, relaxation, initial, options
        As :func:`make_solver`.
    rules
        Stopping rules (default: 50 iterations).
    callback
        Receives every :class:`~optimize.solvers.base.Step`; ``True`` stops the solve.
    cancel
        Once set (a :class:`threading.Event`), the solve stops after the iteration in progress
        (``lsq``: within it, at its next operator application).
    progress
        Receives :class:`~optimize.solvers.base.Progress` heartbeats during long iterations.
    """
    solver = make_solver(name, problem, relaxation=relaxation, initial=initial, options=options)
    try:
        return solver.run(rules, callback, cancel, progress)
    finally:
        close = getattr(solver, "close", None)
        if close is not None:
            close()
