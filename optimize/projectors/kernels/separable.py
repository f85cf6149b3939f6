"""Compiled (numba) kernels of the matrix-free projector.

``P`` is separable: ray ``(i, j, k, l)`` reads layer ``n`` at the rows of the row table
``(i, n, k)`` and at the columns of the column table ``(j, n, l)``. The kernels apply the
column tables first, once per view column ``j`` and layer row: ``Z[n, y]`` is ``alpha[n, y]``
resampled at the columns of view ``j``. Every ray row ``(i, j, k)`` is then a weighted sum of
two rows of ``Z`` per layer: contiguous, vectorised work over ``(l, c)``. The back projection
mirrors it: each ray row is spread onto two rows of ``Zt`` per layer, and every row of ``Zt``
is scattered back along the column tables of view ``j``. The per-ray work is row arithmetic;
the indexed column work is done once per (view column, layer row) instead of once per ray.

Work per view column runs in parallel by layer rows (column steps) and by ``chunks``
contiguous ranges of image rows ``k`` (row steps; the view rows ``i`` of one image row are
done together, so the rows of ``Z`` and ``Zt`` they touch stay in cache). Chunk ``ch`` spreads
into its own slice ``zt[ch]`` (layer rows ``base[ch, n] …``, see :func:`chunk_rows`), so no
two threads ever write the same memory.

The same kernels serve per-view tables (``per_view``: tables of shape ``(U·V, N, pixels)``,
indexed by the view ``v = i·V + j``): oblique views through a refracting stack, separable per
view but not per axis (:class:`optimize.projectors.exact.ExactProjector`). The column step then
runs once per view instead of once per view column (:func:`_view_step`).

Tables are passed as tuples: ``rows`` and ``cols`` are ``(i0, i1, w0, w1)``
(:class:`optimize.rays.AxisTables`, weights in the solve's dtype), ``chunk`` is
``(base, stop)`` from :func:`chunk_rows`.
"""


from __future__ import annotations

import numba as nb
import numpy as np
from numba import njit, prange

from optimize.projectors.kernels.fused import SART, exp_neg, fused_row, row_scratch

# ---------------------------------------------------------------------------- setup


@njit(cache=True)
def chunk_rows(rows, chunks):
    """Layer rows touched by each chunk of image rows: ``(base, stop)``, each ``(chunks, N)``.

    Chunk ``ch`` owns image rows ``ch·S/chunks ≤ k < (ch+1)·S/chunks`` of every view row; its
    rays read (and spread onto) rows ``base[ch, n] ≤ y < stop[ch, n]`` of layer ``n``
    (``base == stop`` where they all miss the layer).
    """
    r_i0, r_i1, r_w0, r_w1 = rows
    u_count, n_layers, s_count = r_i0.shape
    base = np.zeros((chunks, n_layers), dtype=np.int32)
    stop = np.zeros((chunks, n_layers), dtype=np.int32)
    for ch in range(chunks):
        for n in range(n_layers):
            first = np.iinfo(np.int32).max
            last = 0
            for k in range(ch * s_count // chunks, (ch + 1) * s_count // chunks):
                for i in range(u_count):
                    if r_w0[i, n, k] + r_w1[i, n, k] > 0:
                        first = min(first, r_i0[i, n, k], r_i1[i, n, k])
                        last = max(last, r_i0[i, n, k] + 1, r_i1[i, n, k] + 1)
            base[ch, n] = min(first, last)
            stop[ch, n] = last
    return base, stop


def default_chunks() -> int:
    """Image-row chunks of the back projection: one per numba thread (at most 8)."""
    return max(1, min(8, nb.get_num_threads()))


# ---------------------------------------------------------------------------- row helpers


@njit(cache=True, nogil=True, fastmath=True)
def _combine_rows(z, i, k, rows, q):
    """``q = Σ_n w0 · z[n, i0] + w1 · z[n, i1]`` over the row tables of ``(i, k)`` (flat rows)."""
    r_i0, r_i1, r_w0, r_w1 = rows
    size = q.size
    empty = True
    for n in range(z.shape[0]):
        wa = r_w0[i, n, k]
        wb = r_w1[i, n, k]
        if wa + wb > 0:
            z0 = z[n, r_i0[i, n, k]].reshape(size)
            z1 = z[n, r_i1[i, n, k]].reshape(size)
            if empty:
                for m in range(size):
                    q[m] = wa * z0[m] + wb * z1[m]
                empty = False
            else:
                for m in range(size):
                    q[m] += wa * z0[m] + wb * z1[m]
    if empty:
        q[:] = 0


@njit(cache=True, nogil=True, fastmath=True)
def _spread_rows(res, i, k, rows, zt, base):
    """``zt[n, i0 − base[n]] += w0 · res`` and ``zt[n, i1 − base[n]] += w1 · res`` over the
    row tables of ``(i, k)``: the transpose of :func:`_combine_rows` (flat rows)."""
    r_i0, r_i1, r_w0, r_w1 = rows
    size = res.size
    for n in range(zt.shape[0]):
        wa = r_w0[i, n, k]
        wb = r_w1[i, n, k]
        if wa + wb > 0:
            y0 = r_i0[i, n, k] - base[n]
            y1 = r_i1[i, n, k] - base[n]
            z0 = zt[n, y0].reshape(size)
            if y0 == y1:
                w = wa + wb
                for m in range(size):
                    z0[m] += w * res[m]
            else:
                z1 = zt[n, y1].reshape(size)
                for m in range(size):
                    z0[m] += wa * res[m]
                    z1[m] += wb * res[m]


@njit(cache=True, nogil=True, fastmath=True)
def _inverse_row_sums(i, k, j, rows, cols, ay, rsum, inv):
    """``inv[l·C + c] = 1 / r`` for the rays ``(i, j, k, l)`` with row sum ``r > 0``, else 0
    (``i`` and ``j`` index the row and column tables).

    ``r = Σ_n ay[n] · (w0 + w1)[j, n, l]`` with ``ay[n] = (w0 + w1)[i, n, k]``: the number of
    layers the ray crosses. ``inv`` depends on ``(i, k)`` only through ``ay``, which is kept
    between calls: when it is unchanged, ``inv`` is left as it is.
    """
    r_w0, r_w1 = rows[2], rows[3]
    c_w0, c_w1 = cols[2], cols[3]
    n_layers, t_count = c_w0.shape[1], c_w0.shape[2]
    same = True
    for n in range(n_layers):
        a = r_w0[i, n, k] + r_w1[i, n, k]
        if a != ay[n]:
            ay[n] = a
            same = False
    if same:
        return
    rsum[:] = 0
    for n in range(n_layers):
        a = ay[n]
        if a > 0:
            for l in range(t_count):
                rsum[l] += a * (c_w0[j, n, l] + c_w1[j, n, l])
    one = rsum.dtype.type(1)
    zero = rsum.dtype.type(0)
    for l in range(t_count):
        r = rsum[l]
        rsum[l] = one / r if r > 0 else zero
    chans = inv.size // t_count
    for l in range(t_count):
        for c in range(chans):
            inv[l * chans + c] = rsum[l]


# ---------------------------------------------------------------------------- column steps


@njit(cache=True, nogil=True, fastmath=True)
def resample_columns(src, i0, i1, w0, w1, dst, add):
    """``dst[l, c] = w0[l] · src[i0[l], c] + w1[l] · src[i1[l], c]`` (one layer row, one view);
    ``add``: ``dst[l, c] +=`` instead."""
    t_count, chans = dst.shape
    if chans == 3:
        for l in range(t_count):
            wa, wb, x0, x1 = w0[l], w1[l], i0[l], i1[l]
            v0 = wa * src[x0, 0] + wb * src[x1, 0]
            v1 = wa * src[x0, 1] + wb * src[x1, 1]
            v2 = wa * src[x0, 2] + wb * src[x1, 2]
            if add:
                dst[l, 0] += v0
                dst[l, 1] += v1
                dst[l, 2] += v2
            else:
                dst[l, 0] = v0
                dst[l, 1] = v1
                dst[l, 2] = v2
    else:
        for l in range(t_count):
            for c in range(chans):
                v = w0[l] * src[i0[l], c] + w1[l] * src[i1[l], c]
                if add:
                    dst[l, c] += v
                else:
                    dst[l, c] = v


@njit(cache=True, nogil=True, fastmath=True)
def scatter_columns(src, i0, i1, w0, w1, dst):
    """``dst[i0[l], c] += w0[l] · src[l, c]``, ``dst[i1[l], c] += w1[l] · src[l, c]``: the
    transpose of :func:`resample_columns`."""
    t_count, chans = src.shape
    if chans == 3:
        for l in range(t_count):
            wa, wb, x0, x1 = w0[l], w1[l], i0[l], i1[l]
            v0, v1, v2 = src[l, 0], src[l, 1], src[l, 2]
            dst[x0, 0] += wa * v0
            dst[x0, 1] += wa * v1
            dst[x0, 2] += wa * v2
            dst[x1, 0] += wb * v0
            dst[x1, 1] += wb * v1
            dst[x1, 2] += wb * v2
    else:
        for l in range(t_count):
            for c in range(chans):
                dst[i0[l], c] += w0[l] * src[l, c]
                dst[i1[l], c] += w1[l] * src[l, c]


@njit(cache=True, nogil=True)
def _layer_row(ny, height):
    """Layer ``n`` and row ``y`` of the flat layer-row index ``ny = n·H + y``."""
    n = ny // height
    return n, ny - n * height


@njit(cache=True, parallel=True)
def _resample_view(alpha, j, cols, chunk, z):
    """``z[n, y] = alpha[n, y]`` resampled at the columns of view ``j`` (column table index),
    for the layer rows some chunk reads (``min base ≤ y < max stop``), in parallel over layer
    rows."""
    c_i0, c_i1, c_w0, c_w1 = cols
    base, stop = chunk
    n_layers, height = alpha.shape[0], alpha.shape[1]
    for ny in prange(n_layers * height):
        n, y = _layer_row(ny, height)
        if np.min(base[:, n]) <= y < np.max(stop[:, n]):
            resample_columns(alpha[n, y], c_i0[j, n], c_i1[j, n], c_w0[j, n], c_w1[j, n],
                             z[n, y], False)


@njit(cache=True, parallel=True)
def _scatter_view(zt, j, cols, chunk, g):
    """``g[n, y] += Σ_ch zt[ch, n, y − base[ch, n]]`` scattered along the columns of view
    ``j`` (column table index), in parallel over layer rows; clears ``zt`` for the next view."""
    c_i0, c_i1, c_w0, c_w1 = cols
    base, stop = chunk
    n_layers, height = g.shape[0], g.shape[1]
    for ny in prange(n_layers * height):
        n, y = _layer_row(ny, height)
        row = zt[0, 0, 0]
        owners = 0
        for ch in range(zt.shape[0]):
            if base[ch, n] <= y < stop[ch, n]:
                src = zt[ch, n, y - base[ch, n]]
                if owners == 0:
                    row = src
                else:
                    row += src
                    src[:] = 0
                owners += 1
        if owners > 0:
            scatter_columns(row, c_i0[j, n], c_i1[j, n], c_w0[j, n], c_w1[j, n], g[n, y])
            row[:] = 0


# ---------------------------------------------------------------------------- view steps


@njit(cache=True, nogil=True)
def _view_step(s, per_view, u_count, v_count):
    """Column step ``s`` of a kernel: ``(c, j, i_first, i_count, r_first)`` — the column
    table index ``c``, the view column ``j``, the view rows ``i_first … i_first + i_count − 1``
    it serves and the row table index of the first. Per-axis tables: step ``s`` is view
    column ``s`` of all view rows; ``per_view`` tables: view ``s = i·V + j`` alone."""
    if per_view:
        i = s // v_count
        return s, s - i * v_count, i, 1, s
    return s, s, 0, u_count, 0


@njit(cache=True, nogil=True)
def _step_count(per_view, u_count, v_count):
    """Column steps of a kernel (see :func:`_view_step`)."""
    return u_count * v_count if per_view else v_count


# ---------------------------------------------------------------------------- row steps


@njit(cache=True, parallel=True)
def _forward_rows(z, step, rows, out):
    """``out[i, j, k]`` = row tables applied to ``z`` for every ray row of column step
    ``step`` (:func:`_view_step`)."""
    _c, j, i_first, i_count, r_first = step
    s_count = out.shape[2]
    for ik in prange(i_count * s_count):
        k = ik // i_count
        di = ik - k * i_count
        row = out[i_first + di, j, k]
        _combine_rows(z, r_first + di, k, rows, row.reshape(row.size))


@njit(cache=True, parallel=True)
def _emit_rows(z, step, rows, reduction, taylor, out, q, e, bits):
    """``out[i, j, k] += exp(−q)``, ``q`` the row tables applied to ``z``, for every ray row
    of column step ``step``; chunk ``ch`` of the rows works in ``q[ch]``, ``e[ch]`` and
    ``bits[ch]`` (:func:`~.fused.exp_neg`)."""
    _c, j, i_first, i_count, r_first = step
    chunks = q.shape[0]
    total = i_count * out.shape[2]
    for ch in prange(chunks):
        qc, ec, bc = q[ch], e[ch], bits[ch]
        for ik in range(ch * total // chunks, (ch + 1) * total // chunks):
            k = ik // i_count
            di = ik - k * i_count
            _combine_rows(z, r_first + di, k, rows, qc)
            exp_neg(qc, reduction, taylor, ec, bc)
            row = out[i_first + di, j, k]
            flat = row.reshape(row.size)
            for m in range(flat.size):
                flat[m] += ec[m]


@njit(cache=True, parallel=True)
def _adjoint_rows(res, step, rows, base, zt):
    """Spread every ray row ``res[i, j, k]`` of column step ``step`` onto ``zt`` (chunk ``ch``
    onto ``zt[ch]``)."""
    _c, j, i_first, i_count, r_first = step
    chunks = zt.shape[0]
    s_count = res.shape[2]
    for ch in prange(chunks):
        for k in range(ch * s_count // chunks, (ch + 1) * s_count // chunks):
            for di in range(i_count):
                row = res[i_first + di, j, k]
                _spread_rows(row.reshape(row.size), r_first + di, k, rows, zt[ch], base[ch])


@njit(cache=True, parallel=True)
def _fused_rows(z, target, linear, step, rows, cols, consts, kind, weighted, base, zt, zt_curv,
                bits, stats):
    """The fused work of column step ``step`` (:func:`_view_step`), per ray row: ``q = P alpha``
    (from ``z``) and ``1 / r``, the shared row body :func:`~.fused.fused_row` (``kind``,
    ``weighted``, ``consts`` as there), its sums into ``stats[ch]`` (SART: both, else the first)
    and the rows it leaves spread onto ``zt[ch]`` (and ``zt_curv[ch]`` unless it is empty,
    :func:`~.fused.absent`: the curvature rows). ``bits[ch]`` is the chunk's integer scratch."""
    c, j, i_first, i_count, r_first = step
    chunks = zt.shape[0]
    s_count, t_count, chans = linear.shape[2], linear.shape[3], linear.shape[4]
    size = t_count * chans
    curvature = zt_curv.shape[0] > 0
    inverse = kind == SART or weighted or curvature
    reduction, taylor, log_bits, series, amax = consts  # a parfor takes no nested tuple
    for ch in prange(chunks):
        row_consts = (reduction, taylor, log_bits, series, amax)
        q, e, inv, tg, cv = row_scratch(size, z)
        rsum = np.empty(t_count, dtype=z.dtype)
        ay = np.full(z.shape[0], -1.0, dtype=z.dtype)
        sse = 0.0
        wres = 0.0
        for k in range(ch * s_count // chunks, (ch + 1) * s_count // chunks):
            for di in range(i_count):
                r = r_first + di
                _combine_rows(z, r, k, rows, q)
                if inverse:
                    _inverse_row_sums(r, k, c, rows, cols, ay, rsum, inv)
                a, b = fused_row(kind, weighted, curvature, q, inv, linear, target,
                                 i_first + di, j, k, row_consts, e, tg, cv, bits[ch])
                sse += a
                wres += b
                if curvature:
                    _spread_rows(cv, r, k, rows, zt_curv[ch], base[ch])
                _spread_rows(q, r, k, rows, zt[ch], base[ch])
        stats[ch, 0] += sse
        if kind == SART:
            stats[ch, 1] += wres


# ---------------------------------------------------------------------------- kernels


@njit(cache=True)
def forward_kernel(alpha, rows, cols, chunk, per_view, z, out):
    """``out[i, j, k, l, c] = (P alpha)`` for every ray (the log-domain forward projection).

    ``z`` (``(N, H, T, C)``) is scratch for one column step's resampled layers; ``per_view``:
    the tables are per view (module docstring).
    """
    u_count, v_count = out.shape[0], out.shape[1]
    for s in range(_step_count(per_view, u_count, v_count)):
        step = _view_step(s, per_view, u_count, v_count)
        _resample_view(alpha, step[0], cols, chunk, z)
        _forward_rows(z, step, rows, out)


@njit(cache=True)
def emit_kernel(alpha, rows, cols, chunk, per_view, reduction, taylor, z, q, e, bits, out):
    """``out += exp(−P alpha)`` for every ray: the light the layers ``alpha`` let through,
    added to ``out`` (zeros: the emitted light field; a running sum: the mean of several
    sub-pixel points, no ray-sized temporary). ``z`` is scratch as in :func:`forward_kernel`;
    ``q`` and ``e`` (float) and ``bits`` (integer of the float's size) are ``(chunks, T·C)``
    row scratch; ``reduction`` and ``taylor`` from :func:`~.fused.exp_constants`."""
    u_count, v_count = out.shape[0], out.shape[1]
    for s in range(_step_count(per_view, u_count, v_count)):
        step = _view_step(s, per_view, u_count, v_count)
        _resample_view(alpha, step[0], cols, chunk, z)
        _emit_rows(z, step, rows, reduction, taylor, out, q, e, bits)


@njit(cache=True)
def adjoint_kernel(res, rows, cols, chunk, per_view, zt, g):
    """``g = Pᵀ res`` (the back projection); ``zt`` (``(chunks, N, rows, T, C)``, rows at
    least ``max(stop − base)``) is scratch for the chunks' spread rows."""
    g[:] = 0
    zt[:] = 0
    u_count, v_count = res.shape[0], res.shape[1]
    for s in range(_step_count(per_view, u_count, v_count)):
        step = _view_step(s, per_view, u_count, v_count)
        _adjoint_rows(res, step, rows, chunk[0], zt)
        _scatter_view(zt, step[0], cols, chunk, g)


@njit(cache=True)
def fused_pass_kernel(alpha, target, linear, rows, cols, chunk, per_view, consts, kind, weighted,
                      z, zt, zt_curv, bits, g, h, stats):
    """One fused pass over all rays: ``kind`` :data:`~.fused.SART` or
    :data:`~.fused.TRANSMITTANCE` (:func:`~.fused.fused_row`).

    SART: for the absorbance ``alpha`` computes ``q = P alpha`` ray by ray, the linear-domain
    squared error ``Σ (exp(−q) − linear)²`` (into ``stats[:, 0]``, per chunk), the weighted
    residual ``Σ (target − q)² / r`` over rays that hit a layer (``stats[:, 1]``), and the
    back projection ``g = Pᵀ R (target − q)``; ``target`` empty (:func:`~.fused.absent`): each
    ray's target is
    ``min(−log linear, r · amax)``, computed on the fly, so no target array the size of the
    light field is needed. Transmittance: ``g = Pᵀ [w ⊙ (e − linear) ⊙ e]`` with ``e =
    exp(−q)`` — minus the gradient of ``½ Σ w (e − linear)²`` — and ``w = 1/r`` per ray if
    ``weighted``, else 1, ``stats[:, 0]`` the squared error; ``h`` not empty (with its
    scratch ``zt_curv``, shaped like ``zt``): also ``h = Pᵀ [w ⊙ e² ⊙ r]``, the diagonal
    majorizer of the Gauss–Newton matrix ``Pᵀ W E² P``.

    ``z`` and ``zt`` are scratch as in :func:`forward_kernel` and :func:`adjoint_kernel`;
    ``consts`` from :func:`~.fused.pass_constants`; ``bits`` is ``(chunks, T·C)`` integer
    scratch of the float's size.
    """
    g[:] = 0
    zt[:] = 0
    stats[:] = 0
    curvature = h.shape[0] > 0
    if curvature:
        h[:] = 0
        zt_curv[:] = 0
    u_count, v_count = linear.shape[0], linear.shape[1]
    for s in range(_step_count(per_view, u_count, v_count)):
        step = _view_step(s, per_view, u_count, v_count)
        _resample_view(alpha, step[0], cols, chunk, z)
        _fused_rows(z, target, linear, step, rows, cols, consts, kind, weighted, chunk[0], zt,
                    zt_curv, bits, stats)
        _scatter_view(zt, step[0], cols, chunk, g)
        if curvature:
            _scatter_view(zt_curv, step[0], cols, chunk, h)
