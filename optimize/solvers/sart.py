"""SART, the Simultaneous Algebraic Reconstruction Technique (thesis eq. 3.16).

``alpha ← clamp(alpha + λ C Pᵀ R (b − P alpha), 0, −log t_min)`` with ``R = diag(1/row sums)``,
``C = diag(1/column sums)`` and ``b`` the log-domain target. For ``0 < λ < 2`` every step
decreases the weighted residual ``Σ (b − P alpha)² / r`` (projected, preconditioned gradient
descent with step ≤ 2/L, since ``‖R^½ P C^½‖ ≤ 1``). All colour channels are solved together.
"""

from __future__ import annotations

import numpy as np

from optimize.problem import Problem
from optimize.projectors import PassResult
from optimize.solvers.base import Callback, Solver, SolveResult, StopRules, initial_absorbance
from optimize.solvers.docs import shared_doc


class LogDomainSolver(Solver):
    """A solver whose iteration is one fused log-domain pass at :attr:`iterate` (forward
    projection, error, back projection; SART, FISTA): :meth:`evaluate` runs it and keeps it
    for the next :meth:`update` (:meth:`_take_pass`), and records its weighted residual."""

    operations = ("fused",)

    def _reset_passes(self) -> None:
        self._pass: PassResult | None = None
        self.weighted: list[float] = []

    def evaluate(self) -> float:
        self._pass = self.problem.residual_backprojection(self.iterate)
        self.weighted.append(self._pass.weighted_residual)
        return self._pass.squared_error

    def _take_pass(self) -> PassResult:
        """The pass at the current iterate (the one :meth:`evaluate` ran, else a new one)."""
        pr = self._pass if self._pass is not None else \
            self.problem.residual_backprojection(self.iterate)
        self._pass = None
        return pr


class SART(LogDomainSolver):
    """SART as a :class:`~optimize.solvers.base.Solver`: one fused pass per iteration (forward
    projection, error, back projection), ``alpha += λ C · (back projection)``, clamped.

    ``info["weighted_residual"]``: the weighted residual of every iterate measured (before
    each update).
    """

    name = "sart"
    relaxation_interval = (0.0, 2.0, False)

    def _setup(self) -> None:
        proj = self.problem.projector
        self.alpha = initial_absorbance(self.problem, self.initial)
        self._step = (self.relaxation * self.problem.inverse_column_sums).astype(proj.dtype)
        self._update = np.empty_like(self.alpha)
        self._reset_passes()

    @property
    def iterate(self) -> np.ndarray:
        return self.alpha

    def update(self) -> bool:
        pr = self._take_pass()
        self.alpha += np.multiply(self._step, pr.backprojection, out=self._update)
        self.problem.clamp(self.alpha)
        return True

    def describe(self) -> dict:
        return {"name": "sart", "relaxation": self.relaxation}

    def info(self) -> dict:
        return {"weighted_residual": list(self.weighted)}

    def _state(self) -> dict:
        return {"alpha": self.alpha.copy(), "weighted": list(self.weighted)}

    def _restore(self, state: dict) -> None:
        np.copyto(self.alpha, state["alpha"])
        self.weighted = [float(w) for w in state["weighted"]]


@shared_doc
def sart(problem: Problem, *, rules: StopRules | None = None, relaxation: float = 1.0,
         initial: np.ndarray | None = None, callback: Callback | None = None) -> SolveResult:
    """Solve ``problem`` with SART (:class:`SART` run to its stopping rules).

    Parameters
    ----------
    {{problem}}
    {{rules}}
    relaxation
        λ in (0, 2).
    {{initial}}
    {{callback}}

    Returns
    -------
    SolveResult
        With ``info["weighted_residual"]``: the weighted residual before each update.
    """
    return SART(problem, relaxation=relaxation, initial=initial).run(rules, callback)
