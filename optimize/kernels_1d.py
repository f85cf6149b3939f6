"""Compiled (numba) kernels of the 1-D (horizontal-parallax) projector.

When a light field has one view row and every image row ``k`` reads one and the same layer
row ``rho[k]`` on every layer (:func:`optimize.rays.decoupled_rows`), ``P`` splits into one
independent problem per image row: ray ``(0, j, k, l)`` reads layer ``n`` at row ``rho[k]``
(weight ``wy[n, k]``) and at the columns of the column table ``(j, n, l)``. These kernels work
one image row at a time, straight from the layer rows: no resampled view column is built, the
``N`` layer rows a ray row reads (a few tens of kB) stay in cache for all ``V`` views, and the
back projection writes only layer row ``rho[k]``, which no other image row touches, so image
rows run in parallel without scratch or races.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from optimize.kernels import _squared_error, _weighted_residual, exp_neg, log_target


@njit(cache=True, nogil=True, fastmath=True)
def _gather_row(alpha, y, k, wy, j, c_i0, c_i1, c_w0, c_w1, q):
    """``q[l, c] = Σ_n wy[n, k] · (w0 · alpha[n, y, i0] + w1 · alpha[n, y, i1])`` (view ``j``)."""
    t_count, chans = q.shape
    q[:] = 0
    for n in range(alpha.shape[0]):
        s = wy[n, k]
        src = alpha[n, y]
        i0 = c_i0[j, n]
        i1 = c_i1[j, n]
        w0 = c_w0[j, n]
        w1 = c_w1[j, n]
        if chans == 3:
            for l in range(t_count):
                wa = s * w0[l]
                wb = s * w1[l]
                x0 = i0[l]
                x1 = i1[l]
                q[l, 0] += wa * src[x0, 0] + wb * src[x1, 0]
                q[l, 1] += wa * src[x0, 1] + wb * src[x1, 1]
                q[l, 2] += wa * src[x0, 2] + wb * src[x1, 2]
        else:
            for l in range(t_count):
                wa = s * w0[l]
                wb = s * w1[l]
                for c in range(chans):
                    q[l, c] += wa * src[i0[l], c] + wb * src[i1[l], c]


@njit(cache=True, nogil=True, fastmath=True)
def _scatter_row(res, y, k, wy, j, c_i0, c_i1, c_w0, c_w1, g):
    """The transpose of :func:`_gather_row`: ``g[n, y]`` += the ray row ``res`` (``(T, C)``)."""
    t_count, chans = res.shape
    for n in range(g.shape[0]):
        s = wy[n, k]
        dst = g[n, y]
        i0 = c_i0[j, n]
        i1 = c_i1[j, n]
        w0 = c_w0[j, n]
        w1 = c_w1[j, n]
        if chans == 3:
            for l in range(t_count):
                wa = s * w0[l]
                wb = s * w1[l]
                x0 = i0[l]
                x1 = i1[l]
                v0 = res[l, 0]
                v1 = res[l, 1]
                v2 = res[l, 2]
                dst[x0, 0] += wa * v0
                dst[x0, 1] += wa * v1
                dst[x0, 2] += wa * v2
                dst[x1, 0] += wb * v0
                dst[x1, 1] += wb * v1
                dst[x1, 2] += wb * v2
        else:
            for l in range(t_count):
                wa = s * w0[l]
                wb = s * w1[l]
                for c in range(chans):
                    dst[i0[l], c] += wa * res[l, c]
                    dst[i1[l], c] += wb * res[l, c]


@njit(cache=True, nogil=True, fastmath=True)
def _inverse_row_sums(k, wy, j, c_w0, c_w1, rsum, inv):
    """``inv[l·C + c] = 1 / r`` for the rays ``(0, j, k, l)`` with row sum ``r > 0``, else 0."""
    n_layers, t_count = c_w0.shape[1], c_w0.shape[2]
    rsum[:] = 0
    for n in range(n_layers):
        s = wy[n, k]
        for l in range(t_count):
            rsum[l] += s * (c_w0[j, n, l] + c_w1[j, n, l])
    one = rsum.dtype.type(1)
    zero = rsum.dtype.type(0)
    chans = inv.size // t_count
    for l in range(t_count):
        r = rsum[l]
        v = one / r if r > 0 else zero
        for c in range(chans):
            inv[l * chans + c] = v


@njit(cache=True, parallel=True)
def forward_rows_kernel(alpha, rho, wy, c_i0, c_i1, c_w0, c_w1, out):
    """``out[0, j, k] = (P alpha)`` for every ray, in parallel over image rows ``k``."""
    v_count, s_count = out.shape[1], out.shape[2]
    for k in prange(s_count):
        for j in range(v_count):
            _gather_row(alpha, rho[k], k, wy, j, c_i0, c_i1, c_w0, c_w1, out[0, j, k])


@njit(cache=True, parallel=True)
def adjoint_rows_kernel(res, rho, wy, c_i0, c_i1, c_w0, c_w1, g):
    """``g = Pᵀ res``, in parallel over image rows (each owns layer row ``rho[k]``)."""
    g[:] = 0
    v_count, s_count = res.shape[1], res.shape[2]
    for k in prange(s_count):
        for j in range(v_count):
            _scatter_row(res[0, j, k], rho[k], k, wy, j, c_i0, c_i1, c_w0, c_w1, g)


@njit(cache=True, parallel=True)
def sart_pass_rows_kernel(alpha, target, linear, rho, wy, c_i0, c_i1, c_w0, c_w1, reduction,
                          taylor, log_bits, series, amax, bits_dtype, g, stats):
    """One fused SART pass (as :func:`optimize.kernels.sart_pass_kernel`), row by row.

    Per image row ``k`` and view ``j``: ``q = P alpha``, ``e = exp(−q)``, the squared error
    ``Σ (e − linear)²`` (``stats[k, 0]``), the weighted residual ``Σ (target − q)² / r``
    (``stats[k, 1]``) and ``(target − q) / r`` spread onto layer row ``rho[k]`` of ``g``.
    ``target`` ``None`` derives each ray's target from ``linear`` (:func:`log_target`).
    ``bits_dtype`` is a zero-size integer array of the float's size (scratch type of
    :func:`exp_neg`).
    """
    g[:] = 0
    v_count, s_count, t_count, chans = linear.shape[1], linear.shape[2], linear.shape[3], linear.shape[4]
    size = t_count * chans
    for k in prange(s_count):
        q = np.empty((t_count, chans), dtype=g.dtype)
        qf = q.reshape(size)
        e = np.empty(size, dtype=g.dtype)
        inv = np.empty(size, dtype=g.dtype)
        tg = np.empty(size, dtype=g.dtype)
        rsum = np.empty(t_count, dtype=g.dtype)
        bits = np.empty(size, dtype=bits_dtype.dtype)
        sse = 0.0
        wres = 0.0
        y = rho[k]
        for j in range(v_count):
            _gather_row(alpha, y, k, wy, j, c_i0, c_i1, c_w0, c_w1, q)
            exp_neg(qf, reduction, taylor, e, bits)
            lin = linear[0, j, k].reshape(size)
            sse += _squared_error(e, lin)
            _inverse_row_sums(k, wy, j, c_w0, c_w1, rsum, inv)
            if target is None:
                log_target(lin, inv, amax, log_bits, series, tg, bits)
                wres += _weighted_residual(qf, tg, inv)
            else:
                wres += _weighted_residual(qf, target[0, j, k].reshape(size), inv)
            _scatter_row(q, y, k, wy, j, c_i0, c_i1, c_w0, c_w1, g)
        stats[k, 0] = sse
        stats[k, 1] = wres

