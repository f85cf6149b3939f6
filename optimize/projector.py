"""The propagation matrix ``P`` as a linear operator, in two implementations.

``P`` maps the absorbance of every layer pixel (``alpha``, shape ``(N, H, W, C)``) to the
log-domain attenuation of every ray (shape ``(U, V, S, T, C)``): the displayed light field is
``exp(−P alpha)``. Channels share one ``P``.

* :class:`MatrixFreeProjector` (default) computes ``P x`` and ``Pᵀ y`` from the per-axis
  tables with compiled kernels and stores no matrix.
* :class:`ExplicitProjector` builds ``P`` as a ``scipy.sparse`` CSR matrix (small problems,
  verification, export).

Both implement :class:`Projector`; solvers only see that interface.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator

from optimize import exact_kernels, kernels
from optimize.display import Display
from optimize.lightfield import Geometry, select_views
from optimize.rays import AxisTables, Interpolation, RayLayout, axis_tables, ray_layout
from optimize.refraction import ExactRays, exact_matrix, exact_rays


@dataclass(frozen=True)
class PassResult:
    """Outcome of one residual back projection (see :meth:`Projector.residual_backprojection`).

    Attributes
    ----------
    backprojection
        ``Pᵀ R (target − P alpha)``, shape ``(N, H, W, C)``.
    squared_error
        ``Σ (exp(−P alpha) − linear)²`` over all rays and channels (float64).
    weighted_residual
        ``Σ (target − P alpha)² / r`` over rays with row sum ``r > 0`` (float64).
    """

    backprojection: np.ndarray
    squared_error: float
    weighted_residual: float


@dataclass(frozen=True)
class TransmittancePass:
    """Outcome of one transmittance-domain pass (see :meth:`Projector.transmittance_backprojection`).

    Attributes
    ----------
    backprojection
        ``Pᵀ [w ⊙ (e − linear) ⊙ e]`` with ``e = exp(−P alpha)``, shape ``(N, H, W, C)``: minus
        the gradient of ``½ Σ w (e − linear)²``.
    squared_error
        ``Σ (e − linear)²`` over all rays and channels (float64, unweighted).
    curvature
        ``Pᵀ [w ⊙ e² ⊙ r]`` (``r`` the row sums), the diagonal majorizer of the Gauss–Newton
        matrix ``Pᵀ W E² P``, shape ``(N, H, W, C)``; ``None`` unless asked for.
    """

    backprojection: np.ndarray
    squared_error: float
    curvature: np.ndarray | None = None


class Projector(ABC):
    """Interface of the propagation matrix; see the module docstring."""

    def __init__(self, layout: RayLayout, dtype: type | np.dtype = np.float32) -> None:
        self.layout = layout
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype}")
        self._row_sums: np.ndarray | None = None
        self._column_sums: np.ndarray | None = None
        self._scratch: dict[str, np.ndarray] = {}
        #: Ray model: ``"air"`` (no refracting stack), ``"paraxial"`` (each slab an air gap of
        #: ``d / n``: the per-axis tables) or ``"exact"`` (Snell's law per ray).
        self.model = "paraxial" if layout.display.refracting else "air"

    # ------------------------------------------------------------------ shapes
    @property
    def display(self) -> Display:
        """The display whose layers are the unknowns."""
        return self.layout.display

    @property
    def layer_shape(self) -> tuple[int, int, int]:
        """``(N, H, W)``."""
        d = self.layout.display
        return d.layers, d.rows, d.cols

    @property
    def ray_shape(self) -> tuple[int, int, int, int]:
        """``(U, V, S, T)``."""
        return (*self.layout.views, *self.layout.resolution)

    @property
    def shape(self) -> tuple[int, int]:
        """``(rays, unknowns)`` per channel."""
        return self.layout.n_rays, self.layout.display.unknowns

    # ------------------------------------------------------------------ checks
    def _check_layers(self, alpha: np.ndarray) -> np.ndarray:
        a = np.asarray(alpha)
        if a.ndim != 4 or a.shape[:3] != self.layer_shape:
            raise ValueError(f"layer array must have shape {(*self.layer_shape, 'C')}, got {a.shape}")
        return np.ascontiguousarray(a, dtype=self.dtype)

    def _check_rays(self, rays: np.ndarray, name: str = "ray array") -> np.ndarray:
        r = np.asarray(rays)
        if r.ndim != 5 or r.shape[:4] != self.ray_shape:
            raise ValueError(f"{name} must have shape {(*self.ray_shape, 'C')}, got {r.shape}")
        return np.ascontiguousarray(r, dtype=self.dtype)

    def _buffer(self, name: str, shape: tuple[int, ...],
                dtype: np.dtype | None = None) -> np.ndarray:
        """Scratch array ``name``, reused while its shape stays the same."""
        buf = self._scratch.get(name)
        if buf is None or buf.shape != shape:
            buf = self._scratch[name] = np.empty(shape, dtype=dtype or self.dtype)
        return buf

    def _bits(self, shape: tuple[int, ...]) -> np.ndarray:
        """Integer scratch of the float's size (``exp_neg``'s and ``log_target``'s)."""
        return self._buffer("bits", shape, np.dtype(np.int32 if self.dtype == np.float32 else np.int64))

    def _check_pass(self, alpha: np.ndarray, target: np.ndarray | None,
                    linear: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Checked ``(alpha, target, linear)`` of a fused pass: shapes, one channel count
        (``target`` may be ``None``)."""
        a = self._check_layers(alpha)
        t = None if target is None else self._check_rays(target, "target")
        lin = self._check_rays(linear, "light field")
        chans = a.shape[3]
        if (t is not None and t.shape[4] != chans) or lin.shape[4] != chans:
            raise ValueError("alpha, target and light field must have the same channels")
        return a, t, lin

    # ------------------------------------------------------------------ operator
    @abstractmethod
    def forward(self, alpha: np.ndarray) -> np.ndarray:
        """``P alpha``: ``(N, H, W, C)`` → ``(U, V, S, T, C)``."""

    @abstractmethod
    def adjoint(self, rays: np.ndarray) -> np.ndarray:
        """``Pᵀ rays``: ``(U, V, S, T, C)`` → ``(N, H, W, C)``."""

    def row_sums(self) -> np.ndarray:
        """Sum of ``P``'s entries per ray, ``(U, V, S, T)``: the number of layers it crosses."""
        if self._row_sums is None:
            rows, cols = self.layout.rows, self.layout.cols
            ay = (rows.w0 + rows.w1).astype(self.dtype)  # (U, N, S)
            ax = (cols.w0 + cols.w1).astype(self.dtype)  # (V, N, T)
            self._row_sums = np.einsum("ins,jnt->ijst", ay, ax, optimize=True).astype(self.dtype)
        return self._row_sums

    def restrict_views(self, view_rows: np.ndarray | None,
                       view_cols: np.ndarray | None) -> Projector:
        """The rows of ``P`` that belong to the views ``view_rows × view_cols`` (``None``: all),
        as a projector of the same kind built from the sliced per-axis tables."""
        layout = self.layout
        rows, cols = layout.rows, layout.cols
        views = list(layout.views)
        if view_rows is not None:
            rows = rows.select(np.asarray(view_rows, dtype=np.intp))
            views[0] = len(view_rows)
        if view_cols is not None:
            cols = cols.select(np.asarray(view_cols, dtype=np.intp))
            views[1] = len(view_cols)
        return type(self)(replace(layout, views=(views[0], views[1]), rows=rows, cols=cols),
                          self.dtype)

    def missed_rays(self) -> int:
        """Rays that cross no layer (row sum 0), counted one view row at a time (no full array).

        Blurring the layers (``P K``) keeps them: a blur of positive weights reaches wherever
        ``P`` does.
        """
        rows, cols = self.layout.rows, self.layout.cols
        ax = cols.w0 + cols.w1  # (V, N, T)
        missed = 0
        for i in range(rows.w0.shape[0]):
            hits = np.einsum("ns,jnt->jst", rows.w0[i] + rows.w1[i], ax, optimize=True)
            missed += int(np.count_nonzero(hits == 0))
        return missed

    def column_sums(self) -> np.ndarray:
        """Sum of ``P``'s entries per layer pixel, ``(N, H, W)``; 0 where no ray reaches."""
        if self._column_sums is None:
            self._column_sums = layout_column_sums(self.layout).astype(self.dtype)
        return self._column_sums

    def residual_backprojection(self, alpha: np.ndarray, target: np.ndarray | None,
                                linear: np.ndarray) -> PassResult:
        """One SART pass: ``Pᵀ R (target − P alpha)`` plus error sums (see :class:`PassResult`).

        ``target`` is the log-domain target (absorbance per ray), ``linear`` the light field
        the displayed ``exp(−P alpha)`` is compared with. ``target=None`` derives it from
        ``linear``, as :func:`log_target` does (the matrix-free projector does so ray by ray
        without storing it).
        """
        if target is None:
            target = log_target(np.asarray(linear), self.row_sums(), self.display.max_absorbance)
        q = self.forward(alpha)
        rs = self.row_sums()[..., None].astype(np.float64)
        sq = float(np.sum((np.exp(-q.astype(np.float64)) - linear) ** 2))
        d = target.astype(np.float64) - q
        hit = rs > 0
        safe = np.where(hit, rs, 1.0)
        weighted = np.where(hit, d / safe, 0.0)
        wres = float(np.sum(np.where(hit, d * d / safe, 0.0)))
        return PassResult(self.adjoint(weighted.astype(self.dtype)), sq, wres)

    def transmittance_backprojection(self, alpha: np.ndarray, linear: np.ndarray, *,
                                     weighted: bool = False,
                                     curvature: bool = False) -> TransmittancePass:
        """One transmittance-domain pass: ``Pᵀ [w ⊙ (e − linear) ⊙ e]``, ``e = exp(−P alpha)``,
        and the squared error (see :class:`TransmittancePass`).

        ``weighted`` sets the per-ray weight ``w = 1/r`` (``r`` the row sum, as SART weights;
        0 for rays that cross no layer), else ``w = 1``. ``curvature`` also returns the
        Gauss–Newton diagonal majorizer ``Pᵀ [w ⊙ e² ⊙ r]`` (one more back projection). This
        generic version runs a forward and one or two adjoint projections with two ray-sized
        arrays in the projector's dtype; the matrix-free projectors fuse them into one pass.
        """
        a, _, lin = self._check_pass(alpha, None, linear)
        e = self.forward(a)  # q = P alpha, turned into e = exp(−q) in place
        np.negative(e, out=e)
        np.exp(e, out=e)
        d = np.subtract(e, lin, out=np.empty_like(e))  # e − L: the only other ray-sized array
        sq = 0.0
        for i in range(d.shape[0]):  # Σ (e − L)² accumulated in float64, one view row at a time
            row = d[i].reshape(-1).astype(np.float64)
            sq += float(np.dot(row, row))
        rs = self.row_sums()[..., None]
        w = np.divide(1.0, rs, out=np.zeros_like(rs), where=rs > 0) if weighted else None
        if w is not None:
            d *= w
        d *= e
        back = self.adjoint(d)
        curv = None
        if curvature:
            np.multiply(e, e, out=e)
            e *= (rs * w) if w is not None else rs
            curv = self.adjoint(e)
        return TransmittancePass(back, sq, curv)

    def emitted(self, alpha: np.ndarray) -> np.ndarray:
        """The light field this model says the layers show: ``exp(−P alpha)``, ``(U, V, S, T, C)``
        in the projector's dtype (models with several rays per view pixel average them)."""
        q = self.forward(alpha)
        np.negative(q, out=q)
        np.exp(q, out=q)
        return q

    def as_linear_operator(self) -> LinearOperator:
        """Single-channel ``P`` as a ``scipy.sparse.linalg.LinearOperator`` (vectors in, out)."""
        n_rays, n_unknowns = self.shape
        layer_shape = (*self.layer_shape, 1)
        ray_shape = (*self.ray_shape, 1)

        def matvec(x: np.ndarray) -> np.ndarray:
            return self.forward(np.reshape(x, layer_shape)).ravel()

        def rmatvec(y: np.ndarray) -> np.ndarray:
            return self.adjoint(np.reshape(y, ray_shape)).ravel()

        return LinearOperator((n_rays, n_unknowns), matvec=matvec, rmatvec=rmatvec,
                              dtype=self.dtype)


def log_target(linear: np.ndarray, row_sums: np.ndarray, max_absorbance: float) -> np.ndarray:
    """The log-domain target of every ray: ``min(−log L, r · amax)``.

    A ray crossing ``r`` layers can show no less than ``t_min^r``; exact zeros in ``L`` map to
    that bound (finite). Computed one view row at a time, returned in ``linear``'s dtype.
    """
    out = np.empty(linear.shape, dtype=linear.dtype)
    tiny = np.finfo(linear.dtype).tiny
    for i in range(linear.shape[0]):
        np.minimum(-np.log(np.maximum(linear[i], tiny)), row_sums[i][..., None] * max_absorbance,
                   out=out[i])
    return out


def layout_column_sums(layout: RayLayout) -> np.ndarray:
    """Column sums of the separable ``P`` of ``layout``, ``(N, H, W)`` float64, from its
    per-axis tables alone (no projector, no kernels); 0 where no ray reaches."""
    d = layout.display
    per_row = _axis_column_sums(layout.rows, d.rows)  # (N, H)
    per_col = _axis_column_sums(layout.cols, d.cols)  # (N, W)
    return per_row[:, :, None] * per_col[:, None, :]


def _axis_column_sums(tables, count: int) -> np.ndarray:
    """Per layer, the total weight each pixel index receives from all views and pixels: ``(N, count)``."""
    _views, n_layers, _pixels = tables.w0.shape
    out = np.zeros((n_layers, count), dtype=np.float64)
    for n in range(n_layers):
        np.add.at(out[n], tables.i0[:, n].ravel(), tables.w0[:, n].ravel())
        np.add.at(out[n], tables.i1[:, n].ravel(), tables.w1[:, n].ravel())
    return out


_WARMED: set[tuple[type, np.dtype]] = set()


def warm_up(projector_class: type, dtype: type | np.dtype, views: tuple[int, int],
            angles_deg: tuple[float, float]) -> None:
    """Compile (or load from numba's cache) the kernels of ``projector_class`` for ``dtype``,
    1 and 3 channels, once per process, on a tiny oblique problem of ``views`` at ``angles_deg``.

    Run by the matrix-free projectors when they are set up, so compilation never falls inside
    a solver's timed iterations.
    """
    from optimize.lightfield import ObliqueGeometry  # local: avoids a cycle at import time

    def build(dt: np.dtype) -> list[Projector]:
        display = Display(layers=2, rows=4, cols=4, height_mm=4.0, width_mm=4.0, thickness_mm=1.0)
        return [projector_class(ray_layout(ObliqueGeometry(*angles_deg), display, views, (4, 4)), dt)]

    warm_up_once(projector_class, dtype, build)


def warm_up_once(kind: type, dtype: type | np.dtype, build) -> None:
    """Run :func:`exercise` on the projectors ``build(dtype)`` returns, once per process per
    ``(kind, dtype)``: compiles (or loads from numba's cache) the kernels of ``kind``."""
    key = (kind, np.dtype(dtype))
    if key in _WARMED:
        return
    _WARMED.add(key)
    for proj in build(key[1]):
        exercise(proj)


def warm_up_kernels(dtype: type | np.dtype = np.float32) -> None:
    """Compile every kernel of :class:`MatrixFreeProjector` for ``dtype`` (see :func:`warm_up`)."""
    warm_up(MatrixFreeProjector, dtype, (2, 2), (2.0, 2.0))


def exercise(proj: Projector) -> None:
    """Run every operation of ``proj`` once, for 1 and 3 channels (compiles its kernels)."""
    for chans in (1, 3):
        alpha = np.full((*proj.layer_shape, chans), 0.1, dtype=proj.dtype)
        rays = np.full((*proj.ray_shape, chans), 0.5, dtype=proj.dtype)
        proj.forward(alpha)
        proj.adjoint(rays)
        proj.residual_backprojection(alpha, rays, rays)
        proj.residual_backprojection(alpha, None, rays)
        for weighted in (False, True):
            proj.transmittance_backprojection(alpha, rays, weighted=weighted)
            proj.transmittance_backprojection(alpha, rays, weighted=weighted, curvature=True)
    proj.row_sums()


class MatrixFreeProjector(Projector):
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

    def __init__(self, layout: RayLayout, dtype: type | np.dtype = np.float32, chunks: int | None = None):
        super().__init__(layout, dtype)
        r, c = layout.rows, layout.cols
        self.chunks = min(chunks or kernels.default_chunks(), r.i0.shape[2])
        cast = self.dtype.type
        self._rows = (r.i0, r.i1, r.w0.astype(cast), r.w1.astype(cast))
        self._cols = (c.i0, c.i1, c.w0.astype(cast), c.w1.astype(cast))
        self._chunk_rows = kernels.chunk_rows(*self._rows, self.chunks)
        self._exp = kernels.exp_constants(self.dtype)
        self._log = kernels.log_constants(self.dtype)
        warm_up_kernels(self.dtype)

    def _views(self, chans: int) -> np.ndarray:
        """Scratch for one view column's resampled layers, ``(N, H, T, C)``."""
        n_layers, height, _width = self.layer_shape
        return self._buffer("z", (n_layers, height, self.layout.resolution[1], chans))

    def _spread(self, chans: int) -> np.ndarray:
        """Scratch for the chunks' spread rows, ``(chunks, N, rows, T, C)``."""
        base, stop = self._chunk_rows
        rows = max(1, int((stop - base).max()))
        n_layers = self.layer_shape[0]
        return self._buffer("zt", (self.chunks, n_layers, rows, self.layout.resolution[1], chans))

    def forward(self, alpha: np.ndarray) -> np.ndarray:
        a = self._check_layers(alpha)
        out = np.empty((*self.ray_shape, a.shape[3]), dtype=self.dtype)
        kernels.forward_kernel(a, *self._rows, *self._cols, *self._chunk_rows,
                               self._views(a.shape[3]), out)
        return out

    def adjoint(self, rays: np.ndarray) -> np.ndarray:
        r = self._check_rays(rays)
        out = np.empty((*self.layer_shape, r.shape[4]), dtype=self.dtype)
        kernels.adjoint_kernel(r, *self._rows, *self._cols, *self._chunk_rows,
                               self._spread(r.shape[4]), out)
        return out

    def residual_backprojection(self, alpha: np.ndarray, target: np.ndarray | None,
                                linear: np.ndarray) -> PassResult:
        a, t, lin = self._check_pass(alpha, target, linear)
        chans = a.shape[3]
        bits = self._bits((self.chunks, self.layout.resolution[1] * chans))
        out = np.empty((*self.layer_shape, chans), dtype=self.dtype)
        stats = np.zeros((self.chunks, 2), dtype=np.float64)
        kernels.sart_pass_kernel(a, t, lin, *self._rows, *self._cols, *self._chunk_rows,
                                 *self._exp, *self._log, self.dtype.type(self.display.max_absorbance),
                                 self._views(chans), self._spread(chans), bits, out, stats)
        return PassResult(out, float(stats[:, 0].sum()), float(stats[:, 1].sum()))

    def transmittance_backprojection(self, alpha: np.ndarray, linear: np.ndarray, *,
                                     weighted: bool = False,
                                     curvature: bool = False) -> TransmittancePass:
        a, _, lin = self._check_pass(alpha, None, linear)
        chans = a.shape[3]
        bits = self._bits((self.chunks, self.layout.resolution[1] * chans))
        out = np.empty((*self.layer_shape, chans), dtype=self.dtype)
        curv = np.empty_like(out) if curvature else None
        spread = self._spread(chans)
        spread_curv = self._buffer("zt_curv", spread.shape) if curvature else None
        stats = np.zeros((self.chunks, 1), dtype=np.float64)
        kernels.transmittance_pass_kernel(a, lin, *self._rows, *self._cols, *self._chunk_rows,
                                          *self._exp, bool(weighted), self._views(chans), spread,
                                          spread_curv, bits, out, curv, stats)
        return TransmittancePass(out, float(stats[:, 0].sum()), curv)


class ExplicitProjector(Projector):
    """``P`` as an explicit ``scipy.sparse`` CSR matrix (rays × layer pixels, per channel).

    Row index ``((i·V + j)·S + k)·T + l``; column index ``(n·H + y)·W + x``.
    """

    def __init__(self, layout: RayLayout, dtype: type | np.dtype = np.float32,
                 exact: tuple[Geometry, Interpolation] | None = None):
        super().__init__(layout, dtype)
        self._exact = exact
        if exact is None:
            self.matrix = build_sparse_matrix(layout, self.dtype)
        else:  # the exact (Snell) crossings; the layout's tables give the shapes only
            self.model = "exact"
            self.matrix = exact_matrix(exact[0], layout.display, layout.views, layout.resolution,
                                       self.dtype, exact[1])
        self._matrix_t = self.matrix.T.tocsr()

    def row_sums(self) -> np.ndarray:
        if self._exact is None:
            return super().row_sums()
        if self._row_sums is None:
            sums = np.asarray(self.matrix.sum(axis=1)).reshape(self.ray_shape)
            self._row_sums = sums.astype(self.dtype)
        return self._row_sums

    def column_sums(self) -> np.ndarray:
        if self._exact is None:
            return super().column_sums()
        if self._column_sums is None:
            sums = np.asarray(self.matrix.sum(axis=0)).reshape(self.layer_shape)
            self._column_sums = sums.astype(self.dtype)
        return self._column_sums

    def missed_rays(self) -> int:
        if self._exact is None:
            return super().missed_rays()
        return int(np.count_nonzero(self.row_sums() == 0))

    def restrict_views(self, view_rows: np.ndarray | None,
                       view_cols: np.ndarray | None) -> Projector:
        if self._exact is None:
            return super().restrict_views(view_rows, view_cols)
        geometry, _views, layout = _restricted(self._exact[0], self.layout, view_rows, view_cols)
        return ExplicitProjector(layout, self.dtype, (geometry, self._exact[1]))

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


#: Ray models of a refracting stack (see :func:`resolve_refraction`).
REFRACTION_MODELS = ("exact", "paraxial")

#: The model a projector uses when none is asked for and the stack refracts: the paraxial
#: tables, because the exact kernels cost about 6× (perspective) and 3× (oblique) an air
#: iteration (bench/bench_refract.py), beyond the 1.5× the speed target allows. The plan
#: (:mod:`optimize.plan`) switches to ``"exact"`` where the paraxial error is visible; the
#: simulation always uses ``"exact"``.
DEFAULT_REFRACTION = "paraxial"


def resolve_refraction(display: Display, refraction: str | None = None) -> str:
    """The ray model a projector for ``display`` uses: ``"air"``, ``"paraxial"`` or ``"exact"``.

    Without a refracting stack every model is the same straight-line model (``"air"``).
    With one, ``refraction`` picks ``"exact"`` (Snell's law per ray; non-separable kernels) or
    ``"paraxial"`` (each slab an air gap of ``d / n``; the separable per-axis tables);
    ``None`` means :data:`DEFAULT_REFRACTION`.
    """
    if refraction is not None and refraction not in REFRACTION_MODELS:
        raise ValueError(f"refraction must be one of {', '.join(REFRACTION_MODELS)}, "
                         f"got {refraction!r}")
    if not display.refracting:
        return "air"
    return refraction or DEFAULT_REFRACTION


def make_projector(geometry: Geometry, display: Display, views: tuple[int, int],
                   resolution: tuple[int, int], interpolation: Interpolation = "bilinear",
                   kind: str = "matrix-free", dtype: type | np.dtype = np.float32,
                   refraction: str | None = None) -> Projector:
    """Build a projector for a light field of ``views × resolution`` on ``display``.

    ``kind`` is one of :data:`PROJECTOR_KINDS` (see :func:`projector_for_layout`);
    ``refraction`` the ray model of a refracting stack, ``"exact"`` or ``"paraxial"``
    (:func:`resolve_refraction`; ignored in air). The exact model's matrix-free projector is
    :class:`ExactProjector` for both matrix-free kinds; it has nearest and bilinear weights
    only (``"box"`` needs the per-axis tables: air or paraxial). Several rays per view pixel:
    :func:`optimize.supersample.pixel_average_projector`.
    """
    model = resolve_refraction(display, refraction)
    if model == "exact" and interpolation == "box":
        raise ValueError("box weights exist for the per-axis ray tables only (air or paraxial "
                         "refraction); the exact kernels have nearest and bilinear weights: use "
                         "refraction='paraxial' or another interpolation")
    layout = ray_layout(geometry, display, views, resolution, interpolation)
    if model != "exact":
        return projector_for_layout(layout, kind, dtype)
    if kind in ("matrix-free", "matrix-free-2d"):
        return ExactProjector(layout, exact_rays(geometry, display, views, resolution,
                                                 interpolation), geometry, dtype)
    if kind == "explicit":
        return ExplicitProjector(layout, dtype, (geometry, interpolation))
    raise ValueError(f"projector kind must be one of {', '.join(PROJECTOR_KINDS)}, got {kind!r}")


def _restricted(geometry: Geometry, layout: RayLayout, view_rows: np.ndarray | None,
                view_cols: np.ndarray | None) -> tuple[Geometry, tuple[int, int], RayLayout]:
    """``geometry`` and ``layout`` restricted to the views ``view_rows × view_cols``."""
    u_count, v_count = layout.views
    rows = list(range(u_count)) if view_rows is None else [int(i) for i in view_rows]
    cols = list(range(v_count)) if view_cols is None else [int(j) for j in view_cols]
    sub = select_views(geometry, rows, cols, layout.views)
    views = (len(rows), len(cols))
    return sub, views, ray_layout(sub, layout.display, views, layout.resolution,
                                  layout.interpolation)


def oblique_view_tables(rays: ExactRays, layout: RayLayout) -> tuple[AxisTables, AxisTables]:
    """Per-view tables ``(rows, cols)``, each ``(U·V, N, pixels)``, of oblique views through a
    stack: view ``v = i·V + j`` crosses layer ``n`` at ``(y_s + o_y[i, j, n], x_s +
    o_x[i, j, n])`` (:func:`optimize.refraction.oblique_offsets`), exact and separable per view."""
    display = layout.display
    n_views = rays.oy.shape[0] * rays.oy.shape[1]
    y = rays.ys[None, None, :] + rays.oy.reshape(n_views, -1)[:, :, None]
    x = rays.xs[None, None, :] + rays.ox.reshape(n_views, -1)[:, :, None]
    return (axis_tables(y, display.height_mm, display.rows, layout.interpolation),
            axis_tables(x, display.width_mm, display.cols, layout.interpolation))


def warm_up_exact_kernels(dtype: type | np.dtype = np.float32) -> None:
    """Compile the exact kernels for ``dtype`` (perspective and oblique; see
    :func:`warm_up_once`), so compilation never lands inside a solver's timed iterations."""
    from optimize.lightfield import ObliqueGeometry, PerspectiveGeometry  # local: no cycle
    from optimize.stack import Stack

    def build(dt: np.dtype) -> list[Projector]:
        display = Display(layers=2, rows=4, cols=4, height_mm=4.0, width_mm=4.0, thickness_mm=1.0,
                          stack=Stack.uniform(2, 1.0, "glass"))
        return [ExactProjector(ray_layout(g, display, (2, 2), (4, 4)),
                               exact_rays(g, display, (2, 2), (4, 4)), g, dt, warm=False)
                for g in (PerspectiveGeometry(1.0, 1.0, 20.0), ObliqueGeometry(2.0, 2.0))]

    warm_up_once(ExactProjector, dtype, build)


class ExactProjector(Projector):
    """Matrix-free ``P`` with the exact (Snell) crossings of every ray (refracting stacks).

    The crossings are computed on the fly, ray row by ray row, and interpolated in 2-D directly
    from ``alpha`` (:mod:`optimize.exact_kernels`): perspective rays through the tabulated
    radial warp about each camera's foot point, oblique views through their exact per-view
    offsets. Row and column sums come from the exact kernels (``P 1`` and ``Pᵀ 1``); for
    oblique views, whose ``P`` is applied from per-view float32 tables, they agree with it to
    float32 rounding (hits and misses identical).

    Parameters
    ----------
    layout
        Rays and display (its paraxial tables are not used: shapes and interpolation only).
    rays
        The exact ray description, :func:`optimize.refraction.exact_rays`.
    geometry
        The light field's geometry (to restrict views).
    dtype
        ``float32`` (default) or ``float64``.
    chunks
        Image-row chunks of the back projection (default: one per thread, at most 8).
    warm
        Compile the kernels first (:func:`warm_up_exact_kernels`; once per process).
    """

    def __init__(self, layout: RayLayout, rays: ExactRays, geometry: Geometry,
                 dtype: type | np.dtype = np.float32, chunks: int | None = None, warm: bool = True):
        super().__init__(layout, dtype)
        if warm:
            warm_up_exact_kernels(self.dtype)
        self.model = "exact"
        self.rays = rays
        self.geometry = geometry
        self.chunks = min(chunks or kernels.default_chunks(), layout.resolution[0])
        self._args = rays.args()
        u_count, v_count = layout.views
        self._tasks = exact_kernels.default_tasks(u_count * v_count * layout.resolution[0])
        self._exp = kernels.exp_constants(self.dtype)
        self._log = kernels.log_constants(self.dtype)
        self._view_tables: tuple | None = None
        if rays.mode == exact_kernels.OBLIQUE:  # separable per view: per-view tables
            rows, cols = oblique_view_tables(rays, layout)
            cast = self.dtype.type
            self._view_tables = ((rows.i0, rows.i1, rows.w0.astype(cast), rows.w1.astype(cast)),
                                 (cols.i0, cols.i1, cols.w0.astype(cast), cols.w1.astype(cast)))
            self._view_chunk_rows = kernels.chunk_rows(*self._view_tables[0], self.chunks)
        self._perspective_chunks: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def _chunk_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Perspective: the layer rows each chunk of image rows touches, from the crossings
        (computed on first use: a forward projection alone does not need them)."""
        if self._perspective_chunks is None:
            layout = self.layout
            self._perspective_chunks = exact_kernels.chunk_rows(
                self.rays.mode, layout.views, layout.resolution[0], *self._args[1:],
                layout.display.layers, self.chunks)
        return self._perspective_chunks

    def _spread(self, chans: int, name: str = "zt") -> np.ndarray:
        """Scratch of the chunks' spread layer rows, ``(chunks, N, rows, W, lanes)``: four
        lanes per pixel for bilinear RGB (:func:`optimize.exact_kernels.lanes`)."""
        base, stop = self._chunk_rows
        rows = max(1, int((stop - base).max()))
        n_layers, _height, width = self.layer_shape
        lanes = exact_kernels.lanes(chans, self.rays.nearest)
        return self._buffer(name, (self.chunks, n_layers, rows, width, lanes))

    def _padded(self, chans: int) -> np.ndarray:
        """Scratch of the layers in four lanes per pixel, ``(N, H·W·4)``, for bilinear RGB
        (a placeholder otherwise)."""
        if exact_kernels.lanes(chans, self.rays.nearest) != 4:
            return self._buffer("a4", (1, 4))
        n_layers, height, width = self.layer_shape
        return self._buffer("a4", (n_layers, height * width * 4))

    def _view_scratch(self, chans: int) -> tuple[np.ndarray, np.ndarray]:
        """Per-view tables' scratch: one view's resampled layers ``(N, H, T, C)`` and the
        chunks' spread rows ``(chunks, N, rows, T, C)``."""
        base, stop = self._view_chunk_rows
        rows = max(1, int((stop - base).max()))
        n_layers, height, _width = self.layer_shape
        t_count = self.layout.resolution[1]
        return (self._buffer("vz", (n_layers, height, t_count, chans)),
                self._buffer("vzt", (self.chunks, n_layers, rows, t_count, chans)))

    def forward(self, alpha: np.ndarray) -> np.ndarray:
        a = self._check_layers(alpha)
        out = np.empty((*self.ray_shape, a.shape[3]), dtype=self.dtype)
        if self._view_tables is not None:
            exact_kernels.forward_views_kernel(a, *self._view_tables[0], *self._view_tables[1],
                                               *self._view_chunk_rows,
                                               self._view_scratch(a.shape[3])[0], out)
        else:
            exact_kernels.forward_kernel(a, self._padded(a.shape[3]), *self._args, self._tasks,
                                         out)
        return out

    def adjoint(self, rays: np.ndarray) -> np.ndarray:
        r = self._check_rays(rays)
        out = np.empty((*self.layer_shape, r.shape[4]), dtype=self.dtype)
        if self._view_tables is not None:
            exact_kernels.adjoint_views_kernel(r, *self._view_tables[0], *self._view_tables[1],
                                               *self._view_chunk_rows,
                                               self._view_scratch(r.shape[4])[1], out)
        else:
            exact_kernels.adjoint_kernel(r, *self._args, *self._chunk_rows,
                                         self._spread(r.shape[4]), out)
        return out

    def row_sums(self) -> np.ndarray:
        if self._row_sums is None:
            out = np.empty(self.ray_shape, dtype=self.dtype)
            exact_kernels.row_sums_kernel(*self._args, self.layer_shape[0], self._tasks, out)
            self._row_sums = out
        return self._row_sums

    def column_sums(self) -> np.ndarray:
        if self._column_sums is None:
            ones = np.ones((*self.ray_shape, 1), dtype=self.dtype)
            self._column_sums = np.maximum(self.adjoint(ones)[..., 0], 0)
        return self._column_sums

    def missed_rays(self) -> int:
        return int(np.count_nonzero(self.row_sums() == 0))

    def restrict_views(self, view_rows: np.ndarray | None,
                       view_cols: np.ndarray | None) -> Projector:
        geometry, views, layout = _restricted(self.geometry, self.layout, view_rows, view_cols)
        return ExactProjector(layout, exact_rays(geometry, layout.display, views,
                                                 layout.resolution, layout.interpolation),
                              geometry, self.dtype, self.chunks)

    def residual_backprojection(self, alpha: np.ndarray, target: np.ndarray | None,
                                linear: np.ndarray) -> PassResult:
        a, t, lin = self._check_pass(alpha, target, linear)
        chans = a.shape[3]
        bits = self._bits((self.chunks, self.layout.resolution[1] * chans))
        out = np.empty((*self.layer_shape, chans), dtype=self.dtype)
        stats = np.zeros((self.chunks, 2), dtype=np.float64)
        if self._view_tables is not None:
            z, zt = self._view_scratch(chans)
            exact_kernels.sart_pass_views_kernel(
                a, t, lin, *self._view_tables[0], *self._view_tables[1], *self._view_chunk_rows,
                *self._exp, *self._log, self.dtype.type(self.display.max_absorbance), z, zt,
                bits, out, stats)
            return PassResult(out, float(stats[:, 0].sum()), float(stats[:, 1].sum()))
        exact_kernels.sart_pass_kernel(
            a, self._padded(chans), t, lin, *self._args, *self._exp, *self._log,
            self.dtype.type(self.display.max_absorbance), *self._chunk_rows,
            self._spread(chans), bits, out, stats)
        return PassResult(out, float(stats[:, 0].sum()), float(stats[:, 1].sum()))

    def transmittance_backprojection(self, alpha: np.ndarray, linear: np.ndarray, *,
                                     weighted: bool = False,
                                     curvature: bool = False) -> TransmittancePass:
        a, _, lin = self._check_pass(alpha, None, linear)
        chans = a.shape[3]
        bits = self._bits((self.chunks, self.layout.resolution[1] * chans))
        out = np.empty((*self.layer_shape, chans), dtype=self.dtype)
        curv = np.empty_like(out) if curvature else None
        stats = np.zeros((self.chunks, 1), dtype=np.float64)
        if self._view_tables is not None:
            z, zt = self._view_scratch(chans)
            zt_curv = self._buffer("vzt_curv", zt.shape) if curvature else None
            exact_kernels.transmittance_pass_views_kernel(
                a, lin, *self._view_tables[0], *self._view_tables[1], *self._view_chunk_rows,
                *self._exp, bool(weighted), z, zt, zt_curv, bits, out, curv, stats)
        else:
            zt = self._spread(chans)
            zt_curv = self._spread(chans, "zt_curv") if curvature else None
            exact_kernels.transmittance_pass_kernel(
                a, self._padded(chans), lin, *self._args, *self._exp, bool(weighted),
                *self._chunk_rows, zt, zt_curv, bits, out, curv, stats)
        return TransmittancePass(out, float(stats[:, 0].sum()), curv)


#: Projector kinds of :func:`projector_for_layout`.
PROJECTOR_KINDS = ("matrix-free", "matrix-free-2d", "explicit")


def projector_for_layout(layout: RayLayout, kind: str = "matrix-free",
                         dtype: type | np.dtype = np.float32) -> Projector:
    """A projector of ``kind`` over ready ray tables (e.g. a tile's, from :mod:`optimize.tiling`).

    ``"matrix-free"`` (default) picks the 1-D row kernels
    (:class:`optimize.projector_1d.RowwiseProjector`) when the rows of ``layout`` do not couple
    and the 2-D kernels otherwise; ``"matrix-free-2d"`` always takes the 2-D kernels;
    ``"explicit"`` builds the CSR matrix. All use the per-axis (air or paraxial) model.
    """
    from optimize.projector_1d import RowwiseProjector, decoupled_rows  # local: it imports this module

    if kind == "matrix-free":
        if decoupled_rows(layout) is not None:
            return RowwiseProjector(layout, dtype)
        return MatrixFreeProjector(layout, dtype)
    if kind == "matrix-free-2d":
        return MatrixFreeProjector(layout, dtype)
    if kind == "explicit":
        return ExplicitProjector(layout, dtype)
    raise ValueError(f"projector kind must be one of {', '.join(PROJECTOR_KINDS)}, got {kind!r}")
