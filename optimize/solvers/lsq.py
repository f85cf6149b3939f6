"""``lsq``: scipy's bounded linear least squares as an exactness reference for small problems.

Solves SART's weighted log-domain problem ``min Σ (b − P alpha)² / r`` over
``0 ≤ alpha ≤ −log t_min`` with ``scipy.optimize.lsq_linear(method='trf')`` — the
trust-region reflective algorithm the thesis used through MATLAB's ``lsqlin`` — one channel at
a time, on ``R^½ P`` as a ``LinearOperator`` (the projector's, explicit or matrix-free). It is
slow (minutes for what SART does in a second), so larger problems are refused.

``lsq_linear`` takes no callback, so the operator it is given counts its own applications:
each one sends a :meth:`~optimize.solvers.base.Solver.heartbeat` (the channel, its
trust-region steps so far, the operator applications; throttled by the base class) and
raises there once the run is cancelled, so a cancel stops a channel at once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from optimize.problem import Problem
from optimize.projectors import log_target
from optimize.solvers.base import Callback, Solver, SolveResult, StepCancelled, StopRules
from optimize.solvers.docs import shared_doc
from optimize.validation import require_int_at_least, require_positive

if TYPE_CHECKING:  # scipy is imported where it is used: other solvers need none
    import scipy.sparse as sp
    from scipy.sparse.linalg import LinearOperator

#: Largest problem ``lsq`` accepts by default: layer pixels per channel.
LSQ_MAX_UNKNOWNS = 20_000


class ProblemTooLargeError(ValueError):
    """The problem exceeds what a solver accepts."""


def _weighted_operator(problem: Problem) -> tuple[LinearOperator | sp.csr_matrix, np.ndarray]:
    """``R^½ P`` for one channel (float64) and the per-ray weights ``R^½``: a CSR matrix where
    the projector has one (:meth:`~optimize.projectors.Projector.sparse_matrix`; the
    trust-region solver applies ``P`` thousands of times, and each matrix-free pass costs a
    kernel launch: the README's 3×3 × 24² example took minutes instead of seconds), else a
    ``LinearOperator`` over the projector's passes."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import LinearOperator

    proj = problem.projector
    rs = proj.row_sums().astype(np.float64)
    w: np.ndarray = np.zeros(rs.shape)
    np.divide(1.0, np.sqrt(rs, where=rs > 0, out=np.zeros_like(rs)), out=w, where=rs > 0)
    w = w.ravel()
    matrix = proj.sparse_matrix()
    if matrix is not None:
        return sp.diags(w) @ matrix.astype(np.float64).tocsr(), w
    base = proj.as_linear_operator()

    def matvec(x: np.ndarray) -> np.ndarray:
        return w * base.matvec(np.asarray(x, dtype=proj.dtype).ravel()).astype(np.float64)

    def rmatvec(y: np.ndarray) -> np.ndarray:
        yy = (w * np.asarray(y, dtype=np.float64).ravel()).astype(proj.dtype)
        return base.rmatvec(yy).astype(np.float64)

    return LinearOperator(base.shape, matvec=matvec, rmatvec=rmatvec, dtype=np.float64), w


class CountedOperator:
    """``operator`` (a sparse matrix or a ``LinearOperator``, float64) that calls ``before``
    ahead of every application and counts them and ``lsq_linear``'s trust-region steps; what
    ``lsq_linear`` is given is :attr:`linear_operator` (scipy is imported here only when an
    ``lsq`` solve is set up: other solvers need none of it).

    A trust-region step of ``trf`` ends with ``r = A x − b`` followed by the gradient
    ``Aᵀ r``; the adjoint applied to exactly the last forward product minus :attr:`b` is
    counted as one (the first such pair is the start point, before any step). Were scipy to
    evaluate them otherwise, :attr:`trust_steps` would not grow (tests/optimize/
    test_lsq_progress.py checks it against ``lsq_linear``'s ``nit``); the applications count
    regardless.

    Attributes
    ----------
    applications
        Forward and adjoint products since :meth:`start`.
    trust_steps
        Trust-region steps completed since :meth:`start` (``-1`` before the start point).
    """

    def __init__(self, operator: LinearOperator | sp.csr_matrix, before: Callable[[], None]
                 ) -> None:
        from scipy.sparse.linalg import LinearOperator as _LinearOperator

        self.shape = operator.shape
        #: The counted operator as scipy's ``LinearOperator`` (float64).
        self.linear_operator = _LinearOperator(operator.shape, matvec=self._matvec,
                                               rmatvec=self._rmatvec, dtype=np.float64)
        self._forward = operator.dot
        self._adjoint = operator.T.dot
        self._before = before
        self.b = np.zeros(operator.shape[0])
        self._last: np.ndarray | None = None
        self.applications = 0
        self.trust_steps = -1

    def start(self, b: np.ndarray) -> None:
        """Reset the counts for a new right-hand side ``b`` (a new channel)."""
        self.b = b
        self._last = None
        self.applications = 0
        self.trust_steps = -1

    def _matvec(self, x: np.ndarray) -> np.ndarray:
        self._before()
        self.applications += 1
        y = np.asarray(self._forward(x), dtype=np.float64).ravel()
        self._last = y.copy()
        return y

    def _rmatvec(self, x: np.ndarray) -> np.ndarray:
        self._before()
        self.applications += 1
        r = np.ravel(x)
        last = self._last
        if (last is not None and r.shape == last.shape and r.size
                and r[0] == last[0] - self.b[0] and np.array_equal(r, last - self.b)):
            self.trust_steps += 1
        return np.asarray(self._adjoint(r), dtype=np.float64).ravel()


class LSQ(Solver):
    """``lsq`` as a :class:`~optimize.solvers.base.Solver`: a step solves one colour channel
    with ``lsq_linear`` (see :func:`lsq`)."""

    name = "lsq"
    relaxation_interval = None
    default_relaxation = None

    def __init__(self, problem: Problem, *, relaxation: float | None = None,
                 initial: np.ndarray | None = None, tol: float = 1e-10,
                 max_unknowns: int = LSQ_MAX_UNKNOWNS) -> None:
        if relaxation is not None:
            raise ValueError("lsq takes no relaxation (lsq_linear has no step size)")
        if initial is not None:
            raise ValueError("lsq takes no initial absorbance (lsq_linear chooses its start)")
        super().__init__(problem)
        require_int_at_least("max_unknowns", max_unknowns, 1)
        self.tol = require_positive("tol", tol)
        self.max_iter = 50
        self.rays, n_unknowns = problem.projector.shape
        if n_unknowns > max_unknowns:
            raise ProblemTooLargeError(
                f"lsq (scipy lsq_linear) is an exactness reference for small problems: this one "
                f"has {n_unknowns:,} layer pixels per channel, more than the limit of "
                f"{max_unknowns:,}; use fista or sart, or fewer/smaller layers")

    def adapt_rules(self, rules: StopRules) -> StopRules:
        """``iterations`` caps the trust-region iterations per channel and ``tolerance`` is
        ``lsq_linear``'s; the solve itself has one step per channel."""
        self.max_iter = max(rules.iterations, 1)
        if rules.tolerance is not None:
            self.tol = require_positive("tolerance", rules.tolerance)
        return replace(rules, iterations=self.problem.channels, tolerance=None)

    def _setup(self) -> None:
        problem = self.problem
        operator, self._w = _weighted_operator(problem)
        self._raw = operator
        self._operator = CountedOperator(operator, self._beat_now)
        # fixed layers (the closed loop): lsq_linear takes no equal bounds, so a channel is
        # solved over the free layers' columns only, against the target less what the fixed
        # layers absorb (the model is linear in the absorbance)
        self._free: np.ndarray | None = None
        if problem.fixed_layers:
            free = np.ones(problem.projector.layer_shape, dtype=bool)
            free[list(problem.fixed_layers)] = False
            self._free = free.ravel()
        self.alpha = np.zeros(problem.layer_array_shape, dtype=problem.projector.dtype)
        self._unreached = problem.inverse_column_sums[..., 0] == 0
        # the log-domain target, built here and not through problem.target, which would keep
        # it on the shared problem and hand it to every later solver's passes
        self._target = log_target(problem.linear, problem.projector.row_sums(),
                                  problem.max_absorbance)
        self.statuses: list[int] = []
        self.trf_iterations: list[int] = []
        self.cancelled_channel: int | None = None
        self._weighted = 0.0

    def _beat_now(self) -> None:
        """Before each operator application: a heartbeat (throttled; raises when cancelled)."""
        op = self._operator
        c, channels = len(self.statuses) + 1, self.problem.channels
        start = "" if op.trust_steps >= 0 else ", unconstrained start"
        self.heartbeat(f"channel {c}/{channels}{start}", max(op.trust_steps, 0),
                       self.max_iter, "trust-region steps",
                       {"channel": c, "channels": channels,
                        "operator applications": op.applications})

    @property
    def iterate(self) -> np.ndarray:
        return self.alpha

    def evaluate(self) -> float:
        pr = self.problem.residual_backprojection(self.alpha)
        self._weighted = pr.weighted_residual
        return pr.squared_error

    def update(self) -> bool:
        c = len(self.statuses)
        if c >= self.problem.channels:
            return False
        from scipy.optimize import lsq_linear

        b = self._w * self._target[..., c].astype(np.float64).ravel()
        fixed_x = None
        if self._free is not None:
            fixed_x, b = self._fixed_channel(c, b)
        self._operator.start(b)
        self.cancelled_channel = None
        try:
            res = lsq_linear(self._operator.linear_operator, b, bounds=(0.0, self.problem.max_absorbance),
                             method="trf", tol=self.tol, lsq_solver="lsmr",
                             max_iter=self.max_iter)
        except StepCancelled:  # the layers keep the channels solved so far; this one stays clear
            self.cancelled_channel = c
            raise
        if fixed_x is not None:
            full = fixed_x.copy()
            full[self._free] = res.x
            res.x = full
        x = res.x.reshape(self.problem.projector.layer_shape)
        x[self._unreached] = 0.0  # columns no ray reaches do not enter the objective: clear
        self.alpha[..., c] = x
        self.problem.clamp(self.alpha)
        self.statuses.append(int(res.status))
        self.trf_iterations.append(int(res.nit))
        return True

    def _fixed_channel(self, c: int, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Channel ``c`` over the free columns: the fixed layers' absorbance (the other
        columns zero) and the right-hand side less their product; :attr:`_operator` becomes
        the counted operator of the free columns."""
        from scipy.sparse.linalg import LinearOperator

        assert self._free is not None and self.problem.fixed_alpha is not None
        free = self._free
        fixed_x = np.where(free, 0.0, self.problem.fixed_alpha[..., c].astype(np.float64).ravel())
        raw = self._raw
        fixed_product = np.asarray(raw.dot(fixed_x), dtype=np.float64).ravel()

        def matvec(x: np.ndarray) -> np.ndarray:
            full = np.zeros(free.size)
            full[free] = np.ravel(x)
            return np.asarray(raw.dot(full), dtype=np.float64).ravel()

        def rmatvec(r: np.ndarray) -> np.ndarray:
            return np.asarray(raw.T.dot(np.ravel(r)), dtype=np.float64).ravel()[free]

        reduced = LinearOperator((raw.shape[0], int(free.sum())), matvec=matvec,
                                 rmatvec=rmatvec, dtype=np.float64)
        self._operator = CountedOperator(reduced, self._beat_now)
        return fixed_x, b - fixed_product

    def ended_by(self, rule: str) -> str:
        done = len(self.statuses) == self.problem.channels
        if done and rule in ("iterations", "converged") and all(s > 0 for s in self.statuses):
            return "converged"
        return rule

    def describe(self) -> dict:
        return {"name": "lsq", "method": "trf", "tol": self.tol}

    def channel_states(self) -> list[str]:
        """Per colour channel: ``solved``, ``cancelled`` (its solve was stopped part-way: left
        clear) or ``not solved`` (not started: left clear)."""
        states = ["solved"] * len(self.statuses)
        while len(states) < self.problem.channels:
            states.append("cancelled" if len(states) == self.cancelled_channel else "not solved")
        return states

    def info(self) -> dict:
        return {"objective": self._weighted, "status": list(self.statuses),
                "trf_iterations": list(self.trf_iterations), "rays": self.rays,
                "channels": self.channel_states()}

    def _state(self) -> dict:
        return {"alpha": self.alpha.copy(), "statuses": list(self.statuses),
                "trf_iterations": list(self.trf_iterations)}

    def _restore(self, state: dict) -> None:
        np.copyto(self.alpha, state["alpha"])
        self.statuses = [int(v) for v in state["statuses"]]
        self.trf_iterations = [int(v) for v in state["trf_iterations"]]


@shared_doc
def lsq(problem: Problem, *, rules: StopRules | None = None, relaxation: float | None = None,
        initial: np.ndarray | None = None, callback: Callback | None = None,
        tol: float = 1e-10, max_unknowns: int = LSQ_MAX_UNKNOWNS) -> SolveResult:
    """Solve ``problem``'s weighted log-domain least squares exactly with ``lsq_linear``.

    Parameters
    ----------
    {{problem}}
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
        ``info["status"]``: ``lsq_linear``'s status per channel; ``info["channels"]``:
        ``solved``, ``cancelled`` or ``not solved`` per channel (see
        :meth:`LSQ.channel_states`).

    Raises
    ------
    ProblemTooLargeError
        If the problem has more than ``max_unknowns`` unknowns per channel.
    """
    solver = LSQ(problem, relaxation=relaxation, initial=initial, tol=tol,
                 max_unknowns=max_unknowns)
    return solver.run(rules, callback)
