"""The optimisation problem shared by all solvers: targets, bounds, and what is left out."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from optimize.metrics import psnr_from_mse
from optimize.projectors import PassResult, Projector, TransmittancePass, log_target
from optimize.solvers.base import Recorder, SolveResult
from optimize.validation import require_finite_array


@dataclass
class Problem:
    """A light field to show on a display, set up for the log-domain solvers.

    Attributes
    ----------
    projector
        The propagation matrix.
    linear
        The input light field itself ``(U, V, S, T, C)``; errors are measured against it.
    max_absorbance
        Upper bound of every layer pixel's absorbance, ``−log t_min``.
    inverse_column_sums
        ``1 / c`` per layer pixel ``(N, H, W, 1)``, 0 where no ray reaches the pixel.
    unreached_pixels
        Layer pixels no ray reaches (left transparent, not optimised).
    missed_rays
        Rays that cross no layer (they show the bare backlight whatever the masks).
    """

    projector: Projector
    linear: np.ndarray
    max_absorbance: float
    inverse_column_sums: np.ndarray
    unreached_pixels: int
    missed_rays: int
    _target: np.ndarray | None = field(default=None, repr=False)
    #: Layers kept as they are (0-based; :func:`prepare_problem`'s ``fixed``): their inverse
    #: column sums are 0, so no step of a solver moves them, and :meth:`clamp` puts back
    #: :attr:`fixed_alpha` on them: the one place every solver's update passes through.
    fixed_layers: tuple[int, ...] = ()
    fixed_alpha: np.ndarray | None = field(default=None, repr=False)

    @property
    def target(self) -> np.ndarray:
        """Log-domain target per ray, ``−log L`` clamped to what the ray can show: at most
        ``r · (−log t_min)`` for a ray that crosses ``r`` layers (``t_min^r`` is the darkest it
        can be), finite where ``L = 0``.

        Built on first use and kept (the size of the light field). The solvers do not need it:
        they pass ``target=None`` to :meth:`Projector.residual_backprojection`, which derives
        it ray by ray; :meth:`residual_backprojection` does that.
        """
        if self._target is None:
            self._target = log_target(self.linear, self.projector.row_sums(), self.max_absorbance)
        return self._target

    @property
    def stored_target(self) -> np.ndarray | None:
        """The target array if it has been built (see :attr:`target`), else ``None``."""
        return self._target

    def residual_backprojection(self, alpha: np.ndarray) -> PassResult:
        """One pass of :meth:`Projector.residual_backprojection` for this problem's target
        (derived ray by ray unless :attr:`target` has been built)."""
        return self.projector.residual_backprojection(alpha, self._target, self.linear)

    def transmittance_backprojection(self, alpha: np.ndarray, *, weighted: bool = False,
                                     curvature: bool = False) -> TransmittancePass:
        """One pass of :meth:`Projector.transmittance_backprojection` against this problem's
        light field: ``Pᵀ [w ⊙ (e − L) ⊙ e]`` (minus the gradient of the displayed error
        ``½ Σ w (exp(−P alpha) − L)²``), its squared error, and, if ``curvature``, the
        Gauss–Newton diagonal majorizer ``Pᵀ [w ⊙ e² ⊙ r]``."""
        return self.projector.transmittance_backprojection(alpha, self.linear, weighted=weighted,
                                                           curvature=curvature)

    @property
    def channels(self) -> int:
        """Colour channels solved together."""
        return self.linear.shape[4]

    @property
    def layer_array_shape(self) -> tuple[int, int, int, int]:
        """``(N, H, W, C)``."""
        return (*self.projector.layer_shape, self.channels)

    @property
    def values(self) -> int:
        """Number of light field values (rays × channels)."""
        return int(self.linear.size)

    def error(self, squared_error: float) -> tuple[float, float]:
        """RMSE and PSNR (dB) from a sum of squared linear-domain errors."""
        m = squared_error / self.values
        return math.sqrt(m), psnr_from_mse(m)

    def clamp(self, alpha: np.ndarray) -> np.ndarray:
        """Project ``alpha`` onto the bounds ``[0, −log t_min]`` in place, the fixed layers
        (:attr:`fixed_layers`) back to their values; returns it."""
        np.clip(alpha, 0.0, self.max_absorbance, out=alpha)
        if self.fixed_alpha is not None:
            for n in self.fixed_layers:
                alpha[n] = self.fixed_alpha[n]
        return alpha

    def hold_fixed(self, inverse_column_sums: np.ndarray) -> np.ndarray:
        """``inverse_column_sums`` (``(N, H, W, ...)``, e.g. a view subset's) with the fixed
        layers' set to 0, in place: a preconditioned step never moves them."""
        for n in self.fixed_layers:
            inverse_column_sums[n] = 0
        return inverse_column_sums

    def result(self, alpha: np.ndarray, recorder: Recorder, solver: dict, **info) -> SolveResult:
        """The :class:`SolveResult` of a solve that ended at ``alpha``: transmittance, history and
        stop rule from ``recorder``, ``solver`` (name and parameters), and ``info`` with what was
        left out (``unreached_pixels``, ``missed_rays``) plus the solver's own ``info``."""
        return SolveResult(
            transmittance=self.transmittance(alpha), absorbance=alpha, history=list(recorder.history),
            stopped_by=recorder.stopped_by, solver=solver,
            info={"unreached_pixels": self.unreached_pixels, "missed_rays": self.missed_rays, **info},
        )

    def transmittance(self, alpha: np.ndarray) -> np.ndarray:
        """Layer transmittance ``exp(−alpha)`` in ``[t_min, 1]`` as float32."""
        t = np.exp(-alpha.astype(np.float64))
        return np.clip(t, math.exp(-self.max_absorbance), 1.0).astype(np.float32)


def prepare_problem(projector: Projector, light_field: np.ndarray,
                    fixed: tuple[tuple[int, ...], np.ndarray] | None = None) -> Problem:
    """Set up :class:`Problem` for ``light_field`` ``(U, V, S, T, C)`` on ``projector``'s display.

    ``fixed`` is ``(layers, alpha)``: those layers (0-based) are kept at the absorbance
    ``alpha[n]`` (``alpha`` of the layers' shape, ``(N, H, W, C)``; the others' entries are not
    read) and only the others are solved (:attr:`Problem.fixed_layers`).

    Raises ``ValueError`` if the light field does not match the projector's rays or holds
    NaN/Inf, or ``fixed`` does not fit (every layer fixed, values outside the bounds).
    """
    lf = np.asarray(light_field)
    if lf.ndim != 5 or lf.shape[:4] != projector.ray_shape:
        raise ValueError(
            f"light field of shape {lf.shape} does not match the projector's rays "
            f"{(*projector.ray_shape, 'C')}"
        )
    require_finite_array("light field", lf)
    dtype = projector.dtype
    linear = np.ascontiguousarray(lf, dtype=dtype)
    amax = projector.display.max_absorbance
    cs = projector.column_sums()
    reached = cs > 0
    inv = np.zeros(cs.shape, dtype=dtype)
    np.divide(1.0, cs, out=inv, where=reached)
    layers: tuple[int, ...] = ()
    held = None
    if fixed is not None:
        layers, held = _fixed(fixed, (*projector.layer_shape, lf.shape[4]), amax, dtype)
    problem = Problem(
        projector=projector,
        linear=linear,
        max_absorbance=amax,
        inverse_column_sums=inv[..., None],
        unreached_pixels=int(np.count_nonzero(~reached)),
        missed_rays=projector.missed_rays(),
        fixed_layers=layers,
        fixed_alpha=held,
    )
    problem.hold_fixed(problem.inverse_column_sums)  # SART's steps never move a fixed layer
    return problem


def _fixed(fixed: tuple[tuple[int, ...], np.ndarray], shape: tuple[int, ...], amax: float,
           dtype: np.dtype) -> tuple[tuple[int, ...], np.ndarray]:
    """Checked fixed layers and their absorbance (see :func:`prepare_problem`)."""
    layers = tuple(sorted({int(n) for n in fixed[0]}))
    alpha = np.ascontiguousarray(fixed[1], dtype=dtype)
    if alpha.shape != shape:
        raise ValueError(f"fixed layers' absorbance must have shape {shape}, got {alpha.shape}")
    if not layers:
        return layers, alpha
    if layers[0] < 0 or layers[-1] >= shape[0]:
        raise ValueError(f"fixed layers {[n + 1 for n in layers]} outside 1–{shape[0]}")
    if len(layers) == shape[0]:
        raise ValueError("every layer is fixed: nothing is left to solve")
    held = alpha[list(layers)]
    require_finite_array("fixed layers' absorbance", held)
    if held.min() < 0 or held.max() > amax * (1 + 1e-6):
        raise ValueError(f"fixed layers' absorbance must lie in [0, {amax:g}] (the display's "
                         f"minimum transmission), found [{held.min():g}, {held.max():g}]")
    return layers, alpha
