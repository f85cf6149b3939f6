"""Compiled (numba) kernels of the 1-D (horizontal-parallax) projector.

When a light field has one view row and every image row ``k`` reads one and the same layer
row ``rho[k]`` on every layer (:func:`optimize.projectors.rowwise.decoupled_rows`), ``P`` splits into one
independent problem per image row: ray ``(0, j, k, l)`` reads layer ``n`` at row ``rho[k]``
(weight 1) and at the columns of the column table ``(j, n, l)``. These kernels work
one image row at a time, straight from the layer rows: no resampled view column is built, the
``N`` layer rows a ray row reads (a few tens of kB) stay in cache for all ``V`` views, and the
back projection writes only layer row ``rho[k]``, which no other image row touches, so image
rows run in parallel without scratch or races. The column tables are passed as one tuple
``cols = (i0, i1, w0, w1)``; the per-ray work of the fused pass is :func:`~.fused.fused_row`.
"""


from __future__ import annotations

import numpy as np
from numba import njit, prange

from optimize.projectors.kernels.fused import SART, fused_row, row_scratch
from optimize.projectors.kernels.separable import resample_columns, scatter_columns


@njit(cache=True, nogil=True, fastmath=True)
def _gather_row(alpha, y, j, cols, q):
    """``q[l, c] = Σ_n w0 · alpha[n, y, i0] + w1 · alpha[n, y, i1]`` (column tables of view ``j``)."""
    c_i0, c_i1, c_w0, c_w1 = cols
    q[:] = 0
    for n in range(alpha.shape[0]):
        resample_columns(alpha[n, y], c_i0[j, n], c_i1[j, n], c_w0[j, n], c_w1[j, n], q, True)


@njit(cache=True, nogil=True, fastmath=True)
def _scatter_row(res, y, j, cols, g):
    """The transpose of :func:`_gather_row`: ``g[n, y]`` += the ray row ``res`` (``(T, C)``)."""
    c_i0, c_i1, c_w0, c_w1 = cols
    for n in range(g.shape[0]):
        scatter_columns(res, c_i0[j, n], c_i1[j, n], c_w0[j, n], c_w1[j, n], g[n, y])


@njit(cache=True, parallel=True)
def forward_rows_kernel(alpha, rho, cols, out):
    """``out[0, j, k] = (P alpha)`` for every ray, in parallel over image rows ``k``."""
    v_count, s_count = out.shape[1], out.shape[2]
    for k in prange(s_count):
        for j in range(v_count):
            _gather_row(alpha, rho[k], j, cols, out[0, j, k])


@njit(cache=True, parallel=True)
def adjoint_rows_kernel(res, rho, cols, g):
    """``g = Pᵀ res``, in parallel over image rows (each owns layer row ``rho[k]``)."""
    g[:] = 0
    v_count, s_count = res.shape[1], res.shape[2]
    for k in prange(s_count):
        for j in range(v_count):
            _scatter_row(res[0, j, k], rho[k], j, cols, g)


@njit(cache=True, parallel=True)
def fused_pass_rows_kernel(alpha, target, linear, rho, cols, inv_rows, consts, kind, weighted,
                           bits_dtype, g, h, stats):
    """One fused pass (as :func:`.separable.fused_pass_kernel`), row by row.

    Per image row ``k`` and view ``j``: ``q = P alpha`` and the row body
    :func:`~.fused.fused_row`, its sums into ``stats[k]`` (SART: both, else the first), and the
    rows it leaves spread onto layer row ``rho[k]`` of ``g`` (and of ``h``, the curvature,
    unless it is empty: :func:`~.fused.absent`). ``inv_rows[j]`` holds ``1 / r`` (0 where ``r =
    0``) of the rays of view ``j`` of any image row, repeated per channel (``(V, T·C)``: row
    sums do not depend on the image row). ``bits_dtype`` is a zero-size integer array of the
    float's size (scratch type of :func:`~.fused.exp_neg`).
    """
    g[:] = 0
    curvature = h.shape[0] > 0
    if curvature:
        h[:] = 0
    v_count, s_count, t_count, chans = linear.shape[1], linear.shape[2], linear.shape[3], linear.shape[4]
    size = t_count * chans
    reduction, taylor, log_bits, series, amax = consts  # a parfor takes no nested tuple
    for k in prange(s_count):
        row_consts = (reduction, taylor, log_bits, series, amax)
        qf, e, _inv, tg, cf = row_scratch(size, g)
        q = qf.reshape((t_count, chans))
        cv = cf.reshape((t_count, chans))
        bits = np.empty(size, dtype=bits_dtype.dtype)
        sse = 0.0
        wres = 0.0
        y = rho[k]
        for j in range(v_count):
            _gather_row(alpha, y, j, cols, q)
            a, b = fused_row(kind, weighted, curvature, qf, inv_rows[j], linear, target, 0, j,
                             k, row_consts, e, tg, cf, bits)
            sse += a
            wres += b
            if curvature:
                _scatter_row(cv, y, j, cols, h)
            _scatter_row(q, y, j, cols, g)
        stats[k, 0] = sse
        if kind == SART:
            stats[k, 1] = wres
