"""The matrix-free projector over the per-axis tables (air or paraxial ray model).

:class:`MatrixFreeProjector` applies the separable ``P`` of :func:`optimize.rays.ray_layout`'s
row and column tables with the compiled kernels of :mod:`optimize.projectors.kernels.separable`
and stores no matrix.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np

from optimize.display import Display
from optimize.lightfield import ObliqueGeometry
from optimize.projectors.base import FusedProjector, Scratch
from optimize.projectors.explicit import build_sparse_matrix
from optimize.projectors.kernels import separable as kernels
from optimize.projectors.kernels.fused import absent, exp_constants
from optimize.rays import AxisTables, RayLayout, ray_layout, require_separable

if TYPE_CHECKING:  # scipy is imported where it is used (a solve needs none)
    import scipy.sparse as sp


def table_tuple(tables: AxisTables, dtype: np.dtype) -> tuple:
    """``(i0, i1, w0, w1)`` of ``tables``, weights in ``dtype``: what the kernels take."""
    cast = dtype.type
    return tables.i0, tables.i1, tables.w0.astype(cast), tables.w1.astype(cast)


class TableKernels:
    """The separable kernels (:mod:`optimize.projectors.kernels.separable`) over row and column
    tables — per axis (``per_view`` false: ``(U, N, S)`` and ``(V, N, T)``) or per view
    (``(U·V, N, pixels)``) — with their scratch in ``scratch``: the :class:`Kernels
    <optimize.projectors.base.Kernels>` of :class:`MatrixFreeProjector` and of the oblique
    :class:`optimize.projectors.exact.ExactProjector`."""

    name = "separable"
    dispatchers: ClassVar[dict[str, tuple]] = {
        "forward": (kernels.forward_kernel,),
        "adjoint": (kernels.adjoint_kernel,),
        "fused": (kernels.fused_pass_kernel,),
        "emit": (kernels.emit_kernel,),
    }
    #: Operations a run needs after the key's (a solve's fused pass, then the views as
    #: printed): compiled in a child process while the key's compiles on a cold cache
    #: (:mod:`optimize.projectors.precompile`).
    companions: ClassVar[dict[str, tuple[str, ...]]] = {"fused": ("emit",)}

    def __init__(self, rows: tuple, cols: tuple, per_view: bool, chunks: int,
                 scratch: Scratch) -> None:
        self.rows, self.cols, self.per_view, self.stat_rows = rows, cols, per_view, chunks
        self.chunk = kernels.chunk_rows(rows, chunks)
        self._scratch = scratch

    def _views(self, layer_shape: tuple[int, ...], t_count: int, chans: int) -> np.ndarray:
        """Scratch for one column step's resampled layers, ``(N, H, T, C)``."""
        n_layers, height = layer_shape[0], layer_shape[1]
        return self._scratch.get("z", (n_layers, height, t_count, chans))

    def _spread(self, n_layers: int, t_count: int, chans: int, name: str = "zt") -> np.ndarray:
        """Scratch for the chunks' spread rows, ``(chunks, N, rows, T, C)``."""
        base, stop = self.chunk
        rows = max(1, int((stop - base).max()))
        return self._scratch.get(name, (self.stat_rows, n_layers, rows, t_count, chans))

    def forward(self, alpha: np.ndarray, out: np.ndarray) -> None:
        z = self._views(alpha.shape, out.shape[3], alpha.shape[3])
        kernels.forward_kernel(alpha, self.rows, self.cols, self.chunk, self.per_view, z, out)

    def emit(self, alpha: np.ndarray, out: np.ndarray) -> None:
        """``out += exp(−P alpha)`` (:func:`~optimize.projectors.kernels.separable.emit_kernel`)."""
        z = self._views(alpha.shape, out.shape[3], alpha.shape[3])
        rows = (self.stat_rows, out.shape[3] * out.shape[4])
        reduction, taylor = exp_constants(out.dtype)
        kernels.emit_kernel(alpha, self.rows, self.cols, self.chunk, self.per_view, reduction,
                            taylor, z, self._scratch.get("emit_q", rows),
                            self._scratch.get("emit_e", rows), self._scratch.bits(rows), out)

    def adjoint(self, rays: np.ndarray, out: np.ndarray) -> None:
        zt = self._spread(out.shape[0], rays.shape[3], rays.shape[4])
        kernels.adjoint_kernel(rays, self.rows, self.cols, self.chunk, self.per_view, zt, out)

    def fused_pass(self, kind: int, weighted: bool, alpha: np.ndarray, target: np.ndarray,
                   linear: np.ndarray, consts: tuple, out: np.ndarray, curv: np.ndarray,
                   stats: np.ndarray) -> None:
        t_count, chans = linear.shape[3], linear.shape[4]
        zt = self._spread(out.shape[0], t_count, chans)
        zt_curv = (self._spread(out.shape[0], t_count, chans, "zt_curv") if curv.shape[0] > 0
                   else absent(out.dtype, 5))
        kernels.fused_pass_kernel(alpha, target, linear, self.rows, self.cols, self.chunk,
                                  self.per_view, consts, kind, weighted,
                                  self._views(alpha.shape, t_count, chans), zt, zt_curv,
                                  self._scratch.bits((self.stat_rows, t_count * chans)), out, curv,
                                  stats)


class MatrixFreeProjector(FusedProjector):
    """Matrix-free ``P`` (the default): compiled kernels over the per-axis tables.

    Parameters
    ----------
    layout
        Rays and display, from :func:`optimize.rays.ray_layout`.
    dtype
        ``float32`` (default) or ``float64``.
    chunks
        Image-row chunks of the back projection (default: one per thread, at most 8).

    Besides the tables it keeps per-channel-count scratch: one view column of resampled
    layers (``(N, H, T, C)``) and the chunks' spread rows (about ``(N, H, T, C)`` in all).
    """

    def sparse_matrix(self) -> sp.csr_matrix:
        """The same rays' CSR matrix (:func:`optimize.projectors.explicit.build_sparse_matrix`)."""
        return build_sparse_matrix(self.layout, self.dtype)

    def __init__(self, layout: RayLayout, dtype: type | np.dtype = np.float32, chunks: int | None = None):
        require_separable(layout, "the per-axis matrix-free projector")
        super().__init__(layout, dtype)
        self.chunks = min(chunks or kernels.default_chunks(), layout.rows.i0.shape[2])
        self._kernels = TableKernels(table_tuple(layout.rows, self.dtype),
                                     table_tuple(layout.cols, self.dtype), False, self.chunks,
                                     self._scratch)

    def _tiny(self) -> MatrixFreeProjector:
        return self.tiny(self.dtype)

    @classmethod
    def tiny(cls, dtype: type | np.dtype = np.float32) -> MatrixFreeProjector:
        """A projector of a tiny problem with the kernels' argument types for ``dtype`` (what
        :meth:`prepare` and :mod:`optimize.projectors.precompile` compile on)."""
        display = Display(layers=2, rows=4, cols=4, height_mm=4.0, width_mm=4.0, thickness_mm=1.0)
        return cls(ray_layout(ObliqueGeometry(2.0, 2.0), display, (2, 2), (4, 4)), dtype)
