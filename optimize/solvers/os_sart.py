"""OS-SART: SART over ordered subsets of views (Wang & Jiang 2004; TIGRE's ``OS_SART``).

One iteration is a cycle over all subsets; each subset ``s`` updates
``alpha ← clamp(alpha + λ C_s P_sᵀ R_s (b_s − P_s alpha))`` with its own column sums ``C_s``.
With one subset it is SART. The history records, per cycle, the error of the displayed light
field of the iterate at the start of the next cycle over *all* views: the first subset's pass
of a cycle measures its views, and the other subsets' errors at that same iterate cost one
extra pass over ``(S − 1)/S`` of the views. That measurement is the price of an exact history.
"""

from __future__ import annotations

import json

import numpy as np

from optimize.problem import Problem
from optimize.projectors import PassResult
from optimize.solvers.base import Callback, Solver, SolveResult, StopRules, initial_absorbance
from optimize.solvers.docs import shared_doc
from optimize.solvers.subsets import split_problem

#: Default number of subsets (at most the number of view rows).
DEFAULT_SUBSETS = 3


class OSSART(Solver):
    """OS-SART as a :class:`~optimize.solvers.base.Solver`: an iteration is one cycle over all
    subsets (see the module docstring and :func:`os_sart` for the options)."""

    name = "os-sart"
    operations = ("fused",)
    relaxation_interval = (0.0, 2.0, False)

    def __init__(self, problem: Problem, *, relaxation: float | None = None,
                 initial: np.ndarray | None = None, subsets: int | None = None,
                 ordering: str = "angular-distance", seed: int = 0, decay: float = 1.0) -> None:
        super().__init__(problem, relaxation=relaxation, initial=initial)
        if not isinstance(decay, int | float) or not 0.0 < decay <= 1.0:
            raise ValueError(f"OS-SART relaxation decay must lie in (0, 1], got {decay!r}")
        u_count, v_count = problem.projector.layout.views
        if subsets is None:
            subsets = max(1, min(DEFAULT_SUBSETS, u_count if u_count > 1 else v_count))
        self.subsets = subsets
        self.ordering = ordering
        self.seed = seed
        self.decay = float(decay)
        self._rng = np.random.default_rng(seed)
        self.parts, self.axis = split_problem(problem, subsets, ordering, self._rng)

    def _setup(self) -> None:
        dtype = self.problem.projector.dtype
        self._steps = [(self.relaxation * p.inverse_column_sums).astype(dtype) for p in self.parts]
        self.alpha = initial_absorbance(self.problem, self.initial)
        self.order = list(range(len(self.parts)))
        self._pass: PassResult | None = None

    @property
    def iterate(self) -> np.ndarray:
        return self.alpha

    def _subset_pass(self, m: int) -> PassResult:
        p = self.parts[m]
        return p.projector.residual_backprojection(self.alpha, p.target, p.linear)

    def evaluate(self) -> float:
        self._pass = self._subset_pass(self.order[0])
        squared = self._pass.squared_error
        for m in self.order[1:]:  # the error of the same iterate on the other views
            squared += self._subset_pass(m).squared_error
        return squared

    def update(self) -> bool:
        pr = self._pass if self._pass is not None else self._subset_pass(self.order[0])
        self._pass = None
        factor = self.alpha.dtype.type(self.decay ** self.iteration)
        self.alpha += factor * self._steps[self.order[0]] * pr.backprojection
        self.problem.clamp(self.alpha)
        for m in self.order[1:]:
            self.alpha += factor * self._steps[m] * self._subset_pass(m).backprojection
            self.problem.clamp(self.alpha)
        if self.ordering == "random":  # the next cycle's order
            self.order = [int(m) for m in self._rng.permutation(len(self.parts))]
        return True

    def describe(self) -> dict:
        return {"name": "os-sart", "relaxation": self.relaxation, "subsets": len(self.parts),
                "ordering": self.ordering, "seed": self.seed, "decay": self.decay}

    def info(self) -> dict:
        return {"subsets": {"axis": "view rows" if self.axis == 0 else "view columns",
                            "lines": [p.lines.tolist() for p in self.parts]}}

    def _state(self) -> dict:
        return {"alpha": self.alpha.copy(), "order": list(self.order),
                "rng": json.dumps(self._rng.bit_generator.state)}

    def _restore(self, state: dict) -> None:
        np.copyto(self.alpha, state["alpha"])
        self.order = [int(m) for m in state["order"]]
        self._rng.bit_generator.state = json.loads(state["rng"])


@shared_doc
def os_sart(problem: Problem, *, rules: StopRules | None = None, relaxation: float = 1.0,
            initial: np.ndarray | None = None, callback: Callback | None = None,
            subsets: int | None = None, ordering: str = "angular-distance",
            seed: int = 0, decay: float = 1.0) -> SolveResult:
    """Solve ``problem`` with OS-SART.

    Parameters
    ----------
    {{problem}}
    rules
        Stopping rules (default: 50 cycles); an iteration is one cycle over all subsets.
    relaxation
        λ in (0, 2).
    {{initial}}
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
    return OSSART(problem, relaxation=relaxation, initial=initial, subsets=subsets,
                  ordering=ordering, seed=seed, decay=decay).run(rules, callback)
