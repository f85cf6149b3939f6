"""Transmittance-domain solver: minimise the displayed error itself, under the bounds.

The log-domain solvers (SART, OS-SART, FISTA, lsq) minimise ``Σ (b − P alpha)² / r``, which
weights dark and bright rays alike; the viewer sees ``exp(−P alpha)``. This solver minimises

``g(alpha) = ½ ‖exp(−P alpha) − L‖²``  subject to  ``0 ≤ alpha ≤ −log t_min``,

whose gradient is ``∇g = −Pᵀ[(e − L) ⊙ e]`` with ``e = exp(−P alpha)``. ``g`` is not convex,
so both methods start from a few iterations of a log-domain solver (part of the history and
of the time). Layer pixels no ray reaches are fixed at 0.

``method="fista"`` (default, fast)
    After ``warm_start`` iterations of log-domain FISTA, accelerated projected gradient
    (FISTA with gradient and function restart) on ``g`` in the projector's dtype, one fused
    pass per iteration (:meth:`~optimize.problem.Problem.transmittance_backprojection`). It is
    preconditioned by the Gauss–Newton majorizer: ``Pᵀ E² P ≼ D = diag(Pᵀ [e² ⊙ r])`` (``r``
    the row sums; ``P ≥ 0``), the transmittance analogue of SART's ``diag(Pᵀ R P 1)``, so the
    step is ``s / D`` per layer pixel and channel. ``D`` carries the factor ``e²`` — a pixel
    seen only through dark rays gets a large step, its gradient being small by the same
    factor; ``D`` is floored at ``10⁻³ ×`` the pixel's column sum. It is computed once, in
    the first pass after the warm start (from that iterate's ``e``). A rise of ``g``
    restarts the momentum; a second rise within two iterations halves ``s`` and recomputes
    ``D`` at the current iterate (the steps overshoot).

    The warm start matters because ``D`` is built from its ``e``. Measured (PSNR after a fixed number of
    iterations in all, built-in perspective and oblique RGB scenes, 9×9 views at 128² and
    256²): switching after 3 log-domain iterations was best at 40–70 iterations in all four
    cases; after 5 or 8 it lost 0.003–0.01 and 0.01–0.02 dB at 50, after 10/15/20 0.01/0.02/
    0.03 dB, and switching at once (``D`` from clear layers, far too large) 0.2 dB. The step
    ``s = 1`` never restarted there; ``s = 1.3`` restarted every 10–15 iterations and ended
    0.03 dB lower.
``method="lbfgsb"``
    scipy's L-BFGS-B (float64, one transmittance pass per evaluation) on the
    variables ``x = alpha / d`` with ``d = √(1 / column sums)``, after ``warm_start`` SART
    iterations. Slower per iteration; kept for small problems and as a reference.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from typing import Any

import numpy as np

from optimize.problem import Problem
from optimize.projectors import TransmittancePass
from optimize.solvers.base import Callback, Solver, SolveResult, StopRules
from optimize.solvers.docs import shared_doc
from optimize.solvers.fista import FISTA, _extrapolate, _gradient_step, warm_up_updates
from optimize.solvers.paused import PausedIterations
from optimize.solvers.sart import SART
from optimize.validation import require_int_at_least

#: Log-domain iterations (FISTA, or SART for L-BFGS-B) before the transmittance stage (default;
#: see the module docstring for the measurements behind it).
DEFAULT_WARM_START = 3

#: The methods of :func:`transmittance_solver`.
METHODS = ("fista", "lbfgsb")

#: Relative rise of the displayed error that counts as an increase (function restart); below
#: it, float32 rounding of the error sum could restart the momentum near convergence.
INCREASE_TOLERANCE = 1e-5

#: A rise of the error within this many iterations of the previous one halves the step: the
#: momentum had no time to build up, so the steps themselves overshoot.
OSCILLATION_WINDOW = 2

#: Floor of the Gauss–Newton majorizer ``D``, relative to the pixel's column sum.
CURVATURE_FLOOR = 1e-3


class _Objective:
    """``g`` and its gradient in the scaled variables, on float64 vectors (scipy's side)."""

    def __init__(self, problem: Problem, scale: np.ndarray) -> None:
        self.problem = problem
        self.scale = scale  # (N, H, W, C) float64, 0 where no ray reaches
        self.shape = problem.layer_array_shape
        self.evaluations = 0

    def alpha(self, x: np.ndarray) -> np.ndarray:
        a = (x.reshape(self.shape) * self.scale).astype(self.problem.projector.dtype)
        return self.problem.clamp(a)

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        tp = self.problem.transmittance_backprojection(self.alpha(x))  # one (fused) pass
        value = 0.5 * tp.squared_error
        grad = tp.backprojection.astype(np.float64)
        np.negative(grad, out=grad)  # ∇g = −Pᵀ[(e − L) ⊙ e], since ∂e/∂q = −e
        grad *= self.scale
        self.evaluations += 1
        if not math.isfinite(value) or not np.isfinite(grad).all():
            raise FloatingPointError("non-finite objective or gradient in the transmittance solver")
        return value, grad.ravel()


class _WarmStarted(Solver):
    """A transmittance solver that first runs ``warm_start`` iterations of a log-domain solver
    (``_warm``, on the same problem and starting point), then its own updates (:meth:`_begin`
    when the warm start is done, :meth:`_evaluate_main` / :meth:`_update_main` after)."""

    name = "transmittance"
    operations = ("fused",)
    relaxation_interval = (0.0, 2.0, False)

    def __init__(self, problem: Problem, *, relaxation: float | None = None,
                 initial: np.ndarray | None = None, warm_start: int = DEFAULT_WARM_START) -> None:
        super().__init__(problem, relaxation=relaxation, initial=initial)
        self.warm_start = require_int_at_least("warm_start", warm_start, 0)
        self.reached = problem.inverse_column_sums > 0  # (N, H, W, 1)
        self.warming = True

    @abstractmethod
    def _make_warm(self) -> Solver:
        """The log-domain solver of the warm start."""

    def _setup(self) -> None:
        self._warm = self._make_warm()
        self._warm.setup()

    @property
    def warm_iterations(self) -> int:
        """Log-domain iterations run first (so far)."""
        return self.iteration if self.warming else self.warm_start

    def evaluate(self) -> float:
        return self._warm.evaluate() if self.warming else self._evaluate_main()

    def update(self) -> bool:
        if self.warming:
            if self.iteration < self.warm_start:
                return self._warm.step()
            self.warming = False
            self._begin(self.problem.clamp(  # (clamp: fixed layers, whose steps are 0, kept)
                np.where(self.reached, self._warm.iterate, 0).astype(self._warm.iterate.dtype)))
        return self._update_main()

    def final_absorbance(self) -> np.ndarray:
        if self.warming:  # layer pixels no ray reaches are fixed at 0
            return self.problem.clamp(
                np.where(self.reached, self._warm.iterate, 0).astype(self._warm.iterate.dtype))
        return self.iterate.copy()

    def _warm_state(self) -> dict:
        return {"warming": True, **{f"warm_{k}": v for k, v in self._warm._state().items()}}

    def _restore(self, state: dict) -> None:
        if state["warming"]:
            self._warm._restore({k[5:]: v for k, v in state.items() if k.startswith("warm_")})
            self._warm.iteration = self.iteration
            return
        self.warming = False
        self._restore_main(state)

    @abstractmethod
    def _begin(self, alpha: np.ndarray) -> None:
        """Start the transmittance stage at ``alpha`` (the warm start's layers)."""

    @abstractmethod
    def _evaluate_main(self) -> float:
        """:meth:`evaluate` in the transmittance stage."""

    @abstractmethod
    def _update_main(self) -> bool:
        """:meth:`update` in the transmittance stage."""

    @abstractmethod
    def _restore_main(self, state: dict) -> None:
        """:meth:`_restore` of a state saved in the transmittance stage."""


def _curvature(tp: TransmittancePass) -> np.ndarray:
    """The curvature of a pass run with ``curvature=True``."""
    if tp.curvature is None:
        raise RuntimeError("the transmittance pass computed no curvature")
    return tp.curvature


class GaussNewtonTransmittance(_WarmStarted):
    """``method="fista"`` (see the module docstring): log-domain FISTA warm start, then
    Gauss–Newton-preconditioned FISTA on the displayed error, one fused transmittance pass
    per iteration."""

    def _make_warm(self) -> Solver:
        return FISTA(self.problem, initial=self.initial)

    def _setup(self) -> None:
        super()._setup()
        dtype = np.dtype(self.problem.projector.dtype)
        warm_up_updates(dtype)
        self._dtype = dtype
        self._amax = dtype.type(self.problem.max_absorbance)
        column_sums = np.divide(1.0, self.problem.inverse_column_sums,
                                out=np.zeros(self.problem.inverse_column_sums.shape),
                                where=self.reached)
        self._floor = (CURVATURE_FLOOR * column_sums).astype(dtype)
        self.s = float(self._required_relaxation)
        self.restarts: list[int] = []
        self.reductions: list[int] = []

    @property
    def iterate(self) -> np.ndarray:
        return self._warm.iterate if self.warming else self.y

    def _steps_from(self, curvature: np.ndarray, size: float) -> np.ndarray:
        d = np.maximum(curvature, self._floor)
        out = np.zeros(curvature.shape, dtype=self._dtype)
        np.divide(self._dtype.type(size), d, out=out, where=np.broadcast_to(self.reached, d.shape))
        return out.reshape(-1, d.shape[3])

    def _flat(self, a: np.ndarray) -> np.ndarray:
        return a.reshape(-1, a.shape[3])

    def _begin(self, alpha: np.ndarray) -> None:
        self.x = alpha
        self.y = alpha.copy()
        self._x_new = np.empty_like(alpha)
        self._diff = np.empty_like(alpha)
        tp = self.problem.transmittance_backprojection(self.y, curvature=True)
        self._tp: TransmittancePass | None = tp
        self.step_sizes = self._steps_from(_curvature(tp), self.s)
        self.t = 1.0
        self.refresh = False
        self.last_rise = -OSCILLATION_WINDOW - 1  # iteration of the last rise of the error
        self.previous_error = tp.squared_error
        self._rise_test = False  # the first update follows the warm start's error

    def _main_pass(self) -> TransmittancePass:
        tp = self.problem.transmittance_backprojection(self.y, curvature=self.refresh)
        self._tp = tp
        if self.refresh:  # the majorizer at the current iterate, for the reduced step
            self.step_sizes = self._steps_from(_curvature(tp), self.s)
            self.refresh = False
        return tp

    def _evaluate_main(self) -> float:
        return self._main_pass().squared_error

    def _update_main(self) -> bool:
        tp = self._tp if self._tp is not None else self._main_pass()
        self._tp = None
        k = self.iteration
        if self._rise_test and tp.squared_error > self.previous_error * (1.0 + INCREASE_TOLERANCE):
            # function restart: the error went up, the next step is a plain one
            self.t = 1.0
            self.restarts.append(k)
            if k - self.last_rise <= OSCILLATION_WINDOW:  # rising again: the step is too long
                self.s *= 0.5
                self.step_sizes *= self._dtype.type(0.5)
                self.reductions.append(k)
                self.refresh = True
            self.last_rise = k
        if self._rise_test:
            self.previous_error = tp.squared_error
        self._rise_test = True
        flat = self._flat
        test = _gradient_step(flat(self.y), self.step_sizes, flat(tp.backprojection),
                              flat(self.x), self._amax, flat(self._x_new), flat(self._diff))
        if test > 0.0:  # gradient restart: the step opposes the momentum
            self.t = 1.0
            if not self.restarts or self.restarts[-1] != k:
                self.restarts.append(k)
        t_next = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * self.t * self.t))
        beta = (self.t - 1.0) / t_next
        self.t = t_next
        _extrapolate(flat(self._x_new), flat(self._diff), self._dtype.type(beta), self._amax,
                     flat(self.y))
        self.x, self._x_new = self._x_new, self.x
        return True

    def describe(self) -> dict:
        return {"name": "transmittance", "method": "fista", "warm_start": self.warm_start,
                "step": float(self._required_relaxation)}

    def info(self) -> dict:
        return {"warm_start": self.warm_iterations, "restarts": list(self.restarts),
                "step_reductions": list(self.reductions), "step": self.s}

    def _state(self) -> dict:
        common = {"s": self.s, "restarts": list(self.restarts),
                  "reductions": list(self.reductions)}
        if self.warming:
            return {**self._warm_state(), **common}
        return {"warming": False, **common, "x": self.x.copy(), "y": self.y.copy(),
                "step_sizes": self.step_sizes.copy(), "t": self.t, "refresh": self.refresh,
                "last_rise": self.last_rise, "previous_error": self.previous_error,
                "rise_test": self._rise_test}

    def _restore(self, state: dict) -> None:
        self.s = float(state["s"])
        self.restarts = [int(r) for r in state["restarts"]]
        self.reductions = [int(r) for r in state["reductions"]]
        super()._restore(state)

    def _restore_main(self, state: dict) -> None:
        self._begin(np.array(state["x"], dtype=self._dtype))
        np.copyto(self.y, state["y"])
        self.step_sizes = np.array(state["step_sizes"], dtype=self._dtype)
        self._tp = None
        self.t = float(state["t"])
        self.refresh = bool(state["refresh"])
        self.last_rise = int(state["last_rise"])
        self.previous_error = float(state["previous_error"])
        self._rise_test = bool(state["rise_test"])


class LbfgsbTransmittance(_WarmStarted):
    """``method="lbfgsb"`` (see the module docstring): SART warm start, then scipy's L-BFGS-B on
    scaled variables, paused at every one of its iterations
    (:class:`~optimize.solvers.paused.PausedIterations`).

    L-BFGS-B keeps its curvature pairs inside scipy: :meth:`state` records the iterate, and a
    solver restored from it starts a fresh L-BFGS-B there (the same layers as where it stopped;
    the following iterations differ from an uninterrupted run's).
    """

    def __init__(self, problem: Problem, *, relaxation: float | None = None,
                 initial: np.ndarray | None = None, warm_start: int = DEFAULT_WARM_START,
                 memory: int = 10) -> None:
        super().__init__(problem, relaxation=relaxation, initial=initial, warm_start=warm_start)
        self.memory = require_int_at_least("memory", memory, 1)

    def _make_warm(self) -> Solver:
        return SART(self.problem, relaxation=self.relaxation, initial=self.initial)

    def _setup(self) -> None:
        super()._setup()
        inv = self.problem.inverse_column_sums.astype(np.float64)
        self._scale = np.broadcast_to(np.sqrt(inv), self.problem.layer_array_shape).copy()
        self._objective = _Objective(self.problem, self._scale)
        self._iterations: PausedIterations | None = None
        self.message: str | None = None

    @property
    def iterate(self) -> np.ndarray:
        return self._warm.iterate if self.warming else self.alpha

    def _begin(self, alpha: np.ndarray) -> None:
        self.alpha = alpha
        self._fun: float | None = None
        scale = self._scale
        reached = scale > 0
        x0 = np.zeros(scale.shape)
        np.divide(alpha, scale, out=x0, where=reached)
        upper = np.zeros(scale.shape)
        np.divide(self.problem.max_absorbance, scale, out=upper, where=reached)
        bounds = np.stack([np.zeros(x0.size), upper.ravel()], axis=1)
        objective, memory = self._objective, self.memory

        def run(callback) -> object:
            from scipy.optimize import minimize  # here: the other solvers need no scipy

            return minimize(objective, x0.ravel(), jac=True, method="L-BFGS-B", bounds=bounds,
                            callback=callback,
                            options={"maxiter": 10**9, "maxcor": memory, "ftol": 1e-15,
                                     "gtol": 0.0, "maxls": 30, "maxfun": 10**9})

        if self._iterations is not None:
            self._iterations.close()
        self._iterations = PausedIterations(run)

    def _evaluate_main(self) -> float:
        if self._fun is None:  # the iterate L-BFGS-B starts from (a restored state)
            return self.problem.transmittance_backprojection(self.alpha).squared_error
        return 2.0 * self._fun

    def _update_main(self) -> bool:
        iterations = self._iterations
        if iterations is None:
            raise RuntimeError("L-BFGS-B update before its start (_begin)")
        # scipy's OptimizeResult (untyped): the intermediate result, then the final one
        step: Any = iterations.next()
        if step is None:  # L-BFGS-B ended by itself (converged or line search failed)
            result: Any = iterations.result
            self.message = str(result.message)
            return False
        self.alpha = self._objective.alpha(step.x)
        self._fun = float(step.fun)
        return True

    def ended_by(self, rule: str) -> str:
        if rule == "converged" or self._iterations is None or not self._iterations.finished:
            return rule
        return "converged"

    def describe(self) -> dict:
        return {"name": "transmittance", "method": "lbfgsb", "warm_start": self.warm_start,
                "relaxation": float(self._required_relaxation), "memory": self.memory}

    def info(self) -> dict:
        extra = {"message": self.message} if self.message is not None else {}
        return {**extra, "evaluations": self._objective.evaluations,
                "warm_start": self.warm_iterations}

    def _state(self) -> dict:
        if self.warming:
            return self._warm_state()
        return {"warming": False, "alpha": self.alpha.copy()}

    def _restore_main(self, state: dict) -> None:
        self._begin(np.array(state["alpha"], dtype=self.problem.projector.dtype))

    def close(self) -> None:
        """Stop L-BFGS-B's worker thread (a later step starts none: the solve is over)."""
        if self._ready and self._iterations is not None:
            self._iterations.close()


def transmittance_solver_object(problem: Problem, *, relaxation: float | None = None,
                                initial: np.ndarray | None = None,
                                warm_start: int = DEFAULT_WARM_START, method: str = "fista",
                                memory: int = 10) -> Solver:
    """The :class:`~optimize.solvers.base.Solver` of :func:`transmittance_solver`'s ``method``
    (the registry's ``transmittance``)."""
    if method not in METHODS:
        raise ValueError(f"transmittance method must be one of {', '.join(METHODS)}, "
                         f"got {method!r}")
    if method == "fista":
        return GaussNewtonTransmittance(problem, relaxation=relaxation, initial=initial,
                                        warm_start=warm_start)
    return LbfgsbTransmittance(problem, relaxation=relaxation, initial=initial,
                               warm_start=warm_start, memory=memory)


@shared_doc
def transmittance_solver(problem: Problem, *, rules: StopRules | None = None,
                         relaxation: float = 1.0, initial: np.ndarray | None = None,
                         callback: Callback | None = None, warm_start: int = DEFAULT_WARM_START,
                         method: str = "fista", memory: int = 10) -> SolveResult:
    """Minimise the displayed error ``½ ‖exp(−P alpha) − L‖²`` under the bounds.

    Parameters
    ----------
    {{problem}}
    rules
        Stopping rules (default: 50 iterations, counting the warm start). The relative change
        is that of the returned iterate, also during the warm start.
    relaxation
        In (0, 2). ``method="fista"``: the step ``s`` relative to the Gauss–Newton majorizer
        (default 1; above ~1.3 it can oscillate and is then halved). ``method="lbfgsb"``:
        λ of the SART warm start.
    initial
        Starting absorbance ``(N, H, W, C)`` (before the warm start); default all zero.
    {{callback}}
    warm_start
        Log-domain iterations first (≥ 0): FISTA (``"fista"``) or SART (``"lbfgsb"``).
    method
        ``"fista"`` (default) or ``"lbfgsb"``, see the module docstring.
    memory
        L-BFGS memory (corrections kept, ≥ 1; ``"lbfgsb"`` only).

    Returns
    -------
    SolveResult
        ``info["warm_start"]``: log-domain iterations run first. ``"fista"``:
        ``info["restarts"]`` (iterations at which the momentum restarted),
        ``info["step_reductions"]`` (iterations at which ``s`` was halved), ``info["step"]``
        (the final ``s``). ``"lbfgsb"``: ``info["evaluations"]`` (objective evaluations, each
        one transmittance pass) and ``info["message"]`` (scipy's, when L-BFGS-B
        stopped by itself).
    """
    solver = transmittance_solver_object(problem, relaxation=relaxation, initial=initial,
                                         warm_start=warm_start, method=method, memory=memory)
    try:
        return solver.run(rules, callback)
    finally:
        if isinstance(solver, LbfgsbTransmittance):
            solver.close()
