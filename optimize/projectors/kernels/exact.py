"""Compiled (numba) kernels of the exact (Snell) matrix-free projector.

With a refracting stack the exact crossing of a ray with a layer is not separable per axis
(:mod:`optimize.refraction`): a ray's refracted tangent depends on its full angle.

* **Perspective** rays: the crossing is the radial warp ``x_n = u + (s − u) · g_n(r)`` about
  the camera's foot point ``u`` (``r = |s − u|``), not a per-view affine map. The kernels
  compute every ray's crossing with every layer on the fly, one ray row ``(i, j, k)`` at a
  time, and interpolate (bilinear or nearest, the edge rules of
  :func:`optimize.rays.axis_tables`) in 2-D directly from ``alpha``: per distinct slab index
  ``m`` the factor ``f_m = tan θ_m / tan θ_air = 1 / sqrt(n_m² + (n_m² − 1) r² / D²)`` is
  computed per ray in closed form (one square root per medium and ray; no table, so the
  crossings are exact to float64 rounding, :func:`optimize.refraction.perspective_media`);
  then per layer ``g_n = 1 + Σ_m f_m (L[n, m] − L_s[m]) / Σ_m f_m L_s[m]`` (``L``: path length
  in medium ``m`` from the camera plane to layer ``n``, ``L_s`` to the image plane; exactly 1
  on the image plane): a multiply-add per medium and layer.
* **Oblique** views: every ray of view ``(i, j)`` keeps one direction in every slab, so the
  crossing is a per-(view, layer) shift ``(o_y, o_x)`` (:func:`optimize.refraction.
  oblique_offsets`) that depends on both view indices: separable per view but not per axis.
  The per-axis kernels of :mod:`.separable` run view by view on per-view tables
  (``(U·V, N, pixels)``, their ``per_view`` option); the column step then runs once per view
  instead of once per view column. (The 2-D kernels here handle oblique views too: row sums
  use them.)

Positions are computed in float64 (as the explicit exact matrix is), weights in the solve's
dtype; a ray's cell on a layer is an unsigned offset into the flat layer plus four weights, its
steps to the neighbouring column and row are the same for every ray (:func:`_weights`), and
offsets and weights are computed once per ray row and shared by the gather and the scatter of
the fused passes. The forward projection runs in parallel over ranges of ray rows; the back
projection over ``chunks`` contiguous ranges of image rows ``k``, chunk ``ch`` spreading into
its own slice ``zt[ch]`` (layer rows ``base[ch, n] …``), which :func:`_reduce_chunks` adds into
the result, so no two threads write the same memory. The per-ray work of the fused passes is
the one every matrix-free kernel shares, :func:`~.fused.fused_row`.

The exact ray description is passed as one tuple, ``ray = (mode, ys, xs, oy, ox, cy, cx, lz,
ls, n2, inv_d2, axes, nearest, pose, posed)`` (:meth:`optimize.refraction.ExactRays.args`).
Layers at a pose (offset, rotation, scale of the sheet as assembled) have their crossings'
pixel coordinates mapped to the sheet's by a per-layer affine map (:func:`_pose_coordinates`)
before the weights: the 2-D path of rotated layers, for every ray model (the paraxial and air
models run as straight rays, :func:`optimize.refraction.ray_display`).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba import njit, prange

from optimize.projectors.kernels.fused import SART, fused_row, row_scratch
from optimize.projectors.kernels.vec4 import add4, add_to4, fma4, load4, scale4, store3
from optimize.refraction import OBLIQUE


@njit(cache=True, nogil=True)
def _steps(axes, chans, nearest):
    """The steps ``(sx, sy)`` (``uint32``) from a cell's top-left corner ``o`` to its right and
    lower neighbours in a flat layer (``(H·W·C,)``): ``C`` and ``W·C``, or 0 where the layer has
    a single column (row) or the weights are nearest."""
    rows = np.int64(axes[2])
    cols = np.int64(axes[5])
    sx = np.uint32(chans if cols > 1 and not nearest else 0)
    sy = np.uint32(cols * chans if rows > 1 and not nearest else 0)
    return sx, sy


@njit(cache=True, nogil=True)
def _weights(n, py, px, rows, cols, chans, nearest, off, w00, w01, w10, w11):
    """Offsets and weights on layer ``n`` of the rays at the continuous pixel coordinates
    ``(py[l], px[l])``, by the rules of ``axis_tables``; a ray outside the layer on either axis
    gets zero weights (and a valid offset).

    Bilinear: ray ``l`` reads the flat layer ``a = alpha[n]`` (``(H·W·C,)``) as
    ``w00 a[o] + w01 a[o + sx] + w10 a[o + sy] + w11 a[o + sy + sx]`` (``+ c`` per channel;
    ``o = (y0 · W + x0) · C``, steps from :func:`_steps`): the cell's corner ``(y0, x0)`` is kept
    inside the layer (``y0 ≤ H − 2``), so a coordinate clamped to the edge pixel puts all its
    weight on that pixel through the weight of the cell's far corner (``ry = 1``) instead of a
    zero step — the same entries of ``P`` as ``axis_tables``' repeated index, and every cell
    spans two rows and two columns (one where the layer has one). Nearest: ``w00`` only.
    Branch-free, so the loop vectorises; the weights are computed in their own dtype.
    """
    lo = -0.5 - 1e-9
    hi_y = rows - 0.5 + 1e-9
    hi_x = cols - 0.5 + 1e-9
    top_y = rows - 1.0
    top_x = cols - 1.0
    zero = w00.dtype.type(0)
    one = w00.dtype.type(1)
    row = np.uint32(cols) * np.uint32(chans)
    ch = np.uint32(chans)
    if nearest:
        for l in range(py.size):
            y = py[l]
            x = px[l]
            hit = (y >= lo) & (y <= hi_y) & (x >= lo) & (x <= hi_x)
            iy = np.uint32(min(max(np.floor(y + 0.5), 0.0), top_y))
            ix = np.uint32(min(max(np.floor(x + 0.5), 0.0), top_x))
            off[n, l] = iy * row + ix * ch
            w00[n, l] = one if hit else zero
            w01[n, l] = zero
            w10[n, l] = zero
            w11[n, l] = zero
        return
    cell_y = max(top_y - 1.0, 0.0)
    cell_x = max(top_x - 1.0, 0.0)
    irow = np.int32(row)
    ich = np.int32(ch)
    for l in range(py.size):
        y = py[l]
        x = px[l]
        hit = (y >= lo) & (y <= hi_y) & (x >= lo) & (x <= hi_x)
        yc = min(max(y, 0.0), top_y)
        xc = min(max(x, 0.0), top_x)
        y0 = min(np.floor(yc), cell_y)
        x0 = min(np.floor(xc), cell_x)
        ry = w00.dtype.type(yc - y0)
        rx = w00.dtype.type(xc - x0)
        off[n, l] = np.uint32(np.int32(y0) * irow + np.int32(x0) * ich)  # int32: vectorises
        h = one if hit else zero
        a = h * (one - ry)
        b = h * ry
        w00[n, l] = a * (one - rx)
        w01[n, l] = a * rx
        w10[n, l] = b * (one - rx)
        w11[n, l] = b * rx


@njit(cache=True, nogil=True, error_model="numpy")  # no zero-division branch: vectorises
def _ray_factors(mode, i, j, k, ys, xs, cy, cx, ls, n2, inv_d2, fbuf):
    """Perspective ray row ``(i, j, k)``: per ray the factor of every slab medium in closed
    form, ``f_m = 1 / sqrt(n_m² + (n_m² − 1) t²)`` with ``t² = |s − u|² / D²`` (``inv_d2 =
    1 / D²``, ``n2`` the squared indices), into rows ``0 … M − 2`` of ``fbuf`` (air has
    ``f = 1``), and ``1 / Σ_m f_m ls[m]`` into row ``M`` (``M = ls.size``). Oblique: nothing."""
    if mode == OBLIQUE:
        return
    media = ls.size
    t_count = xs.size
    dy = ys[k] - cy[i]
    dy2 = dy * dy
    cxj = cx[j]
    inv = fbuf[media]
    if media == 2:  # one slab medium (and air): one flat loop, which vectorises
        n2_0 = n2[0]
        n2_1 = n2[0] - 1.0
        ls_0 = ls[0]
        ls_air = ls[1]
        f0 = fbuf[0]
        for l in range(t_count):
            dx = xs[l] - cxj
            f = 1.0 / math.sqrt(n2_0 + n2_1 * ((dy2 + dx * dx) * inv_d2))
            f0[l] = f
            inv[l] = 1.0 / (ls_air + f * ls_0)
        return
    t2 = fbuf[media + 1]  # scratch here (the coordinates overwrite it)
    for l in range(t_count):
        dx = xs[l] - cxj
        t2[l] = (dy2 + dx * dx) * inv_d2
        inv[l] = ls[media - 1]
    for m in range(media - 1):  # medium by medium, each loop flat
        fm = fbuf[m]
        a = n2[m]
        b = n2[m] - 1.0
        lm = ls[m]
        for l in range(t_count):
            f = 1.0 / math.sqrt(a + b * t2[l])
            fm[l] = f
            inv[l] += f * lm
    for l in range(t_count):
        inv[l] = 1.0 / inv[l]


@njit(cache=True, nogil=True)
def _layer_coordinates(mode, i, j, k, n, ys, xs, oy, ox, cy, cx, lz, ls, axes, fbuf):
    """Continuous pixel coordinates of ray row ``(i, j, k)`` on layer ``n`` into rows
    ``M + 1`` (``y``) and ``M + 2`` (``x``) of ``fbuf`` (after :func:`_ray_factors`).

    ``axes = (half_h, scale_y, rows, half_w, scale_x, cols)`` (float64): a position ``y`` mm
    maps to ``(y + half_h) · scale_y − 0.5``. Perspective: ``g_n = 1 + Σ_m f_m lz[n, m] /
    Σ_m f_m ls[m]`` and the crossing ``u + (s − u) g_n``; oblique: ``s + (o_y, o_x)[i, j, n]``.
    """
    half_h, scale_y, _rows, half_w, scale_x, _cols = axes
    media = ls.size
    t_count = xs.size
    py = fbuf[media + 1]
    px = fbuf[media + 2]
    if mode == OBLIQUE:
        y = (ys[k] + oy[i, j, n] + half_h) * scale_y - 0.5
        o = ox[i, j, n]
        for l in range(t_count):  # (x + W/2) · scale − 1/2, x = x_s + o: as axis_tables
            py[l] = y
            px[l] = ((xs[l] + o) + half_w) * scale_x - 0.5
        return
    cxj = cx[j]
    inv = fbuf[media]
    air = lz[n, media - 1]
    # (u + (s − u) g + half) · scale − 0.5 as base + ((s − u) · scale) · g
    y_base = (cy[i] + half_h) * scale_y - 0.5
    x_base = (cxj + half_w) * scale_x - 0.5
    dys = (ys[k] - cy[i]) * scale_y
    if media == 2:
        glass = lz[n, 0]
        f0 = fbuf[0]
        for l in range(t_count):
            g = 1.0 + (air + f0[l] * glass) * inv[l]
            py[l] = y_base + dys * g
            px[l] = x_base + ((xs[l] - cxj) * scale_x) * g
    else:
        for l in range(t_count):
            num = air
            for m in range(media - 1):
                num += fbuf[m, l] * lz[n, m]
            g = 1.0 + num * inv[l]
            py[l] = y_base + dys * g
            px[l] = x_base + ((xs[l] - cxj) * scale_x) * g


@njit(cache=True, nogil=True)
def _pose_coordinates(pose, n, py, px):
    """The pixel coordinates ``(py, px)`` on layer ``n`` as its sheet at its pose reads them:
    ``py' = a_yy py + a_yx px + b_y`` (and so for ``px``) with ``pose[n] = (a_yy, a_yx, b_y,
    a_xy, a_xx, b_x)`` (:func:`optimize.poses.pixel_affines`), in place."""
    a_yy, a_yx, b_y = pose[n, 0], pose[n, 1], pose[n, 2]
    a_xy, a_xx, b_x = pose[n, 3], pose[n, 4], pose[n, 5]
    for l in range(py.size):
        y = py[l]
        x = px[l]
        py[l] = a_yy * y + a_yx * x + b_y
        px[l] = a_xy * y + a_xx * x + b_x


@njit(cache=True, nogil=True)
def _positions(ray, i, j, k, chans, off, w00, w01, w10, w11, fbuf):
    """Offsets and weights (:func:`_weights`) of ray row ``(i, j, k)`` of ``ray`` on every
    layer, ``(N, T)``, for layers of ``chans`` channels, at the crossings of
    :func:`_layer_coordinates`. A ray that misses a layer (either axis) gets zero weights
    there. ``fbuf`` is ``(M + 3, T)`` float64 scratch."""
    mode, ys, xs, oy, ox, cy, cx, lz, ls, n2, inv_d2, axes, nearest, pose, posed = ray
    n_layers = off.shape[0]
    rows, cols = axes[2], axes[5]
    media = ls.size
    _ray_factors(mode, i, j, k, ys, xs, cy, cx, ls, n2, inv_d2, fbuf)
    for n in range(n_layers):
        _layer_coordinates(mode, i, j, k, n, ys, xs, oy, ox, cy, cx, lz, ls, axes, fbuf)
        if posed:
            _pose_coordinates(pose, n, fbuf[media + 1], fbuf[media + 2])
        _weights(n, fbuf[media + 1], fbuf[media + 2], rows, cols, chans, nearest, off, w00, w01,
                 w10, w11)


@njit(cache=True, nogil=True)
def _ray_row(ijk, v_count, s_count):
    """Ray row ``(i, j, k)`` of the flat ray-row index ``ijk = (i·V + j)·S + k``."""
    i = ijk // (v_count * s_count)
    rest = ijk - i * v_count * s_count
    j = rest // s_count
    return i, j, rest - j * s_count


@njit(cache=True, parallel=True)
def crossings_kernel(ray, out_y, out_x):
    """The continuous layer-pixel coordinates the kernels compute for every ray and layer,
    ``out_y[i, j, k, l, n]`` and ``out_x`` (``(U, V, S, T, N)`` float64; pixel ``p``'s centre
    is ``p``): the crossings behind every weight, for checks against the exact trace."""
    mode, ys, xs, oy, ox, cy, cx, lz, ls, n2, inv_d2, axes, _nearest, pose, posed = ray
    u_count, v_count, s_count, t_count, n_layers = out_y.shape
    media = ls.size
    for ijk in prange(u_count * v_count * s_count):
        i, j, k = _ray_row(ijk, v_count, s_count)
        fbuf = np.zeros((media + 3, t_count), dtype=np.float64)
        _ray_factors(mode, i, j, k, ys, xs, cy, cx, ls, n2, inv_d2, fbuf)
        for n in range(n_layers):
            _layer_coordinates(mode, i, j, k, n, ys, xs, oy, ox, cy, cx, lz, ls, axes, fbuf)
            if posed:
                _pose_coordinates(pose, n, fbuf[media + 1], fbuf[media + 2])
            for l in range(t_count):
                out_y[i, j, k, l, n] = fbuf[media + 1, l]
                out_x[i, j, k, l, n] = fbuf[media + 2, l]


@njit(cache=True, nogil=True, fastmath=True)
def _gather(af, chans, lanes, off, sx, sy, w00, w01, w10, w11, nearest, q, rs, q4):
    """``q[l·C + c] = Σ_n`` the interpolated layer ``af[n]`` (flat ``(N, H·W·lanes)``) at the
    row's crossings; ``rs[l]`` the ray's row sum (``Σ`` of its weights: the layers it
    crosses). Offsets are unsigned, so no index needs a negative-wraparound check. RGB in
    four lanes goes to :func:`_gather4`, through ``q4`` (``(T·4,)`` scratch)."""
    if lanes == 4 and chans == 3:
        _gather4(af, off, sx, sy, w00, w01, w10, w11, q4, q, rs)
        return
    n_layers, t_count = off.shape
    q[:] = 0
    rs[:] = 0
    for n in range(n_layers):
        a = af[n]
        for l in range(t_count):
            rs[l] += (w00[n, l] + w01[n, l]) + (w10[n, l] + w11[n, l])
        if nearest:
            for l in range(t_count):
                w = w00[n, l]
                o = off[n, l]
                for c in range(chans):
                    q[l * chans + c] += w * a[o + c]
        else:
            for l in range(t_count):
                wa = w00[n, l]
                wb = w01[n, l]
                wc = w10[n, l]
                wd = w11[n, l]
                o = off[n, l]
                ox = o + sx
                oy = o + sy
                oxy = oy + sx
                for c in range(chans):
                    q[l * chans + c] += ((wa * a[o + c] + wb * a[ox + c])
                                         + (wc * a[oy + c] + wd * a[oxy + c]))


@njit(cache=True, nogil=True)
def _cell(n, l, off, b, w00, w01, w10, w11):
    """Ray ``l`` on layer ``n``: its weights ``(w00, w01, w10, w11)`` and its cell's offset in
    chunk rows that start at flat offset ``b`` (≥ 0 for a ray with weight: no wraparound
    checks; a miss's offset is not used)."""
    return w00[n, l], w01[n, l], w10[n, l], w11[n, l], np.uint32(off[n, l] - b)


@njit(cache=True, nogil=True, fastmath=True)
def _scatter(res, chans, lanes, off, sx, sy, w00, w01, w10, w11, nearest, zf, shift, r4):
    """Spread ``res[l·C + c]`` onto the flat chunk rows ``zf[n]`` (``(N, rows·W·C)``, layer
    row ``base[n]`` first; ``shift[n] = base[n]·W·C``): the transpose of :func:`_gather`
    (rays with zero weight on a layer leave it untouched).

    Bilinear with one channel: neighbouring rays of a row cross a layer about one pixel
    apart, so ray ``l``'s right column is usually ray ``l + 1``'s left one. A plain scatter then
    adds into memory it has just written (each add waits for the previous store); instead the
    two columns of the current cell are held in registers and a column is written once no later
    ray of the run reads it (:func:`_scatter_carry1`, one channel): half the stores,
    no store-to-load chain. RGB in four lanes (``zf`` four-lane rows) goes to
    :func:`_scatter4`, through ``r4`` (``(T·4,)`` scratch).
    """
    if lanes == 4 and chans == 3:
        _pad_row(res, r4)
        _scatter4(r4, off, sx, sy, w00, w01, w10, w11, zf, shift)
        return
    if not nearest and chans == 1:
        _scatter_carry1(res, off, sx, sy, w00, w01, w10, w11, zf, shift)
        return
    n_layers, t_count = off.shape
    for n in range(n_layers):
        zn = zf[n]
        b = shift[n]
        for l in range(t_count):
            wa, wb, wc, wd, o = _cell(n, l, off, b, w00, w01, w10, w11)
            if (wa + wb) + (wc + wd) == 0:
                continue
            if nearest:
                for c in range(chans):
                    zn[o + c] += wa * res[l * chans + c]
            else:
                ox = o + sx
                oy = o + sy
                oxy = oy + sx
                for c in range(chans):
                    v = res[l * chans + c]
                    zn[o + c] += wa * v
                    zn[ox + c] += wb * v
                    zn[oy + c] += wc * v
                    zn[oxy + c] += wd * v


@njit(cache=True, nogil=True, fastmath=True)
def _scatter_carry1(res, off, sx, sy, w00, w01, w10, w11, zf, shift):
    """:func:`_scatter` for one channel, bilinear: the pending cell (offset ``p``) holds its
    left column in ``a0`` (row ``y0``) and ``b0`` (row ``y0 + 1``), its right column in ``c0``
    and ``d0``. A ray on the same cell adds to all four; a ray one column on writes the left
    column and shifts the right one over; any other ray writes the whole cell."""
    n_layers, t_count = off.shape
    zero = res.dtype.type(0)
    for n in range(n_layers):
        zn = zf[n]
        b = shift[n]
        p = np.uint32(0)
        live = False
        a0 = b0 = c0 = d0 = zero
        for l in range(t_count):
            wa, wb, wc, wd, o = _cell(n, l, off, b, w00, w01, w10, w11)
            if (wa + wb) + (wc + wd) == 0:
                continue
            v = res[l]
            if live and o == p:
                a0 += wa * v
                b0 += wc * v
                c0 += wb * v
                d0 += wd * v
                continue
            if live:
                zn[p] += a0
                zn[p + sy] += b0
            if live and o == p + sx:
                a0 = c0 + wa * v
                b0 = d0 + wc * v
            else:
                if live:
                    zn[p + sx] += c0
                    zn[p + sx + sy] += d0
                a0 = wa * v
                b0 = wc * v
            c0 = wb * v
            d0 = wd * v
            p = o
            live = True
        if live:
            zn[p] += a0
            zn[p + sy] += b0
            zn[p + sx] += c0
            zn[p + sx + sy] += d0


# ---------------------------------------------------------------------------- RGB in vectors
#
# Three channels, bilinear: the layers are copied into four lanes per pixel (RGB and a zero
# pad, :func:`_pad_layers`), the chunks spread into four-lane rows, and a tap is one vector
# load and multiply-add (:mod:`optimize.projectors.kernels.vec4`) instead of three of each.


@njit(cache=True, nogil=True)
def _lanes(chans, nearest):
    """Floats per pixel of the layer-side buffers: 4 for bilinear RGB (vectors), else ``chans``."""
    return 4 if chans == 3 and not nearest else chans


def lanes(chans: int, nearest: bool) -> int:
    """Floats per pixel of the layer-side buffers of the kernels (see :func:`_lanes`)."""
    return int(_lanes(chans, nearest))


@njit(cache=True, parallel=True)
def _pad_layers(alpha, a4):
    """``a4`` (``(N, H·W·4)``) = ``alpha`` (``(N, H, W, 3)``) with a zero fourth lane."""
    n_layers, height, width = alpha.shape[0], alpha.shape[1], alpha.shape[2]
    zero = a4.dtype.type(0)
    for ny in prange(n_layers * height):
        n = ny // height
        y = ny - n * height
        src = alpha[n, y]
        dst = a4[n, y * width * 4:(y + 1) * width * 4]
        for x in range(width):
            dst[4 * x] = src[x, 0]
            dst[4 * x + 1] = src[x, 1]
            dst[4 * x + 2] = src[x, 2]
            dst[4 * x + 3] = zero


@njit(cache=True)
def _layers(alpha, a4, lanes):
    """The layers as the gather reads them, flat ``(N, H·W·lanes)``: ``alpha`` itself, or its
    four-lane copy in ``a4`` (filled here) when ``lanes`` is 4."""
    n_layers = alpha.shape[0]
    if lanes == 4:
        _pad_layers(alpha, a4)
        return a4.reshape(n_layers, a4.size // n_layers)
    return alpha.reshape(n_layers, alpha.size // n_layers)


@njit(cache=True, nogil=True, fastmath=True)
def _gather4(af, off, sx, sy, w00, w01, w10, w11, q4, q, rs):
    """:func:`_gather` for RGB in four lanes (``af`` ``(N, H·W·4)``): layer by layer into the
    four-lane rows ``q4`` (``(T·4,)``), then ``q[3l : 3l + 3]``. Layer-major, the rays of a
    layer are independent (no dependency chain over the layers) and a layer's rows are the only
    arrays in use (no register spills). Misses have zero weights and a valid offset: no branch."""
    n_layers, t_count = off.shape
    q4[:] = 0
    rs[:] = 0
    for n in range(n_layers):
        a, on = af[n], off[n]
        wa, wb, wc, wd = w00[n], w01[n], w10[n], w11[n]
        for l in range(t_count):
            rs[l] += (wa[l] + wb[l]) + (wc[l] + wd[l])
        for l in range(t_count):
            o = on[l]
            oy = o + sy
            top = fma4(load4(a, o + sx), wb[l], scale4(load4(a, o), wa[l]))
            bottom = fma4(load4(a, oy + sx), wd[l], scale4(load4(a, oy), wc[l]))
            add_to4(q4, 4 * l, add4(top, bottom))
    for l in range(t_count):
        store3(q, 3 * l, load4(q4, 4 * l))


@njit(cache=True, nogil=True)
def _pad_row(res, r4):
    """``r4[4l : 4l + 4] = (res[3l], res[3l + 1], res[3l + 2], 0)``."""
    zero = r4.dtype.type(0)
    for l in range(res.size // 3):
        r4[4 * l] = res[3 * l]
        r4[4 * l + 1] = res[3 * l + 1]
        r4[4 * l + 2] = res[3 * l + 2]
        r4[4 * l + 3] = zero


@njit(cache=True, nogil=True, fastmath=True)
def _scatter4(r4, off, sx, sy, w00, w01, w10, w11, zf, shift):
    """:func:`_scatter` for RGB in four-lane vectors: ``r4`` the rays' values (``(T·4,)``),
    ``zf[n]`` four-lane chunk rows. A plain four-tap add per ray and layer (misses skipped:
    their offsets may lie outside the chunk's rows); with one vector per tap, the carried cells
    of a register-carried scatter (:func:`_scatter_carry1`, one channel) cost more in
    mispredicted branches than they save in stores."""
    n_layers, t_count = off.shape
    for n in range(n_layers):
        zn, base, on = zf[n], shift[n], off[n]
        wa, wb, wc, wd = w00[n], w01[n], w10[n], w11[n]
        for l in range(t_count):
            if (wa[l] + wb[l]) + (wc[l] + wd[l]) == 0:
                continue
            o = np.uint32(on[l] - base)  # ≥ 0: no wraparound checks
            oy = o + sy
            v = load4(r4, 4 * l)
            add_to4(zn, o, scale4(v, wa[l]))
            add_to4(zn, o + sx, scale4(v, wb[l]))
            add_to4(zn, oy, scale4(v, wc[l]))
            add_to4(zn, oy + sx, scale4(v, wd[l]))


@njit(cache=True, nogil=True, error_model="numpy")  # no zero-division branch: vectorises
def _inverse_sums(rs, chans, inv):
    """``inv[l·C + c] = 1 / rs[l]`` where ``rs[l] > 0``, else 0 (rays that cross no layer)."""
    one = rs.dtype.type(1)
    zero = rs.dtype.type(0)
    if chans == 3:
        for l in range(rs.size):
            r = rs[l]
            w = one / r if r > 0 else zero
            inv[3 * l] = w
            inv[3 * l + 1] = w
            inv[3 * l + 2] = w
        return
    for l in range(rs.size):
        r = rs[l]
        w = one / r if r > 0 else zero
        for c in range(chans):
            inv[l * chans + c] = w


@njit(cache=True, nogil=True)
def _scratch(n_layers, t_count, dtype_like, ray, chans):
    """Per-thread scratch of one ray row of ``ray``: offsets, weights and the slab factors,
    and the cell steps (:func:`_steps`) for layers of ``chans`` lanes."""
    ls, axes, nearest = ray[8], ray[11], ray[12]
    off = np.zeros((n_layers, t_count), dtype=np.uint32)
    w00 = np.zeros((n_layers, t_count), dtype=dtype_like.dtype)
    w01 = np.zeros((n_layers, t_count), dtype=dtype_like.dtype)
    w10 = np.zeros((n_layers, t_count), dtype=dtype_like.dtype)
    w11 = np.zeros((n_layers, t_count), dtype=dtype_like.dtype)
    fbuf = np.zeros((ls.size + 3, t_count), dtype=np.float64)
    sx, sy = _steps(axes, chans, nearest)
    return off, sx, sy, w00, w01, w10, w11, fbuf


# ---------------------------------------------------------------------------- setup


@njit(cache=True, parallel=True)
def chunk_rows(ray, views, s_count, n_layers, chunks):
    """Layer rows touched by each chunk of image rows: ``(base, stop)``, each ``(chunks, N)``.

    Chunk ``ch`` owns image rows ``ch·S/chunks ≤ k < (ch+1)·S/chunks`` of every view; its
    rays read (and spread onto) rows ``base[ch, n] ≤ y < stop[ch, n]`` of layer ``n``
    (``base == stop`` where they all miss the layer).
    """
    u_count, v_count = views
    t_count = ray[2].size
    width = np.int64(ray[11][5])
    base = np.zeros((chunks, n_layers), dtype=np.int32)
    stop = np.zeros((chunks, n_layers), dtype=np.int32)
    dummy = np.zeros(1, dtype=np.float32)
    for ch in prange(chunks):
        off, _sx, sy, w00, w01, w10, w11, fbuf = _scratch(n_layers, t_count, dummy, ray, 1)
        first = np.full(n_layers, np.iinfo(np.int32).max, dtype=np.int64)
        last = np.zeros(n_layers, dtype=np.int64)
        for k in range(ch * s_count // chunks, (ch + 1) * s_count // chunks):
            for i in range(u_count):
                for j in range(v_count):
                    _positions(ray, i, j, k, 1, off, w00, w01, w10, w11, fbuf)
                    for n in range(n_layers):
                        for l in range(t_count):
                            if (w00[n, l] + w01[n, l]) + (w10[n, l] + w11[n, l]) > 0:
                                y0 = np.int64(off[n, l]) // width
                                y1 = y0 + (1 if sy > 0 else 0)  # a cell spans both rows
                                first[n] = min(first[n], y0)
                                last[n] = max(last[n], y1 + 1)
        for n in range(n_layers):
            base[ch, n] = min(first[n], last[n])
            stop[ch, n] = last[n]
    return base, stop


def default_tasks(rows: int) -> int:
    """Work items of the forward kernels: ray-row ranges, a few per thread."""
    return max(1, min(rows, 4 * nb.get_num_threads()))


# ---------------------------------------------------------------------------- kernels


@njit(cache=True, parallel=True)
def _forward_tasks(af, lanes, ray, tasks, out):
    """:func:`forward_kernel` on the flat layers ``af`` (``(N, H·W·lanes)``)."""
    u_count, v_count, s_count, t_count, chans = out.shape
    n_layers = af.shape[0]
    nearest = ray[12]
    rows = u_count * v_count * s_count
    for task in prange(tasks):
        off, sx, sy, w00, w01, w10, w11, fbuf = _scratch(n_layers, t_count, af, ray, lanes)
        rs = np.empty(t_count, dtype=af.dtype)
        q4 = np.empty(4 * t_count, dtype=af.dtype)
        for ijk in range(task * rows // tasks, (task + 1) * rows // tasks):
            i, j, k = _ray_row(ijk, v_count, s_count)
            _positions(ray, i, j, k, lanes, off, w00, w01, w10, w11, fbuf)
            row = out[i, j, k]
            _gather(af, chans, lanes, off, sx, sy, w00, w01, w10, w11, nearest,
                    row.reshape(t_count * chans), rs, q4)


@njit(cache=True)
def forward_kernel(alpha, a4, ray, tasks, out):
    """``out[i, j, k, l, c] = (P alpha)`` for every ray, in parallel over ``tasks`` ranges of
    ray rows ``(i, j, k)``; ``a4`` (``(N, H·W·4)``) is the four-lane scratch of bilinear RGB
    (:func:`lanes`; any array otherwise)."""
    lanes = _lanes(out.shape[4], ray[12])
    _forward_tasks(_layers(alpha, a4, lanes), lanes, ray, tasks, out)


@njit(cache=True, parallel=True)
def row_sums_kernel(ray, n_layers, tasks, out):
    """``out[i, j, k, l]``: the sum of ``P``'s entries of every ray (the layers it crosses)."""
    u_count, v_count, s_count, t_count = out.shape
    rows = u_count * v_count * s_count
    for task in prange(tasks):
        off, _sx, _sy, w00, w01, w10, w11, fbuf = _scratch(n_layers, t_count, out, ray, 1)
        for ijk in range(task * rows // tasks, (task + 1) * rows // tasks):
            i, j, k = _ray_row(ijk, v_count, s_count)
            _positions(ray, i, j, k, 1, off, w00, w01, w10, w11, fbuf)
            for l in range(t_count):
                acc = out.dtype.type(0)
                for n in range(n_layers):
                    acc += (w00[n, l] + w01[n, l]) + (w10[n, l] + w11[n, l])
                out[i, j, k, l] = acc


@njit(cache=True, parallel=True)
def _reduce_chunks(zt, base, stop, g):
    """``g[n, y] = Σ_ch zt[ch, n, y − base[ch, n]]`` over the chunks owning row ``y`` (``zt``
    may hold more lanes per pixel than ``g`` has channels: the extra ones are dropped)."""
    n_layers, height, width, chans = g.shape
    lanes = zt.shape[4]
    for ny in prange(n_layers * height):
        n = ny // height
        y = ny - n * height
        dst = g[n, y]
        dst[:] = 0
        for ch in range(zt.shape[0]):
            if base[ch, n] <= y < stop[ch, n]:
                src = zt[ch, n, y - base[ch, n]]
                if lanes == chans:
                    dst += src
                else:
                    for x in range(width):
                        for c in range(chans):
                            dst[x, c] += src[x, c]


@njit(cache=True, nogil=True)
def _chunk_view(zt, ch, base):
    """Chunk ``ch``'s rows as flat ``(N, rows·W·lanes)`` (cleared) and its offset shifts."""
    zc = zt[ch]
    zc[:] = 0
    n_layers = zc.shape[0]
    row = zc.shape[2] * zc.shape[3]
    shift = np.empty(n_layers, dtype=np.uint32)
    for n in range(n_layers):
        shift[n] = base[ch, n] * row
    return zc.reshape(n_layers, zc.size // n_layers), shift


@njit(cache=True, parallel=True)
def _adjoint_chunks(res, ray, base, zt):
    """Spread every ray row of ``res`` onto its chunk's slice ``zt[ch]``."""
    chunks = zt.shape[0]
    u_count, v_count, s_count, t_count, chans = res.shape
    n_layers, lanes = zt.shape[1], zt.shape[4]
    nearest = ray[12]
    for ch in prange(chunks):
        off, sx, sy, w00, w01, w10, w11, fbuf = _scratch(n_layers, t_count, zt, ray, lanes)
        r4 = np.empty(4 * t_count, dtype=zt.dtype)
        zf, shift = _chunk_view(zt, ch, base)
        for i in range(u_count):  # view rows outermost: rows (k, j) of one i share layer rows
            for k in range(ch * s_count // chunks, (ch + 1) * s_count // chunks):
                for j in range(v_count):
                    _positions(ray, i, j, k, lanes, off, w00, w01, w10, w11, fbuf)
                    row = res[i, j, k]
                    _scatter(row.reshape(t_count * chans), chans, lanes, off, sx, sy, w00, w01,
                             w10, w11, nearest, zf, shift, r4)


@njit(cache=True)
def adjoint_kernel(res, ray, chunk, zt, g):
    """``g = Pᵀ res``; ``zt`` (``(chunks, N, rows, W, lanes)``, :func:`lanes`) is the chunks'
    scratch, ``chunk = (base, stop)`` from :func:`chunk_rows`."""
    _adjoint_chunks(res, ray, chunk[0], zt)
    _reduce_chunks(zt, chunk[0], chunk[1], g)


@njit(cache=True, parallel=True)
def _fused_chunks(af, target, linear, ray, consts, kind, weighted, base, zt, zt_curv, bits,
                  stats):
    """The fused work, chunk by chunk (see :func:`fused_pass_kernel`); ``af`` the flat layers
    (:func:`_layers`). Per ray row: the crossings, the gather of ``q = P alpha`` and the row
    sums, the shared row body :func:`~.fused.fused_row`, and the rows it leaves spread onto
    the chunk's slices of ``zt`` (and ``zt_curv``, unless it is empty: :func:`~.fused.absent`)."""
    chunks = zt.shape[0]
    u_count, v_count, s_count, t_count, chans = linear.shape
    n_layers, lanes = zt.shape[1], zt.shape[4]
    nearest = ray[12]
    size = t_count * chans
    curvature = zt_curv.shape[0] > 0
    reduction, taylor, log_bits, series, amax = consts  # a parfor takes no nested tuple
    for ch in prange(chunks):
        row_consts = (reduction, taylor, log_bits, series, amax)
        off, sx, sy, w00, w01, w10, w11, fbuf = _scratch(n_layers, t_count, af, ray, lanes)
        q, e, inv, tg, cv = row_scratch(size, af)
        rs = np.empty(t_count, dtype=af.dtype)
        r4 = np.empty(4 * t_count, dtype=af.dtype)
        zf, shift = _chunk_view(zt, ch, base)
        zc = zf
        if curvature:
            zc, _same = _chunk_view(zt_curv, ch, base)
        sse = 0.0
        wres = 0.0
        for i in range(u_count):  # view rows outermost: rows (k, j) of one i share layer rows
            for k in range(ch * s_count // chunks, (ch + 1) * s_count // chunks):
                for j in range(v_count):
                    _positions(ray, i, j, k, lanes, off, w00, w01, w10, w11, fbuf)
                    _gather(af, chans, lanes, off, sx, sy, w00, w01, w10, w11, nearest, q, rs,
                            r4)
                    _inverse_sums(rs, chans, inv)
                    a, b = fused_row(kind, weighted, curvature, q, inv, linear, target,
                                     i, j, k, row_consts, e, tg, cv, bits[ch])
                    sse += a
                    wres += b
                    if curvature:
                        _scatter(cv, chans, lanes, off, sx, sy, w00, w01, w10, w11, nearest, zc,
                                 shift, r4)
                    _scatter(q, chans, lanes, off, sx, sy, w00, w01, w10, w11, nearest, zf,
                             shift, r4)
        stats[ch, 0] += sse
        if kind == SART:
            stats[ch, 1] += wres


@njit(cache=True)
def fused_pass_kernel(alpha, a4, target, linear, ray, consts, kind, weighted, chunk, zt, zt_curv,
                      bits, g, h, stats):
    """One fused pass over all rays with the exact crossings, as
    :func:`.separable.fused_pass_kernel` (``kind``, ``weighted``, ``consts``, ``target`` empty,
    ``h`` with its scratch ``zt_curv``); each ray's row sum comes from its own weights. ``a4``
    and ``zt`` (``(chunks, N, rows, W, lanes)``) are scratch (:func:`lanes`), ``chunk = (base,
    stop)`` from :func:`chunk_rows`, ``bits`` ``(chunks, T·C)`` integer scratch.
    """
    stats[:] = 0
    base, stop = chunk
    af = _layers(alpha, a4, zt.shape[4])
    _fused_chunks(af, target, linear, ray, consts, kind, weighted, base, zt, zt_curv, bits, stats)
    _reduce_chunks(zt, base, stop, g)
    if h.shape[0] > 0:
        _reduce_chunks(zt_curv, base, stop, h)
