"""``P K``: the propagation matrix composed with the ink blur, so solvers find what to *print*.

Ink spreads on the film: printing absorbance ``a`` yields ``K a`` (``fab.psf.InkBlur``, zero
boundary: clear film beyond the mask). A display built from printed masks therefore shows
``exp(−P K a)``. Wrapping the projector makes every solver — which only sees the
:class:`optimize.projectors.Projector` interface — optimise the absorbance to print, within the
printable bounds, for that physical model.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from fab.psf import InkBlur
from optimize.projectors import PassResult, Projector, TransmittancePass, log_target


class PrintedProjector(Projector):
    """``P K`` for an inner projector ``P`` and an ink blur ``K`` on every layer.

    Row sums are those of ``P K`` (smaller than ``P``'s only where the blur reaches past a
    layer's edge) and column sums ``Kᵀ (Pᵀ 1)``; the fused pass runs the inner projector's
    kernel on ``K alpha`` and applies ``Kᵀ`` to its back projection. The inner pass weights
    residuals by ``P``'s row sums, which are ≥ those of ``P K``: SART's step bound still holds.
    The transmittance pass likewise runs the inner pass on ``K alpha``; its weights and its
    Gauss–Newton majorizer use ``P``'s row sums, so the majorizer stays an upper bound.
    The target is clamped with ``P K``'s row sums, as :attr:`optimize.problem.Problem.target`
    is, and kept per light field (the size of the light field).
    """

    def __init__(self, inner: Projector, blur: InkBlur) -> None:
        super().__init__(inner.layout, inner.dtype)
        self.inner = inner
        self.model = inner.model
        self.blur = blur
        self._derived: tuple[np.ndarray, np.ndarray] | None = None  # (light field, its target)

    def _target_for(self, linear: np.ndarray) -> np.ndarray:
        """The target of ``linear`` clamped with ``P K``'s row sums (what :class:`Problem` uses),
        built once per light field: the inner kernel's on-the-fly target would clamp with
        ``P``'s row sums, which are larger where the blur reaches past a layer's edge."""
        if self._derived is None or self._derived[0] is not linear:
            self._derived = (linear, log_target(np.asarray(linear), self.row_sums(),
                                                self.display.max_absorbance))
        return self._derived[1]

    def prepare(self, operations: Iterable[str] = ("forward", "adjoint", "fused")) -> None:
        self.inner.prepare(operations)

    def restrict_views(self, view_rows: np.ndarray | None,
                       view_cols: np.ndarray | None) -> PrintedProjector:
        return PrintedProjector(self.inner.restrict_views(view_rows, view_cols), self.blur)

    def forward(self, alpha: np.ndarray) -> np.ndarray:
        a = self._check_layers(alpha)
        return self.inner.forward(self.blur.apply(a))

    def emitted(self, alpha: np.ndarray) -> np.ndarray:
        return self.inner.emitted(self.blur.apply(self._check_layers(alpha)))

    def missed_rays(self) -> int:
        return self.inner.missed_rays()

    def adjoint(self, rays: np.ndarray) -> np.ndarray:
        return self.blur.adjoint(self.inner.adjoint(rays)).astype(self.dtype, copy=False)

    def row_sums(self) -> np.ndarray:
        if self._row_sums is None:
            ones = np.ones((*self.layer_shape, 1), dtype=self.dtype)
            self._row_sums = self.inner.forward(self.blur.apply(ones))[..., 0]
        return self._row_sums

    def column_sums(self) -> np.ndarray:
        if self._column_sums is None:
            cs = self.inner.column_sums()[..., None].astype(self.dtype)
            self._column_sums = np.maximum(self.blur.adjoint(cs)[..., 0], 0)
        return self._column_sums

    def residual_backprojection(self, alpha: np.ndarray, target: np.ndarray | None,
                                linear: np.ndarray) -> PassResult:
        a = self._check_layers(alpha)
        if target is None:
            target = self._target_for(linear)
        pr = self.inner.residual_backprojection(self.blur.apply(a), target, linear)
        back = self.blur.adjoint(pr.backprojection).astype(self.dtype, copy=False)
        return PassResult(back, pr.squared_error, pr.weighted_residual)

    def transmittance_backprojection(self, alpha: np.ndarray, linear: np.ndarray, *,
                                     weighted: bool = False,
                                     curvature: bool = False) -> TransmittancePass:
        a = self._check_layers(alpha)
        tp = self.inner.transmittance_backprojection(self.blur.apply(a), linear,
                                                     weighted=weighted, curvature=curvature)
        back = self.blur.adjoint(tp.backprojection).astype(self.dtype, copy=False)
        curv = None
        if tp.curvature is not None:
            curv = np.maximum(self.blur.adjoint(tp.curvature), 0).astype(self.dtype, copy=False)
        return TransmittancePass(back, tp.squared_error, curv)
