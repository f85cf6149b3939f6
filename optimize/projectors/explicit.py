"""``P`` as an explicit ``scipy.sparse`` CSR matrix (small problems, verification, export)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from optimize.lightfield import Geometry
from optimize.projectors.base import Projector, restricted
from optimize.rays import Interpolation, RayLayout, require_separable
from optimize.refraction import exact_matrix, ray_display

if TYPE_CHECKING:  # scipy is imported where it is used (a solve needs none)
    import scipy.sparse as sp


class ExplicitProjector(Projector):
    """``P`` as an explicit ``scipy.sparse`` CSR matrix (rays × layer pixels, per channel).

    Row index ``((i·V + j)·S + k)·T + l``; column index ``(n·H + y)·W + x``. With ``exact``
    ``(geometry, interpolation)`` the matrix is built from every ray's crossings (per ray, not
    per axis) in the ray ``model``: ``"exact"`` (Snell) or, for a display with a rotated layer,
    ``"paraxial"`` / ``"air"`` (straight rays, :func:`optimize.refraction.ray_display`).
    """

    def __init__(self, layout: RayLayout, dtype: type | np.dtype = np.float32,
                 exact: tuple[Geometry, Interpolation] | None = None, model: str = "exact"):
        super().__init__(layout, dtype)
        self._exact = exact
        if exact is None:
            self.matrix = build_sparse_matrix(layout, self.dtype)
        else:  # per-ray crossings (exact, or the straight rays of a rotated layer's paraxial
            # or air model); the layout's tables give the shapes only
            self.model = model
            self.matrix = exact_matrix(exact[0], ray_display(layout.display, model), layout.views,
                                       layout.resolution, self.dtype, exact[1])
            # sums of the matrix itself (the layout's tables are not its rays)
            self._row_sums = self._matrix_sums(1, self.ray_shape)
            self._column_sums = self._matrix_sums(0, self.layer_shape)
        self._matrix_t = self.matrix.T.tocsr()

    def _matrix_sums(self, axis: int, shape: tuple[int, ...]) -> np.ndarray:
        """The matrix's sums along ``axis`` (1: per ray, 0: per layer pixel) as ``shape``."""
        return np.asarray(self.matrix.sum(axis=axis)).reshape(shape).astype(self.dtype)

    def sparse_matrix(self) -> sp.csr_matrix:
        return self.matrix

    def missed_rays(self) -> int:
        if self._exact is None:
            return super().missed_rays()
        return int(np.count_nonzero(self.row_sums() == 0))

    def restrict_views(self, view_rows: np.ndarray | None,
                       view_cols: np.ndarray | None) -> Projector:
        if self._exact is None:
            return super().restrict_views(view_rows, view_cols)
        geometry, _views, layout = restricted(self._exact[0], self.layout, view_rows, view_cols)
        return ExplicitProjector(layout, self.dtype, (geometry, self._exact[1]), self.model)

    def forward(self, alpha: np.ndarray) -> np.ndarray:
        a = self._check_layers(alpha)
        chans = a.shape[3]
        out = self.matrix @ a.reshape(-1, chans)
        return np.ascontiguousarray(out, dtype=self.dtype).reshape(*self.ray_shape, chans)

    def adjoint(self, rays: np.ndarray) -> np.ndarray:
        r = self._check_rays(rays)
        chans = r.shape[4]
        out = self._matrix_t @ r.reshape(-1, chans)
        return np.ascontiguousarray(out, dtype=self.dtype).reshape(*self.layer_shape, chans)


def build_sparse_matrix(layout: RayLayout, dtype: type | np.dtype = np.float32) -> sp.csr_matrix:
    """Build ``P`` as CSR directly in row order (no COO sort); zero weights are dropped."""
    import scipy.sparse as sp

    require_separable(layout, "the per-axis CSR matrix")
    u_count, v_count = layout.views
    s_count, t_count = layout.resolution
    disp = layout.display
    n_layers, height, width = disp.layers, disp.rows, disp.cols
    rows, cols = layout.rows, layout.cols
    layer_offset = (np.arange(n_layers, dtype=np.int64) * height * width)[None, None, :, None]
    counts_all, idx_parts, val_parts = [], [], []
    for i in range(u_count):
        # (S, N, 2): row index and weight per corner
        ry = np.stack([rows.i0[i].T, rows.i1[i].T], axis=-1).astype(np.int64)
        wy = np.stack([rows.w0[i].T, rows.w1[i].T], axis=-1)
        for j in range(v_count):
            cx = np.stack([cols.i0[j].T, cols.i1[j].T], axis=-1).astype(np.int64)  # (T, N, 2)
            wx = np.stack([cols.w0[j].T, cols.w1[j].T], axis=-1)
            # (S, T, N, 2, 2) -> (S, T, N*4)
            idx = (layer_offset[..., None] + ry[:, None, :, :, None] * width
                   + cx[None, :, :, None, :]).reshape(s_count, t_count, -1)
            val = (wy[:, None, :, :, None] * wx[None, :, :, None, :]).reshape(s_count, t_count, -1)
            keep = val > 0
            counts_all.append(keep.sum(axis=2).ravel())
            idx_parts.append(idx[keep])
            val_parts.append(val[keep].astype(dtype))
    counts = np.concatenate(counts_all)
    indptr = np.zeros(counts.size + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    indices = np.concatenate(idx_parts) if idx_parts else np.zeros(0, np.int64)
    data = np.concatenate(val_parts) if val_parts else np.zeros(0, dtype)
    n_cols = n_layers * height * width
    if indptr[-1] < np.iinfo(np.int32).max and n_cols < np.iinfo(np.int32).max:
        indptr = indptr.astype(np.int32)
        indices = indices.astype(np.int32)
    matrix = sp.csr_matrix((data, indices, indptr), shape=(counts.size, n_cols))
    matrix.sum_duplicates()
    return matrix
