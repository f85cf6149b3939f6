"""Compiled (numba) kernels of the matrix-free projector.

All three kernels walk the rays in the same order: for every (view row ``i``, image row ``k``)
they first interpolate the layer rows that this image row reads (``yrow``, shared by all
view columns of the row), then gather, for each view column ``j``, along the column tables.
The back projection mirrors it: scatter along the columns into ``trow``, then spread
``trow`` onto the layer rows. Work is split into ``chunks`` contiguous ranges of
``(i, k)``; each chunk owns its accumulator, so no two threads ever write the same memory.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba import njit, prange


@njit(cache=True, nogil=True, fastmath=True)
def _row_interpolate(alpha, i, k, r_i0, r_i1, r_w0, r_w1, yrow, active):
    n_layers, _h, width, chans = alpha.shape
    size = width * chans
    for n in range(n_layers):
        wa = r_w0[i, n, k]
        wb = r_w1[i, n, k]
        if wa + wb > 0:
            active[n] = True
            a0 = alpha[n, r_i0[i, n, k]].reshape(size)
            a1 = alpha[n, r_i1[i, n, k]].reshape(size)
            yr = yrow[n].reshape(size)
            for m in range(size):
                yr[m] = wa * a0[m] + wb * a1[m]
        else:
            active[n] = False


@njit(cache=True, nogil=True, fastmath=True)
def _gather_view(yrow, active, j, c_i0, c_i1, c_w0, c_w1, q, rs):
    """``q[l, c] = Σ_n interpolated layer value``; ``rs[l]`` = layers hit (row sum)."""
    n_layers = yrow.shape[0]
    t_count, chans = q.shape
    q[:, :] = 0
    rs[:] = 0
    for n in range(n_layers):
        if not active[n]:
            continue
        yr = yrow[n]
        i0 = c_i0[j, n]
        i1 = c_i1[j, n]
        w0 = c_w0[j, n]
        w1 = c_w1[j, n]
        if chans == 3:
            for l in range(t_count):
                wa = w0[l]
                wb = w1[l]
                rs[l] += wa + wb
                x0 = i0[l]
                x1 = i1[l]
                q[l, 0] += wa * yr[x0, 0] + wb * yr[x1, 0]
                q[l, 1] += wa * yr[x0, 1] + wb * yr[x1, 1]
                q[l, 2] += wa * yr[x0, 2] + wb * yr[x1, 2]
        else:
            for l in range(t_count):
                wa = w0[l]
                wb = w1[l]
                rs[l] += wa + wb
                x0 = i0[l]
                x1 = i1[l]
                for c in range(chans):
                    q[l, c] += wa * yr[x0, c] + wb * yr[x1, c]


@njit(cache=True, nogil=True, fastmath=True)
def _scatter_view(res, active, j, c_i0, c_i1, c_w0, c_w1, trow):
    n_layers = trow.shape[0]
    t_count, chans = res.shape
    for n in range(n_layers):
        if not active[n]:
            continue
        tr = trow[n]
        i0 = c_i0[j, n]
        i1 = c_i1[j, n]
        w0 = c_w0[j, n]
        w1 = c_w1[j, n]
        if chans == 3:
            for l in range(t_count):
                wa = w0[l]
                wb = w1[l]
                x0 = i0[l]
                x1 = i1[l]
                v0 = res[l, 0]
                v1 = res[l, 1]
                v2 = res[l, 2]
                tr[x0, 0] += wa * v0
                tr[x0, 1] += wa * v1
                tr[x0, 2] += wa * v2
                tr[x1, 0] += wb * v0
                tr[x1, 1] += wb * v1
                tr[x1, 2] += wb * v2
        else:
            for l in range(t_count):
                wa = w0[l]
                wb = w1[l]
                x0 = i0[l]
                x1 = i1[l]
                for c in range(chans):
                    v = res[l, c]
                    tr[x0, c] += wa * v
                    tr[x1, c] += wb * v


@njit(cache=True, nogil=True, fastmath=True)
def _spread_rows(trow, active, i, k, r_i0, r_i1, r_w0, r_w1, g):
    n_layers, width, chans = trow.shape
    size = width * chans
    for n in range(n_layers):
        if not active[n]:
            continue
        wa = r_w0[i, n, k]
        wb = r_w1[i, n, k]
        g0 = g[n, r_i0[i, n, k]].reshape(size)
        g1 = g[n, r_i1[i, n, k]].reshape(size)
        tr = trow[n].reshape(size)
        for m in range(size):
            g0[m] += wa * tr[m]
        for m in range(size):
            g1[m] += wb * tr[m]
        tr[:] = 0

#: ``exp(-q)`` by table and polynomial: ``q`` in ``[EXP_LOW, EXP_HIGH]`` is split as
#: ``q = EXP_LOW + m / EXP_STEPS + r`` with ``0 ≤ r < 1 / EXP_STEPS``; ``exp(-q) = table[m] · p(r)``
#: with a degree-5 Taylor polynomial (relative error < 1e-9, below float32 rounding). Unlike
#: ``np.exp`` inside a numba loop this vectorises, which makes the per-iteration linear-domain
#: error nearly free.
EXP_LOW = -16.0
EXP_HIGH = 87.0
EXP_STEPS = 16


def exp_table(dtype: type) -> np.ndarray:
    """Table ``exp(-(EXP_LOW + m / EXP_STEPS))`` for ``m = 0 … M`` in ``dtype``."""
    m = np.arange(int((EXP_HIGH - EXP_LOW) * EXP_STEPS) + 2, dtype=np.float64)
    return np.exp(-(EXP_LOW + m / EXP_STEPS)).astype(dtype)


@njit(cache=True, nogil=True, fastmath=True)
def exp_neg(q, table, out):
    """``out = exp(-q)`` elementwise for 1-D ``q`` (clamped to the table's range)."""
    one = table[0] - table[0] + 1
    lo = one * EXP_LOW
    hi = one * EXP_HIGH
    steps = one * EXP_STEPS
    inv = one / steps
    c2 = one / 2
    c3 = one / 6
    c4 = one / 24
    c5 = one / 120
    for m in range(q.size):
        x = min(max(q[m], lo), hi) - lo
        idx = np.int32(x * steps)
        r = x - idx * inv
        p = one - r * (one - r * (c2 - r * (c3 - r * (c4 - r * c5))))
        out[m] = table[idx] * p


@njit(cache=True, nogil=True, fastmath=True)
def _squared_error_row(q, ln, table, qflat, eflat):
    """``Σ (exp(−q) − ln)²`` over one row of rays (float32 partial sum, returned as float)."""
    exp_neg(qflat, table, eflat)
    lf = ln.reshape(eflat.size)
    acc = eflat[0] - eflat[0]
    for m in range(eflat.size):
        e = eflat[m] - lf[m]
        acc += e * e
    return acc


@njit(cache=True, nogil=True)
def _weighted_residual_row(q, tg, rs):
    """Replace ``q`` by ``(tg − q) / r`` (0 where ``r = 0``); return ``Σ (tg − q)² / r``."""
    t_count, chans = q.shape
    acc = 0.0
    for l in range(t_count):
        r = rs[l]
        if r > 0:
            inv = 1 / r
            for c in range(chans):
                d = tg[l, c] - q[l, c]
                acc += d * d * inv
                q[l, c] = d * inv
        else:
            for c in range(chans):
                q[l, c] = 0
    return acc


@njit(cache=True, parallel=True)
def forward_kernel(alpha, r_i0, r_i1, r_w0, r_w1, c_i0, c_i1, c_w0, c_w1, out):
    """``out[i, j, k, l, c] = Σ_n P · alpha`` for every ray (the log-domain forward projection)."""
    n_layers, _h, width, chans = alpha.shape
    u_count, v_count, s_count, t_count, _c = out.shape
    for kk in prange(u_count * s_count):
        i = kk // s_count
        k = kk - i * s_count
        yrow = np.zeros((n_layers, width, chans), dtype=alpha.dtype)
        active = np.zeros(n_layers, dtype=np.bool_)
        rs = np.zeros(t_count, dtype=alpha.dtype)
        _row_interpolate(alpha, i, k, r_i0, r_i1, r_w0, r_w1, yrow, active)
        for j in range(v_count):
            _gather_view(yrow, active, j, c_i0, c_i1, c_w0, c_w1, out[i, j, k], rs)


@njit(cache=True, parallel=True)
def adjoint_kernel(res, r_i0, r_i1, r_w0, r_w1, c_i0, c_i1, c_w0, c_w1, gacc):
    """Back projection ``Pᵀ res`` into per-chunk accumulators ``gacc[chunk]`` (summed by caller)."""
    chunks, n_layers, _h, width, chans = gacc.shape
    u_count, v_count, s_count, _t, _c = res.shape
    total = u_count * s_count
    for ch in prange(chunks):
        g = gacc[ch]
        g[:] = 0
        trow = np.zeros((n_layers, width, chans), dtype=gacc.dtype)
        active = np.zeros(n_layers, dtype=np.bool_)
        for kk in range(ch * total // chunks, (ch + 1) * total // chunks):
            i = kk // s_count
            k = kk - i * s_count
            for n in range(n_layers):
                active[n] = (r_w0[i, n, k] + r_w1[i, n, k]) > 0
            for j in range(v_count):
                _scatter_view(res[i, j, k], active, j, c_i0, c_i1, c_w0, c_w1, trow)
            _spread_rows(trow, active, i, k, r_i0, r_i1, r_w0, r_w1, g)


@njit(cache=True, parallel=True)
def sart_pass_kernel(alpha, target, linear, r_i0, r_i1, r_w0, r_w1, c_i0, c_i1, c_w0, c_w1,
                     exp_table, gacc, stats):
    """One fused SART pass over all rays.

    For the current absorbance ``alpha`` computes ``q = P alpha`` ray by ray, the linear-domain
    squared error ``Σ (exp(−q) − linear)²`` (``stats[ch, 0]``), the weighted residual
    ``Σ (target − q)² / r`` over rays that hit a layer (``stats[ch, 1]``), and the back
    projection ``Pᵀ R (target − q)`` into ``gacc[ch]``.
    """
    chunks, n_layers, _h, width, chans = gacc.shape
    u_count, v_count, s_count, t_count, _c = target.shape
    total = u_count * s_count
    for ch in prange(chunks):
        g = gacc[ch]
        g[:] = 0
        yrow = np.zeros((n_layers, width, chans), dtype=alpha.dtype)
        trow = np.zeros((n_layers, width, chans), dtype=alpha.dtype)
        active = np.zeros(n_layers, dtype=np.bool_)
        q = np.zeros((t_count, chans), dtype=alpha.dtype)
        qflat = q.reshape(t_count * chans)
        eflat = np.zeros(t_count * chans, dtype=alpha.dtype)
        rs = np.zeros(t_count, dtype=alpha.dtype)
        sse = 0.0
        wres = 0.0
        for kk in range(ch * total // chunks, (ch + 1) * total // chunks):
            i = kk // s_count
            k = kk - i * s_count
            _row_interpolate(alpha, i, k, r_i0, r_i1, r_w0, r_w1, yrow, active)
            for j in range(v_count):
                _gather_view(yrow, active, j, c_i0, c_i1, c_w0, c_w1, q, rs)
                sse += _squared_error_row(q, linear[i, j, k], exp_table, qflat, eflat)
                wres += _weighted_residual_row(q, target[i, j, k], rs)
                _scatter_view(q, active, j, c_i0, c_i1, c_w0, c_w1, trow)
            _spread_rows(trow, active, i, k, r_i0, r_i1, r_w0, r_w1, g)
        stats[ch, 0] = sse
        stats[ch, 1] = wres


@njit(cache=True, parallel=True)
def sum_chunks(gacc, out):
    """``out = gacc.sum(axis=0)``, in parallel over layer rows."""
    chunks, n_layers, height, width, chans = gacc.shape
    for nh in prange(n_layers * height):
        n = nh // height
        y = nh - n * height
        o = out[n, y]
        o[:, :] = gacc[0, n, y]
        for ch in range(1, chunks):
            src = gacc[ch, n, y]
            for x in range(width):
                for c in range(chans):
                    o[x, c] += src[x, c]


def default_chunks() -> int:
    """Accumulator chunks: one per numba thread (at most 8)."""
    return max(1, min(8, nb.get_num_threads()))
