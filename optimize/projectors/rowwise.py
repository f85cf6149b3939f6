"""The 1-D (horizontal-parallax) projector: ``P`` of a light field whose rows do not couple.

A light field with one view row whose every image row reads one layer row, the same on every
layer (an oblique, horizontal-only light field on layers of its vertical resolution), is one
independent 1-D problem per image row. :class:`RowwiseProjector` computes ``P x``, ``Pᵀ y``
and the fused SART pass row by row (:mod:`optimize.projectors.kernels.rowwise`), straight from the layer rows,
without the resampled view columns of the 2-D kernels: the same operator, less memory traffic.
:func:`optimize.projectors.factory.projector_for_layout` picks it whenever :func:`decoupled_rows` holds.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from optimize.display import Display
from optimize.lightfield import ObliqueGeometry
from optimize.projectors.base import FusedProjector, bits_dtype
from optimize.projectors.explicit import build_sparse_matrix
from optimize.projectors.kernels import rowwise as kernels_1d
from optimize.projectors.separable import table_tuple
from optimize.rays import AxisTables, RayLayout, ray_layout

if TYPE_CHECKING:  # scipy is imported where it is used (a solve needs none)
    import scipy.sparse as sp

#: Weights at most this far from 0 or 1 count as 0 or 1 in :func:`decoupled_rows` (float32
#: rounding of an integer pixel position).
WEIGHT_TOLERANCE = 1e-5


def decoupled_rows(layout: RayLayout) -> np.ndarray | None:
    """``rho`` (image row ``k`` reads layer row ``rho[k]``) if the rows of ``layout`` do not
    couple, else ``None``.

    Rows decouple when there is one view row, every image row puts (up to
    :data:`WEIGHT_TOLERANCE`) all its weight on one layer row, the same row on every layer, and
    no two image rows read the same layer row (so image rows are independent problems).
    """
    tables = layout.rows
    if tables.w0.shape[0] != 1 or layout.display.rotated:  # a rotated layer couples its rows
        return None
    w0, w1 = tables.w0[0].astype(np.float64), tables.w1[0].astype(np.float64)  # (N, S)
    major = np.where(w1 > w0, tables.i1[0], tables.i0[0])
    minor = np.where(tables.i0[0] == tables.i1[0], 0.0, np.minimum(w0, w1))
    strong = np.where(tables.i0[0] == tables.i1[0], w0 + w1, np.maximum(w0, w1))
    if not np.all(minor <= WEIGHT_TOLERANCE) or not np.all(np.abs(strong - 1) <= WEIGHT_TOLERANCE):
        return None
    if not np.all(major == major[:1]):
        return None
    rho = np.ascontiguousarray(major[0], dtype=np.int32)
    if np.unique(rho).size != rho.size:
        return None
    return rho


def transposed_layout(layout: RayLayout) -> RayLayout:
    """``layout`` with rows and columns swapped (views, resolution, display and tables), so that
    :func:`decoupled_rows` of it tells whether the *columns* of ``layout`` decouple."""
    d = layout.display
    display = replace(d, rows=d.cols, cols=d.rows, height_mm=d.width_mm, width_mm=d.height_mm)
    return replace(layout, views=layout.views[::-1], resolution=layout.resolution[::-1],
                   display=display, rows=layout.cols, cols=layout.rows)


def _row_tables(layout: RayLayout, rho: np.ndarray) -> AxisTables:
    """Row tables of weight 1 on layer row ``rho[k]`` (what the kernels apply)."""
    n_layers = layout.display.layers
    i = np.ascontiguousarray(np.broadcast_to(rho, (1, n_layers, rho.size)), dtype=np.int32)
    w = np.ones(i.shape, dtype=np.float32)
    return AxisTables(i, i.copy(), w, np.zeros_like(w))


class RowKernels:
    """The row kernels (:mod:`optimize.projectors.kernels.rowwise`) of image rows reading layer
    rows ``rho`` through the column tables ``cols`` (``(i0, i1, w0, w1)``): the :class:`Kernels
    <optimize.projectors.base.Kernels>` of :class:`RowwiseProjector`."""

    name = "rowwise"
    dispatchers: ClassVar[dict[str, tuple]] = {
        "forward": (kernels_1d.forward_rows_kernel,),
        "adjoint": (kernels_1d.adjoint_rows_kernel,),
        "fused": (kernels_1d.fused_pass_rows_kernel,),
    }

    def __init__(self, rho: np.ndarray, cols: tuple, dtype: np.dtype) -> None:
        self.rho, self.cols, self.dtype = rho, cols, dtype
        self.stat_rows = rho.size
        self._inverse: dict[int, np.ndarray] = {}
        self._empty_bits = np.zeros(0, dtype=bits_dtype(dtype))

    def _inverse_rows(self, chans: int) -> np.ndarray:
        """``1 / r`` of view ``j``'s rays (0 where ``r = 0``), ``(V, T·C)``; rows share them."""
        inv = self._inverse.get(chans)
        if inv is None:
            w0, w1 = self.cols[2], self.cols[3]  # row weights are 1: r = Σ_n (w0 + w1)
            r = (w0.astype(np.float64) + w1).sum(axis=1)  # (V, T), the same on every image row
            per = np.where(r > 0, 1.0 / np.where(r > 0, r, 1.0), 0.0)
            inv = self._inverse[chans] = np.ascontiguousarray(
                np.repeat(per, chans, axis=1).astype(self.dtype))
        return inv

    def forward(self, alpha: np.ndarray, out: np.ndarray) -> None:
        kernels_1d.forward_rows_kernel(alpha, self.rho, self.cols, out)

    def adjoint(self, rays: np.ndarray, out: np.ndarray) -> None:
        kernels_1d.adjoint_rows_kernel(rays, self.rho, self.cols, out)

    def fused_pass(self, kind: int, weighted: bool, alpha: np.ndarray, target: np.ndarray,
                   linear: np.ndarray, consts: tuple, out: np.ndarray, curv: np.ndarray,
                   stats: np.ndarray) -> None:
        kernels_1d.fused_pass_rows_kernel(alpha, target, linear, self.rho, self.cols,
                                          self._inverse_rows(alpha.shape[3]), consts, kind,
                                          weighted, self._empty_bits, out, curv, stats)


class RowwiseProjector(FusedProjector):
    """Matrix-free ``P`` of a light field whose rows decouple (see the module docstring).

    Parameters
    ----------
    layout
        Rays and display; :func:`decoupled_rows` must hold. Row weights within
        :data:`WEIGHT_TOLERANCE` of 0 or 1 are taken as 0 or 1 (its ``layout`` attribute holds
        the tables actually applied, so sums, explicit matrices and restrictions agree with the
        kernels).
    dtype
        ``float32`` (default) or ``float64``.

    Raises
    ------
    ValueError
        If the rows of ``layout`` couple.
    """

    def sparse_matrix(self) -> sp.csr_matrix:
        """The same rays' CSR matrix (:func:`optimize.projectors.explicit.build_sparse_matrix`)."""
        return build_sparse_matrix(self.layout, self.dtype)

    def __init__(self, layout: RayLayout, dtype: type | np.dtype = np.float32):
        rho = decoupled_rows(layout)
        if rho is None:
            raise ValueError("the 1-D projector needs one view row whose image rows each read one "
                             "layer row, the same on every layer (rows that do not couple)")
        super().__init__(replace(layout, rows=_row_tables(layout, rho)), dtype)
        self._kernels = RowKernels(rho, table_tuple(layout.cols, self.dtype), self.dtype)

    def _tiny(self) -> RowwiseProjector:
        display = Display(layers=2, rows=4, cols=4, height_mm=4.0, width_mm=4.0, thickness_mm=1.0)
        return RowwiseProjector(ray_layout(ObliqueGeometry(0.0, 2.0), display, (1, 2), (4, 4)),
                                self.dtype)
