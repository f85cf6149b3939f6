"""Compiled (numba) kernels of the exact (Snell) matrix-free projector.

With a refracting stack the exact crossing of a ray with a layer is not separable per axis
(:mod:`optimize.refraction`): a ray's refracted tangent depends on its full angle.

* **Perspective** rays: the crossing is the radial warp ``x_n = u + (s − u) · g_n(r)`` about
  the camera's foot point ``u`` (``r = |s − u|``), not a per-view affine map. The kernels
  compute every ray's crossing with every layer on the fly, one ray row ``(i, j, k)`` at a
  time, and interpolate (bilinear or nearest, the edge rules of
  :func:`optimize.rays.axis_tables`) in 2-D directly from ``alpha``: per distinct slab index
  ``m`` the factor ``f_m(r) = tan θ_m / tan θ_air = 1 / sqrt(n_m² + (n_m² − 1) t(r)²)`` is read
  from a table (linear interpolation on a grid fine enough that the crossing error stays below
  1e-7 layer px, :func:`optimize.refraction.perspective_tables`); then per layer
  ``g_n = 1 + Σ_m f_m (L[n, m] − L_s[m]) / Σ_m f_m L_s[m]`` (``L``: path length in medium
  ``m`` from the camera plane to layer ``n``, ``L_s`` to the image plane; exactly 1 on the
  image plane): one table read per ray and a multiply-add per medium and layer.
* **Oblique** views: every ray of view ``(i, j)`` keeps one direction in every slab, so the
  crossing is a per-(view, layer) shift ``(o_y, o_x)`` (:func:`optimize.refraction.
  oblique_offsets`) that depends on both view indices: separable per view but not per axis.
  The per-axis kernels of :mod:`optimize.kernels` run view by view on per-view tables
  (``(U·V, N, pixels)``, section "oblique, per view" below); the column step then runs once
  per view instead of once per view column. (The 2-D kernels handle oblique views too: row
  sums use them.)

Positions are computed in float64 (as the explicit exact matrix is), weights stored in the
solve's dtype. The forward projection runs in parallel over ranges of ray rows; the back
projection over ``chunks`` contiguous ranges of image rows ``k``, chunk ``ch`` spreading into
its own slice ``zt[ch]`` (layer rows ``base[ch, n] …``), which :func:`_reduce_chunks` adds into
the result, so no two threads write the same memory.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from optimize.kernels import (
    _combine_rows,
    _curvature_rows,
    _inverse_row_sums,
    _resample_view,
    _scatter_view,
    _spread_rows,
    _squared_error,
    _transmittance_residual,
    _weighted_residual,
    exp_neg,
    log_target,
)

OBLIQUE = 0
PERSPECTIVE = 1


@njit(cache=True, nogil=True)
def _weights(n, py, px, rows, cols, chans, nearest, off, sx, sy, w00, w01, w10, w11):
    """Offsets and weights on layer ``n`` of the rays at the continuous pixel coordinates
    ``(py[l], px[l])``, by the rules of ``axis_tables``; a ray outside the layer on either axis
    gets zero weights (and a valid offset). Ray ``l`` reads the flat layer ``a = alpha[n]``
    (``(H·W·C,)``) as ``w00 a[o] + w01 a[o + sx] + w10 a[o + sy] + w11 a[o + sy + sx]``
    (``+ c`` per channel), ``o = (y0 · W + x0) · C``. Branch-free, so the loop vectorises."""
    lo = -0.5 - 1e-9
    hi_y = rows - 0.5 + 1e-9
    hi_x = cols - 0.5 + 1e-9
    top_y = rows - 1.0
    top_x = cols - 1.0
    zero = w00.dtype.type(0)
    one = w00.dtype.type(1)
    width = np.int32(cols)
    ch = np.int32(chans)
    row = width * ch
    zero_i = np.int32(0)
    if nearest:
        for l in range(py.size):
            y = py[l]
            x = px[l]
            hit = (y >= lo) & (y <= hi_y) & (x >= lo) & (x <= hi_x)
            iy = np.int32(min(max(np.floor(y + 0.5), 0.0), top_y))
            ix = np.int32(min(max(np.floor(x + 0.5), 0.0), top_x))
            off[n, l] = iy * row + ix * ch
            sx[n, l] = 0
            sy[n, l] = 0
            w00[n, l] = one if hit else zero
            w01[n, l] = zero
            w10[n, l] = zero
            w11[n, l] = zero
        return
    for l in range(py.size):
        y = py[l]
        x = px[l]
        hit = (y >= lo) & (y <= hi_y) & (x >= lo) & (x <= hi_x)
        fy = np.floor(y)
        fx = np.floor(x)
        ry = y - fy
        rx = x - fx
        y0 = min(max(fy, 0.0), top_y)
        x0 = min(max(fx, 0.0), top_x)
        off[n, l] = np.int32(y0) * row + np.int32(x0) * ch
        sy[n, l] = row if min(max(fy + 1.0, 0.0), top_y) > y0 else zero_i
        sx[n, l] = ch if min(max(fx + 1.0, 0.0), top_x) > x0 else zero_i
        h = 1.0 if hit else 0.0
        a = h * (1.0 - ry)
        b = h * ry
        w00[n, l] = a * (1.0 - rx)
        w01[n, l] = a * rx
        w10[n, l] = b * (1.0 - rx)
        w11[n, l] = b * rx


@njit(cache=True, nogil=True)
def _positions(mode, i, j, k, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes, nearest,
               chans, off, sx, sy, w00, w01, w10, w11, fbuf):
    """Offsets and weights (:func:`_weights`) of ray row ``(i, j, k)`` on every layer,
    ``(N, T)``, for layers of ``chans`` channels.

    ``axes = (half_h, scale_y, rows, half_w, scale_x, cols)`` (float64): a position ``y`` mm
    maps to the continuous pixel coordinate ``(y + half_h) · scale_y − 0.5``. A ray that misses
    a layer (either axis) gets zero weights there. ``fbuf`` is ``(M + 3, T)`` float64 scratch.
    """
    n_layers, t_count = off.shape
    half_h, scale_y, rows, half_w, scale_x, cols = axes
    media = ls.size
    py = fbuf[media + 1]
    px = fbuf[media + 2]
    if mode == OBLIQUE:
        for n in range(n_layers):
            y = (ys[k] + oy[i, j, n] + half_h) * scale_y - 0.5
            o = ox[i, j, n]
            for l in range(t_count):  # (x + W/2) · scale − 1/2, x = x_s + o: as axis_tables
                py[l] = y
                px[l] = ((xs[l] + o) + half_w) * scale_x - 0.5
            _weights(n, py, px, rows, cols, chans, nearest, off, sx, sy, w00, w01, w10, w11)
        return
    k_max = ftab.shape[1] - 2
    dy = ys[k] - cy[i]
    cyi = cy[i]
    cxj = cx[j]
    inv = fbuf[media]
    # per ray: the table factors f_m (rows 0 … M−2 of fbuf; air has f = 1) and
    # 1 / Σ f_m L_s[m] (row M)
    for l in range(t_count):
        dx = xs[l] - cx[j]
        u = math.sqrt(dy * dy + dx * dx) * rinv
        m0 = min(int(u), k_max)
        fr = u - m0
        den = ls[media - 1]
        for m in range(media - 1):
            f = ftab[m, m0] + fr * (ftab[m, m0 + 1] - ftab[m, m0])
            fbuf[m, l] = f
            den += f * ls[m]
        inv[l] = 1.0 / den
    for n in range(n_layers):
        air = lz[n, media - 1]
        if media == 2:
            glass = lz[n, 0]
            f0 = fbuf[0]
            for l in range(t_count):
                g = 1.0 + (air + f0[l] * glass) * inv[l]
                py[l] = ((cyi + dy * g) + half_h) * scale_y - 0.5
                px[l] = ((cxj + (xs[l] - cxj) * g) + half_w) * scale_x - 0.5
        else:
            for l in range(t_count):
                num = air
                for m in range(media - 1):
                    num += fbuf[m, l] * lz[n, m]
                g = 1.0 + num * inv[l]
                py[l] = ((cyi + dy * g) + half_h) * scale_y - 0.5
                px[l] = ((cxj + (xs[l] - cxj) * g) + half_w) * scale_x - 0.5
        _weights(n, py, px, rows, cols, chans, nearest, off, sx, sy, w00, w01, w10, w11)


@njit(cache=True, nogil=True, fastmath=True)
def _gather(af, chans, off, sx, sy, w00, w01, w10, w11, nearest, q, rs):
    """``q[l·C + c] = Σ_n`` the interpolated layer ``af[n]`` (flat ``(N, H·W·C)``) at the
    row's crossings; ``rs[l]`` the ray's row sum (``Σ`` of its weights: the layers it
    crosses)."""
    n_layers, t_count = off.shape
    q[:] = 0
    rs[:] = 0
    for n in range(n_layers):
        for l in range(t_count):
            rs[l] += (w00[n, l] + w01[n, l]) + (w10[n, l] + w11[n, l])
        if nearest:
            for l in range(t_count):
                w = w00[n, l]
                o = off[n, l]
                for c in range(chans):
                    q[l * chans + c] += w * af[n, o + c]
        elif chans == 3:
            for l in range(t_count):
                wa = w00[n, l]
                wb = w01[n, l]
                wc = w10[n, l]
                wd = w11[n, l]
                if (wa + wb) + (wc + wd) == 0:
                    continue  # a miss (also keeps the loop scalar: faster than AVX2 gathers)
                o = off[n, l]
                ox = o + sx[n, l]
                oy = o + sy[n, l]
                oxy = oy + sx[n, l]
                m = 3 * l
                q[m] += (wa * af[n, o] + wb * af[n, ox]) + (wc * af[n, oy] + wd * af[n, oxy])
                q[m + 1] += ((wa * af[n, o + 1] + wb * af[n, ox + 1])
                             + (wc * af[n, oy + 1] + wd * af[n, oxy + 1]))
                q[m + 2] += ((wa * af[n, o + 2] + wb * af[n, ox + 2])
                             + (wc * af[n, oy + 2] + wd * af[n, oxy + 2]))
        else:
            for l in range(t_count):
                wa = w00[n, l]
                wb = w01[n, l]
                wc = w10[n, l]
                wd = w11[n, l]
                o = off[n, l]
                ox = o + sx[n, l]
                oy = o + sy[n, l]
                oxy = oy + sx[n, l]
                for c in range(chans):
                    q[l * chans + c] += ((wa * af[n, o + c] + wb * af[n, ox + c])
                                         + (wc * af[n, oy + c] + wd * af[n, oxy + c]))


@njit(cache=True, nogil=True, fastmath=True)
def _scatter(res, chans, off, sx, sy, w00, w01, w10, w11, nearest, zf, shift):
    """Spread ``res[l·C + c]`` onto the flat chunk rows ``zf[n]`` (``(N, rows·W·C)``, layer
    row ``base[n]`` first; ``shift[n] = base[n]·W·C``): the transpose of :func:`_gather`
    (rays with zero weight on a layer leave it untouched)."""
    n_layers, t_count = off.shape
    for n in range(n_layers):
        zn = zf[n]
        b = shift[n]
        for l in range(t_count):
            wa = w00[n, l]
            wb = w01[n, l]
            wc = w10[n, l]
            wd = w11[n, l]
            if (wa + wb) + (wc + wd) == 0:
                continue
            o = off[n, l] - b
            if nearest:
                for c in range(chans):
                    zn[o + c] += wa * res[l * chans + c]
            else:
                ox = o + sx[n, l]
                oy = o + sy[n, l]
                oxy = oy + sx[n, l]
                for c in range(chans):
                    v = res[l * chans + c]
                    zn[o + c] += wa * v
                    zn[ox + c] += wb * v
                    zn[oy + c] += wc * v
                    zn[oxy + c] += wd * v


@njit(cache=True, nogil=True)
def _scratch(n_layers, t_count, dtype_like, media):
    """Per-thread scratch of one ray row: offsets, steps, weights and the table factors."""
    off = np.zeros((n_layers, t_count), dtype=np.int32)
    sx = np.zeros((n_layers, t_count), dtype=np.int32)
    sy = np.zeros((n_layers, t_count), dtype=np.int32)
    w00 = np.zeros((n_layers, t_count), dtype=dtype_like.dtype)
    w01 = np.zeros((n_layers, t_count), dtype=dtype_like.dtype)
    w10 = np.zeros((n_layers, t_count), dtype=dtype_like.dtype)
    w11 = np.zeros((n_layers, t_count), dtype=dtype_like.dtype)
    fbuf = np.zeros((media + 3, t_count), dtype=np.float64)
    return off, sx, sy, w00, w01, w10, w11, fbuf


# ---------------------------------------------------------------------------- setup


@njit(cache=True, parallel=True)
def chunk_rows(mode, views, s_count, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes, nearest,
               n_layers, chunks):
    """Layer rows touched by each chunk of image rows: ``(base, stop)``, each ``(chunks, N)``.

    Chunk ``ch`` owns image rows ``ch·S/chunks ≤ k < (ch+1)·S/chunks`` of every view; its
    rays read (and spread onto) rows ``base[ch, n] ≤ y < stop[ch, n]`` of layer ``n``
    (``base == stop`` where they all miss the layer).
    """
    u_count, v_count = views
    t_count = xs.size
    width = np.int32(axes[5])
    base = np.zeros((chunks, n_layers), dtype=np.int32)
    stop = np.zeros((chunks, n_layers), dtype=np.int32)
    dummy = np.zeros(1, dtype=np.float32)
    for ch in prange(chunks):
        off, sx, sy, w00, w01, w10, w11, fbuf = _scratch(n_layers, t_count, dummy, ls.size)
        first = np.full(n_layers, np.iinfo(np.int32).max, dtype=np.int64)
        last = np.zeros(n_layers, dtype=np.int64)
        for k in range(ch * s_count // chunks, (ch + 1) * s_count // chunks):
            for i in range(u_count):
                for j in range(v_count):
                    _positions(mode, i, j, k, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes,
                               nearest, 1, off, sx, sy, w00, w01, w10, w11, fbuf)
                    for n in range(n_layers):
                        for l in range(t_count):
                            if (w00[n, l] + w01[n, l]) + (w10[n, l] + w11[n, l]) > 0:
                                y0 = off[n, l] // width
                                y1 = y0 + (1 if sy[n, l] > 0 else 0)
                                first[n] = min(first[n], y0)
                                last[n] = max(last[n], y1 + 1)
        for n in range(n_layers):
            base[ch, n] = min(first[n], last[n])
            stop[ch, n] = last[n]
    return base, stop


def default_tasks(rows: int) -> int:
    """Work items of the forward kernels: ray-row ranges, a few per thread."""
    import numba

    return max(1, min(rows, 4 * numba.get_num_threads()))


# ---------------------------------------------------------------------------- kernels


@njit(cache=True, parallel=True)
def forward_kernel(alpha, mode, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes, nearest, tasks,
                   out):
    """``out[i, j, k, l, c] = (P alpha)`` for every ray, in parallel over ``tasks`` ranges of
    ray rows ``(i, j, k)``."""
    u_count, v_count, s_count, t_count, chans = out.shape
    n_layers = alpha.shape[0]
    af = alpha.reshape(n_layers, alpha.size // n_layers)
    rows = u_count * v_count * s_count
    for task in prange(tasks):
        off, sx, sy, w00, w01, w10, w11, fbuf = _scratch(n_layers, t_count, alpha, ls.size)
        rs = np.empty(t_count, dtype=alpha.dtype)
        for ijk in range(task * rows // tasks, (task + 1) * rows // tasks):
            i = ijk // (v_count * s_count)
            rest = ijk - i * v_count * s_count
            j = rest // s_count
            k = rest - j * s_count
            _positions(mode, i, j, k, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes, nearest,
                       chans, off, sx, sy, w00, w01, w10, w11, fbuf)
            row = out[i, j, k]
            _gather(af, chans, off, sx, sy, w00, w01, w10, w11, nearest,
                    row.reshape(t_count * chans), rs)


@njit(cache=True, parallel=True)
def row_sums_kernel(mode, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes, nearest, n_layers,
                    tasks, out):
    """``out[i, j, k, l]``: the sum of ``P``'s entries of every ray (the layers it crosses)."""
    u_count, v_count, s_count, t_count = out.shape
    rows = u_count * v_count * s_count
    for task in prange(tasks):
        off, sx, sy, w00, w01, w10, w11, fbuf = _scratch(n_layers, t_count, out, ls.size)
        for ijk in range(task * rows // tasks, (task + 1) * rows // tasks):
            i = ijk // (v_count * s_count)
            rest = ijk - i * v_count * s_count
            j = rest // s_count
            k = rest - j * s_count
            _positions(mode, i, j, k, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes, nearest,
                       1, off, sx, sy, w00, w01, w10, w11, fbuf)
            for l in range(t_count):
                acc = out.dtype.type(0)
                for n in range(n_layers):
                    acc += (w00[n, l] + w01[n, l]) + (w10[n, l] + w11[n, l])
                out[i, j, k, l] = acc


@njit(cache=True, parallel=True)
def _reduce_chunks(zt, base, stop, g):
    """``g[n, y] = Σ_ch zt[ch, n, y − base[ch, n]]`` over the chunks owning row ``y``."""
    n_layers, height = g.shape[0], g.shape[1]
    for ny in prange(n_layers * height):
        n = ny // height
        y = ny - n * height
        dst = g[n, y]
        dst[:] = 0
        for ch in range(zt.shape[0]):
            if base[ch, n] <= y < stop[ch, n]:
                dst += zt[ch, n, y - base[ch, n]]


@njit(cache=True, nogil=True)
def _chunk_view(zt, ch, base):
    """Chunk ``ch``'s rows as flat ``(N, rows·W·C)`` (cleared) and its offset shifts."""
    zc = zt[ch]
    zc[:] = 0
    n_layers = zc.shape[0]
    row = zc.shape[2] * zc.shape[3]
    shift = np.empty(n_layers, dtype=np.int32)
    for n in range(n_layers):
        shift[n] = base[ch, n] * row
    return zc.reshape(n_layers, zc.size // n_layers), shift


@njit(cache=True, parallel=True)
def _adjoint_chunks(res, mode, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes, nearest, base,
                    zt):
    """Spread every ray row of ``res`` onto its chunk's slice ``zt[ch]``."""
    chunks = zt.shape[0]
    u_count, v_count, s_count, t_count, chans = res.shape
    n_layers = zt.shape[1]
    for ch in prange(chunks):
        off, sx, sy, w00, w01, w10, w11, fbuf = _scratch(n_layers, t_count, zt, ls.size)
        zf, shift = _chunk_view(zt, ch, base)
        for i in range(u_count):  # view rows outermost: rows (k, j) of one i share layer rows
            for k in range(ch * s_count // chunks, (ch + 1) * s_count // chunks):
                for j in range(v_count):
                    _positions(mode, i, j, k, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes,
                               nearest, chans, off, sx, sy, w00, w01, w10, w11, fbuf)
                    row = res[i, j, k]
                    _scatter(row.reshape(t_count * chans), chans, off, sx, sy, w00, w01, w10,
                             w11, nearest, zf, shift)


@njit(cache=True)
def adjoint_kernel(res, mode, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes, nearest, base,
                   stop, zt, g):
    """``g = Pᵀ res``; ``zt`` (``(chunks, N, rows, W, C)``) is the chunks' scratch."""
    _adjoint_chunks(res, mode, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes, nearest, base, zt)
    _reduce_chunks(zt, base, stop, g)


@njit(cache=True, parallel=True)
def _pass_chunks(alpha, target, linear, mode, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes,
                 nearest, reduction, taylor, log_bits, series, amax, base, zt, bits, stats):
    """The fused SART work, chunk by chunk (see :func:`sart_pass_kernel`)."""
    chunks = zt.shape[0]
    u_count, v_count, s_count, t_count, chans = linear.shape
    n_layers = alpha.shape[0]
    af = alpha.reshape(n_layers, alpha.size // n_layers)
    size = t_count * chans
    for ch in prange(chunks):
        off, sx, sy, w00, w01, w10, w11, fbuf = _scratch(n_layers, t_count, alpha, ls.size)
        q = np.empty(size, dtype=alpha.dtype)
        e = np.empty(size, dtype=alpha.dtype)
        inv = np.empty(size, dtype=alpha.dtype)
        tg = np.empty(size, dtype=alpha.dtype)
        rs = np.empty(t_count, dtype=alpha.dtype)
        one = alpha.dtype.type(1)
        zero = alpha.dtype.type(0)
        zf, shift = _chunk_view(zt, ch, base)
        sse = 0.0
        wres = 0.0
        for i in range(u_count):  # view rows outermost: rows (k, j) of one i share layer rows
            for k in range(ch * s_count // chunks, (ch + 1) * s_count // chunks):
                for j in range(v_count):
                    _positions(mode, i, j, k, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes,
                               nearest, chans, off, sx, sy, w00, w01, w10, w11, fbuf)
                    _gather(af, chans, off, sx, sy, w00, w01, w10, w11, nearest, q, rs)
                    lin = linear[i, j, k].reshape(size)
                    exp_neg(q, reduction, taylor, e, bits[ch])
                    sse += _squared_error(e, lin)
                    for l in range(t_count):
                        r = rs[l]
                        w = one / r if r > 0 else zero
                        for c in range(chans):
                            inv[l * chans + c] = w
                    if target is None:
                        log_target(lin, inv, amax, log_bits, series, tg, bits[ch])
                        wres += _weighted_residual(q, tg, inv)
                    else:
                        wres += _weighted_residual(q, target[i, j, k].reshape(size), inv)
                    _scatter(q, chans, off, sx, sy, w00, w01, w10, w11, nearest, zf, shift)
        stats[ch, 0] += sse
        stats[ch, 1] += wres


@njit(cache=True)
def sart_pass_kernel(alpha, target, linear, mode, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv,
                     axes, nearest, reduction, taylor, log_bits, series, amax, base, stop, zt,
                     bits, g, stats):
    """One fused SART pass over all rays with the exact crossings.

    As :func:`optimize.kernels.sart_pass_kernel`: ``q = P alpha`` ray by ray, the linear-domain
    squared error (``stats[:, 0]``), the weighted residual (``stats[:, 1]``) and
    ``g = Pᵀ R (target − q)``; each ray's row sum comes from its own weights. ``target``
    ``None`` derives every ray's target from ``linear``.
    """
    stats[:] = 0
    _pass_chunks(alpha, target, linear, mode, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes,
                 nearest, reduction, taylor, log_bits, series, amax, base, zt, bits, stats)
    _reduce_chunks(zt, base, stop, g)


@njit(cache=True, parallel=True)
def _transmittance_chunks(alpha, linear, mode, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes,
                          nearest, reduction, taylor, weighted, base, zt, zt_curv, bits, stats):
    """The fused transmittance work, chunk by chunk (see :func:`transmittance_pass_kernel`)."""
    chunks = zt.shape[0]
    u_count, v_count, s_count, t_count, chans = linear.shape
    n_layers = alpha.shape[0]
    af = alpha.reshape(n_layers, alpha.size // n_layers)
    size = t_count * chans
    for ch in prange(chunks):
        off, sx, sy, w00, w01, w10, w11, fbuf = _scratch(n_layers, t_count, alpha, ls.size)
        q = np.empty(size, dtype=alpha.dtype)
        e = np.empty(size, dtype=alpha.dtype)
        inv = np.empty(size, dtype=alpha.dtype)
        rs = np.empty(t_count, dtype=alpha.dtype)
        one = alpha.dtype.type(1)
        zero = alpha.dtype.type(0)
        zf, shift = _chunk_view(zt, ch, base)
        zc = zf
        if zt_curv is not None:
            zc, _same = _chunk_view(zt_curv, ch, base)
        sse = 0.0
        for i in range(u_count):
            for k in range(ch * s_count // chunks, (ch + 1) * s_count // chunks):
                for j in range(v_count):
                    _positions(mode, i, j, k, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes,
                               nearest, chans, off, sx, sy, w00, w01, w10, w11, fbuf)
                    _gather(af, chans, off, sx, sy, w00, w01, w10, w11, nearest, q, rs)
                    exp_neg(q, reduction, taylor, e, bits[ch])
                    for l in range(t_count):
                        r = rs[l]
                        w = one / r if r > 0 else zero
                        for c in range(chans):
                            inv[l * chans + c] = w
                    if zt_curv is not None:
                        _curvature_rows(e, inv, weighted, q)
                        _scatter(q, chans, off, sx, sy, w00, w01, w10, w11, nearest, zc, shift)
                    sse += _transmittance_residual(e, linear[i, j, k].reshape(size), inv,
                                                   weighted, q)
                    _scatter(q, chans, off, sx, sy, w00, w01, w10, w11, nearest, zf, shift)
        stats[ch, 0] += sse


@njit(cache=True)
def transmittance_pass_kernel(alpha, linear, mode, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv,
                              axes, nearest, reduction, taylor, weighted, base, stop, zt, zt_curv,
                              bits, g, h, stats):
    """One fused transmittance-domain pass with the exact crossings (as
    :func:`optimize.kernels.transmittance_pass_kernel`): ``g = Pᵀ [w ⊙ (e − linear) ⊙ e]``,
    ``stats[:, 0]`` the squared error, and with ``h`` (scratch ``zt_curv``) not ``None`` also
    ``h = Pᵀ [w ⊙ e² ⊙ r]``; ``w = 1/r`` if ``weighted``, else 1."""
    stats[:] = 0
    _transmittance_chunks(alpha, linear, mode, ys, xs, oy, ox, cy, cx, lz, ls, ftab, rinv, axes,
                          nearest, reduction, taylor, weighted, base, zt, zt_curv, bits, stats)
    _reduce_chunks(zt, base, stop, g)
    if h is not None:
        _reduce_chunks(zt_curv, base, stop, h)


# ---------------------------------------------------------------------------- oblique, per view
#
# An oblique view through a stack is a per-(view, layer) shift: separable per view, with row
# and column tables that depend on the full view ``v = i·V + j`` (shape ``(U·V, N, pixels)``).
# The kernels of :mod:`optimize.kernels` then run view by view: the columns of ``alpha`` are
# resampled once per view (not once per view column, as in air), then every ray row of the view
# combines two rows per layer. The extra cost is the column step, U times more often.


@njit(cache=True, parallel=True)
def _forward_view_rows(z, v, i, j, r_i0, r_i1, r_w0, r_w1, out):
    """``out[i, j, k]`` = row tables of ``(v, k)`` applied to ``z`` (view ``v``), all ``k``."""
    s_count = out.shape[2]
    for k in prange(s_count):
        row = out[i, j, k]
        _combine_rows(z, v, k, r_i0, r_i1, r_w0, r_w1, row.reshape(row.size))


@njit(cache=True, parallel=True)
def _adjoint_view_rows(res, v, i, j, r_i0, r_i1, r_w0, r_w1, base, zt):
    """Spread every ray row ``res[i, j, k]`` of view ``v`` onto ``zt`` (chunk ``ch`` onto
    ``zt[ch]``)."""
    chunks = zt.shape[0]
    s_count = res.shape[2]
    for ch in prange(chunks):
        for k in range(ch * s_count // chunks, (ch + 1) * s_count // chunks):
            row = res[i, j, k]
            _spread_rows(row.reshape(row.size), v, k, r_i0, r_i1, r_w0, r_w1, zt[ch], base[ch])


@njit(cache=True)
def forward_views_kernel(alpha, r_i0, r_i1, r_w0, r_w1, c_i0, c_i1, c_w0, c_w1, base, stop, z,
                         out):
    """``out = P alpha`` with per-view tables (see the section comment)."""
    u_count, v_count = out.shape[0], out.shape[1]
    for i in range(u_count):
        for j in range(v_count):
            v = i * v_count + j
            _resample_view(alpha, v, c_i0, c_i1, c_w0, c_w1, base, stop, z)
            _forward_view_rows(z, v, i, j, r_i0, r_i1, r_w0, r_w1, out)


@njit(cache=True)
def adjoint_views_kernel(res, r_i0, r_i1, r_w0, r_w1, c_i0, c_i1, c_w0, c_w1, base, stop, zt, g):
    """``g = Pᵀ res`` with per-view tables; ``zt`` as in :func:`optimize.kernels.adjoint_kernel`."""
    g[:] = 0
    zt[:] = 0
    u_count, v_count = res.shape[0], res.shape[1]
    for i in range(u_count):
        for j in range(v_count):
            v = i * v_count + j
            _adjoint_view_rows(res, v, i, j, r_i0, r_i1, r_w0, r_w1, base, zt)
            _scatter_view(zt, v, c_i0, c_i1, c_w0, c_w1, base, stop, g)


@njit(cache=True, parallel=True)
def _pass_view_rows(z, target, linear, v, i, j, r_i0, r_i1, r_w0, r_w1, c_w0, c_w1, reduction,
                    taylor, log_bits, series, amax, base, zt, bits, stats):
    """The fused SART work of view ``v = (i, j)``, per ray row (see
    :func:`optimize.kernels._pass_rows`)."""
    chunks = zt.shape[0]
    s_count, t_count, chans = linear.shape[2], linear.shape[3], linear.shape[4]
    size = t_count * chans
    for ch in prange(chunks):
        q = np.empty(size, dtype=z.dtype)
        e = np.empty(size, dtype=z.dtype)
        inv = np.empty(size, dtype=z.dtype)
        rsum = np.empty(t_count, dtype=z.dtype)
        ay = np.full(z.shape[0], -1.0, dtype=z.dtype)
        tg = np.empty(size, dtype=z.dtype)
        sse = 0.0
        wres = 0.0
        for k in range(ch * s_count // chunks, (ch + 1) * s_count // chunks):
            _combine_rows(z, v, k, r_i0, r_i1, r_w0, r_w1, q)
            exp_neg(q, reduction, taylor, e, bits[ch])
            sse += _squared_error(e, linear[i, j, k].reshape(size))
            _inverse_row_sums(v, k, v, r_w0, r_w1, c_w0, c_w1, ay, rsum, inv)
            if target is None:
                log_target(linear[i, j, k].reshape(size), inv, amax, log_bits, series, tg,
                           bits[ch])
                wres += _weighted_residual(q, tg, inv)
            else:
                wres += _weighted_residual(q, target[i, j, k].reshape(size), inv)
            _spread_rows(q, v, k, r_i0, r_i1, r_w0, r_w1, zt[ch], base[ch])
        stats[ch, 0] += sse
        stats[ch, 1] += wres


@njit(cache=True)
def sart_pass_views_kernel(alpha, target, linear, r_i0, r_i1, r_w0, r_w1, c_i0, c_i1, c_w0, c_w1,
                           base, stop, reduction, taylor, log_bits, series, amax, z, zt, bits, g,
                           stats):
    """One fused SART pass with per-view tables (as :func:`optimize.kernels.sart_pass_kernel`)."""
    g[:] = 0
    zt[:] = 0
    stats[:] = 0
    u_count, v_count = linear.shape[0], linear.shape[1]
    for i in range(u_count):
        for j in range(v_count):
            v = i * v_count + j
            _resample_view(alpha, v, c_i0, c_i1, c_w0, c_w1, base, stop, z)
            _pass_view_rows(z, target, linear, v, i, j, r_i0, r_i1, r_w0, r_w1, c_w0, c_w1,
                            reduction, taylor, log_bits, series, amax, base, zt, bits, stats)
            _scatter_view(zt, v, c_i0, c_i1, c_w0, c_w1, base, stop, g)


@njit(cache=True, parallel=True)
def _transmittance_view_rows(z, linear, v, i, j, r_i0, r_i1, r_w0, r_w1, c_w0, c_w1, reduction,
                             taylor, weighted, base, zt, zt_curv, bits, stats):
    """The fused transmittance work of view ``v = (i, j)``, per ray row (see
    :func:`optimize.kernels._transmittance_rows`)."""
    chunks = zt.shape[0]
    s_count, t_count, chans = linear.shape[2], linear.shape[3], linear.shape[4]
    size = t_count * chans
    for ch in prange(chunks):
        q = np.empty(size, dtype=z.dtype)
        e = np.empty(size, dtype=z.dtype)
        inv = np.zeros(size, dtype=z.dtype)
        rsum = np.empty(t_count, dtype=z.dtype)
        ay = np.full(z.shape[0], -1.0, dtype=z.dtype)
        sse = 0.0
        for k in range(ch * s_count // chunks, (ch + 1) * s_count // chunks):
            _combine_rows(z, v, k, r_i0, r_i1, r_w0, r_w1, q)
            exp_neg(q, reduction, taylor, e, bits[ch])
            if weighted or zt_curv is not None:
                _inverse_row_sums(v, k, v, r_w0, r_w1, c_w0, c_w1, ay, rsum, inv)
            if zt_curv is not None:
                _curvature_rows(e, inv, weighted, q)
                _spread_rows(q, v, k, r_i0, r_i1, r_w0, r_w1, zt_curv[ch], base[ch])
            sse += _transmittance_residual(e, linear[i, j, k].reshape(size), inv, weighted, q)
            _spread_rows(q, v, k, r_i0, r_i1, r_w0, r_w1, zt[ch], base[ch])
        stats[ch, 0] += sse


@njit(cache=True)
def transmittance_pass_views_kernel(alpha, linear, r_i0, r_i1, r_w0, r_w1, c_i0, c_i1, c_w0, c_w1,
                                    base, stop, reduction, taylor, weighted, z, zt, zt_curv, bits, g,
                                    h, stats):
    """One fused transmittance-domain pass with per-view tables (as
    :func:`transmittance_pass_kernel`)."""
    g[:] = 0
    zt[:] = 0
    stats[:] = 0
    if h is not None:
        h[:] = 0
        zt_curv[:] = 0
    u_count, v_count = linear.shape[0], linear.shape[1]
    for i in range(u_count):
        for j in range(v_count):
            v = i * v_count + j
            _resample_view(alpha, v, c_i0, c_i1, c_w0, c_w1, base, stop, z)
            _transmittance_view_rows(z, linear, v, i, j, r_i0, r_i1, r_w0, r_w1, c_w0, c_w1,
                                     reduction, taylor, weighted, base, zt, zt_curv, bits, stats)
            _scatter_view(zt, v, c_i0, c_i1, c_w0, c_w1, base, stop, g)
            if h is not None:
                _scatter_view(zt_curv, v, c_i0, c_i1, c_w0, c_w1, base, stop, h)
