"""The bilinear-in-transmittance solver model (a bench model, not log-linear).

The log-linear models interpolate the *absorbance*: ray ``r`` shows ``exp(−Σ_n W_n α_n)``. A
view pixel of the printed stack averages the *transmittance* of its rays over printed squares,
and the mean of constant squares over a footprint of one layer pixel is the linear
interpolation of the transmittance between pixel centres. This model interpolates the
transmittance bilinearly on every layer and multiplies the layers:

``e_r = Π_n f_{n,r}``,  ``f_n = 1 + W_n (t_n − 1)``,  ``t_min ≤ t ≤ 1``,

``W_n`` the bilinear weights of layer ``n`` (the per-axis tables of
:func:`optimize.rays.ray_layout`; a ray that misses the layer has ``f_n = 1``: clear). It is not
log-linear (``log e`` is no linear function of anything), so the projector framework does not
apply: :class:`BilinearTransmittanceModel` evaluates ``e``, the displayed error
``g = ½ ‖e − L‖²`` and its gradient

``∂g/∂t_n = W_nᵀ [(e − L) ⊙ e / f_n]``

``1 + W_n (t_n − 1)`` is one layer's part of the log-linear projector applied to ``t_n − 1``,
so the default evaluation (``kernels="separable"``) runs the matrix-free projector's compiled
kernels once per layer (a one-layer projector each: forward, then adjoint), with one compiled
element-wise pass over the rays between them (the product, the error, ``(e − L) e / f_n``);
``kernels="direct"`` is a single compiled pass that interpolates every ray's four taps per
layer directly (simple, about 8× slower: the reference). :meth:`~BilinearTransmittanceModel.matrices`
builds the explicit per-layer matrices ``W_n`` (``scipy.sparse``, for tests and small problems).

:func:`solve_bilinear_transmittance` minimises ``g`` under the bounds, after a short warm
start with the bilinear (absorbance) log-domain FISTA (the same rays): ``method="fista"``
(default) — projected FISTA with restart, preconditioned by the Gauss–Newton diagonal
majorizer ``D_m = W_mᵀ[(e/f_m) ⊙ Σ_n (e/f_n) r_n]`` (``r_n`` the ray's weight sum on layer
``n``), the counterpart of the transmittance solver's; ``method="lbfgsb"`` — scipy's L-BFGS-B
on scaled variables.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numba as nb
import numpy as np
from numba import njit, prange

from optimize.display import Display
from optimize.lightfield import ObliqueGeometry
from optimize.metrics import psnr_from_mse
from optimize.problem import prepare_problem
from optimize.projectors import LayoutShapes, MatrixFreeProjector, layout_column_sums
from optimize.rays import AxisTables, RayLayout, ray_layout
from optimize.solvers.base import Recorder, SolveResult, StopRules, relative_change
from optimize.solvers.fista import fista
from optimize.validation import require_int_at_least

if TYPE_CHECKING:  # scipy is imported where it is used (explicit matrices, L-BFGS-B)
    import scipy.sparse as sp

#: Methods of :func:`solve_bilinear_transmittance`.
METHODS = ("fista", "lbfgsb")


@njit(cache=True, parallel=True)
def _forward_kernel(t, ri0, ri1, rw0, rw1, ci0, ci1, cw0, cw1, out):
    """``out[i, j, k, l, c] = Π_n f_n`` (see the module docstring)."""
    u_count, n_layers, s_count = ri0.shape
    v_count, _n, t_count = ci0.shape
    chans = t.shape[3]
    one = t.dtype.type(1)
    for v in prange(u_count * v_count):
        i = v // v_count
        j = v % v_count
        for k in range(s_count):
            for l in range(t_count):
                for c in range(chans):
                    out[i, j, k, l, c] = one
                for n in range(n_layers):
                    wy0 = rw0[i, n, k]
                    wy1 = rw1[i, n, k]
                    wx0 = cw0[j, n, l]
                    wx1 = cw1[j, n, l]
                    if (wy0 + wy1) * (wx0 + wx1) == 0:
                        continue
                    y0 = ri0[i, n, k]
                    y1 = ri1[i, n, k]
                    x0 = ci0[j, n, l]
                    x1 = ci1[j, n, l]
                    for c in range(chans):
                        f = one + wy0 * (wx0 * (t[n, y0, x0, c] - one) + wx1 * (t[n, y0, x1, c] - one)) \
                            + wy1 * (wx0 * (t[n, y1, x0, c] - one) + wx1 * (t[n, y1, x1, c] - one))
                        out[i, j, k, l, c] *= f


@njit(cache=True, parallel=True)
def _gradient_kernel(t, lin, ri0, ri1, rw0, rw1, ci0, ci1, cw0, cw1, want_curvature,
                     grad_parts, curv_parts, sq_parts):
    """Per part ``p``: ``grad_parts[p] = Σ W_nᵀ [(e − L) ⊙ e / f_n]`` over its views (views
    ``v ≡ p mod parts``), ``sq_parts[p] = Σ (e − L)²`` and, if ``want_curvature``,
    ``curv_parts[p] = Σ W_mᵀ [(e/f_m) ⊙ Σ_n (e/f_n) r_n]``."""
    u_count, n_layers, s_count = ri0.shape
    v_count, _n, t_count = ci0.shape
    chans = t.shape[3]
    parts = grad_parts.shape[0]
    one = t.dtype.type(1)
    for p in prange(parts):
        g = grad_parts[p]
        h = curv_parts[p]
        g[:] = 0
        if want_curvature:
            h[:] = 0
        f = np.empty((n_layers, chans), dtype=t.dtype)
        hit = np.empty(n_layers, dtype=t.dtype)
        e = np.empty(chans, dtype=t.dtype)
        s = np.empty(chans, dtype=t.dtype)
        sq = 0.0
        for v in range(p, u_count * v_count, parts):
            i = v // v_count
            j = v % v_count
            for k in range(s_count):
                for l in range(t_count):
                    for c in range(chans):
                        e[c] = one
                        s[c] = 0
                    for n in range(n_layers):
                        wy0 = rw0[i, n, k]
                        wy1 = rw1[i, n, k]
                        wx0 = cw0[j, n, l]
                        wx1 = cw1[j, n, l]
                        hit[n] = (wy0 + wy1) * (wx0 + wx1)
                        if hit[n] == 0:
                            for c in range(chans):
                                f[n, c] = one
                            continue
                        y0 = ri0[i, n, k]
                        y1 = ri1[i, n, k]
                        x0 = ci0[j, n, l]
                        x1 = ci1[j, n, l]
                        for c in range(chans):
                            fv = one + wy0 * (wx0 * (t[n, y0, x0, c] - one)
                                              + wx1 * (t[n, y0, x1, c] - one)) \
                                + wy1 * (wx0 * (t[n, y1, x0, c] - one) + wx1 * (t[n, y1, x1, c] - one))
                            f[n, c] = fv
                            e[c] *= fv
                    for c in range(chans):
                        r = e[c] - lin[i, j, k, l, c]
                        sq += float(r) * float(r)
                    if want_curvature:
                        for n in range(n_layers):
                            if hit[n] != 0:
                                for c in range(chans):
                                    s[c] += e[c] / f[n, c] * hit[n]
                    for n in range(n_layers):
                        if hit[n] == 0:
                            continue
                        wy0 = rw0[i, n, k]
                        wy1 = rw1[i, n, k]
                        wx0 = cw0[j, n, l]
                        wx1 = cw1[j, n, l]
                        y0 = ri0[i, n, k]
                        y1 = ri1[i, n, k]
                        x0 = ci0[j, n, l]
                        x1 = ci1[j, n, l]
                        for c in range(chans):
                            de = e[c] / f[n, c]
                            d = (e[c] - lin[i, j, k, l, c]) * de
                            g[n, y0, x0, c] += d * (wy0 * wx0)
                            g[n, y0, x1, c] += d * (wy0 * wx1)
                            g[n, y1, x0, c] += d * (wy1 * wx0)
                            g[n, y1, x1, c] += d * (wy1 * wx1)
                            if want_curvature:
                                q = de * s[c]
                                h[n, y0, x0, c] += q * (wy0 * wx0)
                                h[n, y0, x1, c] += q * (wy0 * wx1)
                                h[n, y1, x0, c] += q * (wy1 * wx0)
                                h[n, y1, x1, c] += q * (wy1 * wx1)
        sq_parts[p] = sq


@njit(cache=True, parallel=True, fastmath=True)
def _combine_kernel(q, lin, rs, chans, want_curvature, curv):
    """Between the per-layer projections: ``f_n = 1 + q_n``, ``e = Π f_n``; overwrites ``q_n``
    with ``(e − L) e / f_n`` and, if ``want_curvature``, writes ``curv_n = (e / f_n) Σ_m (e /
    f_m) r_m``; returns ``Σ (e − L)²``. ``q`` and ``curv`` are ``(N, M)``, ``lin`` ``(M,)``,
    ``rs`` ``(N, M / chans)`` (flat rays × channels). Blocks of ``M`` run in parallel; within a
    block every loop runs over contiguous values (vectorised)."""
    n_layers, size = q.shape
    one = q.dtype.type(1)
    block = 4096
    blocks = (size + block - 1) // block
    partial = np.zeros(blocks, dtype=np.float64)
    for b in prange(blocks):
        lo = b * block
        hi = min(size, lo + block)
        width = hi - lo
        e = np.empty(width, dtype=q.dtype)
        r = np.empty(width, dtype=q.dtype)
        s = np.zeros(width, dtype=q.dtype)
        for m in range(width):
            e[m] = one + q[0, lo + m]
        for n in range(1, n_layers):
            for m in range(width):
                e[m] *= one + q[n, lo + m]
        acc = 0.0
        for m in range(width):
            r[m] = e[m] - lin[lo + m]
            acc += float(r[m]) * float(r[m])
        partial[b] = acc
        if want_curvature:
            for n in range(n_layers):
                for m in range(width):
                    s[m] += e[m] / (one + q[n, lo + m]) * rs[n, (lo + m) // chans]
            for n in range(n_layers):
                for m in range(width):
                    curv[n, lo + m] = e[m] / (one + q[n, lo + m]) * s[m]
        for n in range(n_layers):
            for m in range(width):
                q[n, lo + m] = r[m] * e[m] / (one + q[n, lo + m])  # (e − L) e / f_n
    return partial.sum()


def layer_projectors(layout: RayLayout, dtype: type | np.dtype = np.float32) -> list:
    """One matrix-free projector per layer of ``layout`` (its tables' slice ``n``, on a
    one-layer display): ``P_n``, with ``P = Σ_n P_n`` the log-linear projector of ``layout``."""
    d = layout.display
    out = []
    for n in range(d.layers):
        one = Display(layers=1, rows=d.rows, cols=d.cols, height_mm=d.height_mm,
                      width_mm=d.width_mm, thickness_mm=d.thickness_mm,
                      min_transmission=d.min_transmission, depths_mm=(float(d.resolved_depths_mm[n]),))
        rows = AxisTables(*(np.ascontiguousarray(a[:, n:n + 1]) for a in
                            (layout.rows.i0, layout.rows.i1, layout.rows.w0, layout.rows.w1)))
        cols = AxisTables(*(np.ascontiguousarray(a[:, n:n + 1]) for a in
                            (layout.cols.i0, layout.cols.i1, layout.cols.w0, layout.cols.w1)))
        out.append(MatrixFreeProjector(replace(layout, display=one, rows=rows, cols=cols),
                                       dtype))
    return out


class BilinearTransmittanceModel(LayoutShapes):
    """``e = Π_n (1 + W_n (t_n − 1))`` over the rays of ``layout`` (see the module docstring).

    Parameters
    ----------
    layout
        Rays and display with **bilinear** tables (:func:`optimize.rays.ray_layout`); other
        tables are accepted (nearest gives the nearest model, box the box-in-transmittance one).
    dtype
        ``float32`` (default) or ``float64`` of the kernels.
    parts
        Gradient accumulators of the direct kernel (one per thread by default).
    kernels
        ``"separable"`` (default: the projector's kernels per layer) or ``"direct"``.
    """

    def __init__(self, layout: RayLayout, dtype: type | np.dtype = np.float32, parts: int | None = None,
                 kernels: str = "separable"):
        if kernels not in ("separable", "direct"):
            raise ValueError(f"kernels must be 'separable' or 'direct', got {kernels!r}")
        self.kernels = kernels
        self.layout = layout
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype}")
        cast = self.dtype.type
        r, c = layout.rows, layout.cols
        self._rows = (r.i0, r.i1, r.w0.astype(cast), r.w1.astype(cast))
        self._cols = (c.i0, c.i1, c.w0.astype(cast), c.w1.astype(cast))
        self.parts = int(parts or nb.get_num_threads())
        require_int_at_least("parts", self.parts, 1)
        self._layers = layer_projectors(layout, self.dtype) if kernels == "separable" else None
        self._row_sums: np.ndarray | None = None

    def _check_layers(self, t: np.ndarray) -> np.ndarray:
        a = np.asarray(t)
        if a.ndim != 4 or a.shape[:3] != self.layer_shape:
            raise ValueError(f"transmittance must have shape {(*self.layer_shape, 'C')}, got {a.shape}")
        return np.ascontiguousarray(a, dtype=self.dtype)

    def forward(self, transmittance: np.ndarray) -> np.ndarray:
        """``e`` of every ray, ``(U, V, S, T, C)`` in the model's dtype."""
        t = self._check_layers(transmittance)
        if self._layers is not None:
            e = np.ones((*self.ray_shape, t.shape[3]), dtype=self.dtype)
            for n, proj in enumerate(self._layers):
                q = proj.forward(t[n:n + 1] - self.dtype.type(1))
                q += self.dtype.type(1)
                e *= q
            return e
        out = np.empty((*self.ray_shape, t.shape[3]), dtype=self.dtype)
        _forward_kernel(t, *self._rows, *self._cols, out)
        return out

    def gradient(self, transmittance: np.ndarray, linear: np.ndarray, curvature: bool = False
                 ) -> tuple[float, np.ndarray, np.ndarray | None]:
        """``(Σ (e − L)², ∇_t ½ Σ (e − L)², D or None)`` with ``D`` the Gauss–Newton diagonal
        majorizer (module docstring); arrays ``(N, H, W, C)``."""
        t = self._check_layers(transmittance)
        lin = np.ascontiguousarray(linear, dtype=self.dtype)
        if lin.shape != (*self.ray_shape, t.shape[3]):
            raise ValueError(f"light field must have shape {(*self.ray_shape, t.shape[3])}, "
                             f"got {lin.shape}")
        if self._layers is not None:
            return self._separable_gradient(t, lin, curvature)
        shape = (self.parts, *t.shape)
        grads = np.empty(shape, dtype=self.dtype)
        curvs = np.empty(shape if curvature else (1, 1, 1, 1, 1), dtype=self.dtype)
        sq = np.zeros(self.parts, dtype=np.float64)
        _gradient_kernel(t, lin, *self._rows, *self._cols, bool(curvature), grads, curvs, sq)
        grad = grads.sum(axis=0, dtype=self.dtype)
        curv = curvs.sum(axis=0, dtype=self.dtype) if curvature else None
        return float(sq.sum()), grad, curv

    def _separable_gradient(self, t: np.ndarray, lin: np.ndarray, curvature: bool
                            ) -> tuple[float, np.ndarray, np.ndarray | None]:
        """:meth:`gradient` with the per-layer projectors (see the module docstring)."""
        layers = self._layers
        if layers is None:
            raise RuntimeError("the separable gradient needs the per-layer projectors "
                               "(kernels='separable')")
        chans = t.shape[3]
        n_layers = t.shape[0]
        one = self.dtype.type(1)
        q = np.empty((n_layers, *self.ray_shape, chans), dtype=self.dtype)
        for n, proj in enumerate(layers):
            q[n] = proj.forward(t[n:n + 1] - one)
        if self._row_sums is None:
            self._row_sums = np.stack([p.row_sums() for p in layers])
        curv_rays = np.empty_like(q) if curvature else np.empty((1, 1), dtype=self.dtype)
        flat = q.reshape(n_layers, -1)
        sq = _combine_kernel(flat, lin.reshape(-1), self._row_sums.reshape(n_layers, -1), chans,
                             bool(curvature), curv_rays.reshape(n_layers, -1) if curvature
                             else curv_rays)
        grad = np.empty(t.shape, dtype=self.dtype)
        curv = np.empty(t.shape, dtype=self.dtype) if curvature else None
        for n, proj in enumerate(layers):
            grad[n] = proj.adjoint(q[n])[0]
            if curv is not None:
                curv[n] = proj.adjoint(curv_rays[n])[0]
        return float(sq), grad, curv

    def matrices(self) -> list[sp.csr_matrix]:
        """The explicit ``W_n`` per layer: CSR ``(rays, H·W)`` float64, row ``((i·V + j)·S + k)·T + l``."""
        import scipy.sparse as sp


        u_count, v_count = self.layout.views
        s_count, t_count = self.layout.resolution
        n_layers, height, width = self.layer_shape
        r, c = self.layout.rows, self.layout.cols
        out = []
        ii, jj, kk, ll = np.meshgrid(np.arange(u_count), np.arange(v_count), np.arange(s_count),
                                     np.arange(t_count), indexing="ij")
        row = (((ii * v_count + jj) * s_count + kk) * t_count + ll).ravel()
        n_rays = row.size
        for n in range(n_layers):
            rows_idx, cols_idx, vals = [], [], []
            for ry, wy in ((r.i0, r.w0), (r.i1, r.w1)):
                for cx, wx in ((c.i0, c.w0), (c.i1, c.w1)):
                    y = ry[ii, n, kk].ravel()
                    x = cx[jj, n, ll].ravel()
                    w = (wy[ii, n, kk].astype(np.float64) * wx[jj, n, ll]).ravel()
                    keep = w > 0
                    rows_idx.append(row[keep])
                    cols_idx.append((y * width + x)[keep])
                    vals.append(w[keep])
            m = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows_idx),
                                                      np.concatenate(cols_idx))),
                              shape=(n_rays, height * width)).tocsr()
            m.sum_duplicates()
            out.append(m)
        return out

    def column_sums(self) -> np.ndarray:
        """``Σ_rays W_n`` per layer pixel, ``(N, H, W)`` float64 (0 where no ray reaches)."""
        return layout_column_sums(self.layout)


def explicit_forward(matrices: list[sp.csr_matrix], transmittance: np.ndarray,
                     ray_shape: tuple[int, int, int, int]) -> np.ndarray:
    """``e = Π_n (1 + W_n (t_n − 1))`` from explicit matrices (float64; reference for tests)."""
    t = np.asarray(transmittance, dtype=np.float64)
    chans = t.shape[3]
    e = np.ones((matrices[0].shape[0], chans))
    for n, w in enumerate(matrices):
        e *= 1.0 + w @ (t[n].reshape(-1, chans) - 1.0)
    return e.reshape(*ray_shape, chans)


def solve_bilinear_transmittance(layout: RayLayout, light_field: np.ndarray, *,
                                 rules: StopRules | None = None, method: str = "fista",
                                 warm_start: int = 3, step: float = 1.0, memory: int = 10,
                                 dtype: type | np.dtype = np.float32, callback=None) -> SolveResult:
    """Minimise ``½ ‖e − L‖²`` of :class:`BilinearTransmittanceModel` under ``t_min ≤ t ≤ 1``.

    Parameters
    ----------
    layout
        Rays and display, bilinear tables (:func:`optimize.rays.ray_layout`, paraxial).
    light_field
        ``(U, V, S, T, C)`` target, linear.
    rules
        Stopping rules (default 50 iterations, counting the warm start; a time budget counts
        the warm start too).
    method
        ``"fista"`` (default) or ``"lbfgsb"`` (module docstring).
    warm_start
        Iterations of log-domain FISTA on the bilinear (absorbance) projector of the same
        rays first (≥ 0), recorded in the history with their own (log-linear) error.
    step
        FISTA step relative to the majorizer, in (0, 2).
    memory
        L-BFGS-B corrections kept.
    dtype
        Of the FISTA kernels (L-BFGS-B runs float64).
    callback
        Receives each :class:`~optimize.solvers.base.Step` (``alpha = −log t``); ``True`` stops.

    Returns
    -------
    SolveResult
        History: the displayed error of this model (the warm start's entries: of the bilinear
        absorbance model).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if not 0 < step < 2:
        raise ValueError(f"step must lie in (0, 2), got {step!r}")
    require_int_at_least("warm_start", warm_start, 0)
    rules = rules or StopRules()
    lin = np.asarray(light_field)
    display = layout.display
    t_min = display.min_transmission
    values = lin.size

    def error(sq: float) -> tuple[float, float]:
        return math.sqrt(sq / values), psnr_from_mse(sq / values)

    # set-up (not timed): the warm start's projector and problem, the model and its kernels
    proj = MatrixFreeProjector(layout, np.float32)
    problem = prepare_problem(proj, lin)
    model = BilinearTransmittanceModel(layout, dtype if method == "fista" else np.float64)
    column_sums = model.column_sums()[..., None]
    warm_up_model(model.dtype)
    rec = Recorder(rules, callback)
    state = {"stopped": False}

    # 1. warm start: log-domain FISTA with the bilinear absorbance weights of the same rays

    def warm_step(s) -> bool | None:
        seconds = rec.elapsed() if s.iteration > 0 else 0.0
        if rec.record(s.iteration, seconds, s.rmse, s.psnr_db, s.alpha):
            state["stopped"] = True
            return True
        return None

    warm = fista(problem, rules=StopRules(iterations=warm_start), callback=warm_step)
    done = warm.final.iteration
    t = np.exp(-warm.absorbance.astype(np.float64))
    reached = (problem.inverse_column_sums > 0)  # (N, H, W, 1)
    t = np.where(reached, np.clip(t, t_min, 1.0), 1.0)
    desc = {"name": "bilinear-transmittance", "method": method, "warm_start": warm_start}

    def result(t_final: np.ndarray, **info) -> SolveResult:
        tf = np.clip(t_final, t_min, 1.0).astype(np.float32)
        return SolveResult(tf, -np.log(tf), rec.history, rec.stopped_by, desc,
                           {"unreached_pixels": problem.unreached_pixels, **info})

    if state["stopped"]:
        return result(t)
    if method == "fista":
        return _fista(model, column_sums, lin, t, reached, rec, done, step, error, result)
    return _lbfgsb(model, column_sums, lin, t, reached, rec, done, memory, error, result)


def warm_up_model(dtype: type | np.dtype) -> None:
    """Compile the model's kernels for ``dtype`` (once per process; a tiny oblique problem)."""
    key = np.dtype(dtype)
    if key in _WARMED:
        return
    _WARMED.add(key)
    display = Display(layers=2, rows=4, cols=4, height_mm=4.0, width_mm=4.0, thickness_mm=1.0)
    model = BilinearTransmittanceModel(ray_layout(ObliqueGeometry(2.0, 2.0), display, (2, 2),
                                                  (4, 4)), key)
    t = np.full((2, 4, 4, 1), 0.5, dtype=key)
    model.forward(t)
    model.gradient(t, np.full((2, 2, 4, 4, 1), 0.5, dtype=key), curvature=True)


_WARMED: set[np.dtype] = set()


def _fista(model, column_sums, lin, t0, reached, rec, done, step, error, result) -> SolveResult:
    """Projected FISTA with restart on ``t``, step ``step / D`` (Gauss–Newton majorizer)."""
    dt = model.dtype
    t_min = dt.type(model.layout.display.min_transmission)
    floor = (1e-3 * column_sums).astype(dt)
    mask = np.broadcast_to(reached, t0.shape)
    x = t0.astype(dt)
    y = x.copy()
    sq, grad, curv = model.gradient(y, lin, curvature=True)
    scale = np.zeros(x.shape, dtype=dt)

    def steps(curvature: np.ndarray, s: float) -> None:
        np.divide(dt.type(s), np.maximum(curvature, floor), out=scale, where=mask)

    steps(curv, step)
    momentum = 1.0
    previous = sq
    iteration = done
    restarts: list[int] = []
    while True:
        x_new = np.clip(y - scale * grad, t_min, 1.0)
        x_new[~mask] = 1.0
        if float(np.vdot(y - x_new, x_new - x)) > 0:  # gradient restart
            momentum = 1.0
            restarts.append(iteration)
        nxt = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * momentum * momentum))
        beta = (momentum - 1.0) / nxt
        momentum = nxt
        y_prev = y
        y = np.clip(x_new + dt.type(beta) * (x_new - x), t_min, 1.0)
        y[~mask] = 1.0
        x = x_new
        iteration += 1
        seconds = rec.elapsed()
        sq, grad, _ = model.gradient(y, lin)
        rmse, psnr_db = error(sq)
        change = relative_change(y, y_prev) if rec.rules.tolerance is not None else None
        if rec.record(iteration, seconds, rmse, psnr_db, -np.log(y), change):
            break
        if sq > previous * (1.0 + 1e-5):
            momentum = 1.0
            restarts.append(iteration)
        previous = sq
    return result(y, restarts=restarts)


def _lbfgsb(model, column_sums, lin, t0, reached, rec, done, memory, error, result) -> SolveResult:
    """scipy L-BFGS-B on ``x = t / d``, ``d = √(1 / column sums)`` (float64)."""
    from scipy.optimize import minimize


    t_min = model.layout.display.min_transmission
    cs = np.broadcast_to(column_sums, t0.shape)
    mask = np.broadcast_to(reached, t0.shape)
    d = np.where(mask, 1.0 / np.sqrt(np.where(mask, cs, 1.0)), 1.0)
    lo = np.where(mask, t_min, 1.0) / d
    hi = 1.0 / d
    shape = t0.shape
    state = {"iteration": done, "t": t0, "stopped": False}

    def fun(xv: np.ndarray) -> tuple[float, np.ndarray]:
        t = xv.reshape(shape) * d
        sq, grad, _ = model.gradient(t, lin)
        return 0.5 * sq, (grad * d).ravel()

    def on_iteration(intermediate_result) -> None:
        t = intermediate_result.x.reshape(shape) * d
        state["iteration"] += 1
        change = relative_change(t, state["t"])
        state["t"] = t
        rmse, psnr_db = error(2.0 * float(intermediate_result.fun))
        if rec.record(state["iteration"], rec.elapsed(), rmse, psnr_db,
                      -np.log(np.clip(t, t_min, 1.0)), change):
            state["stopped"] = True
            raise StopIteration

    remaining = max(rec.rules.iterations - done, 1)
    bounds = np.stack([lo.ravel(), hi.ravel()], axis=1)
    res = minimize(fun, (t0 / d).ravel(), jac=True, method="L-BFGS-B", bounds=bounds,
                   callback=on_iteration,
                   options={"maxiter": remaining + 1, "maxcor": memory, "ftol": 1e-15,
                            "gtol": 0.0, "maxls": 30, "maxfun": 10 * remaining + 20})
    info = {}
    if not state["stopped"]:
        rec.stopped_by = "converged"
        info["message"] = str(res.message)
    return result(state["t"], **info)
