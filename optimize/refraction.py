"""Exact ray trace through a refracting stack (Snell's law, flat parallel slabs).

A light field is a set of rays in air: a perspective ray is the straight line from its camera
``(u_y, u_x, Z_u)`` through its image-plane point ``(s_y, s_x, Z_s)``; an oblique ray is the
straight line of air direction ``(tan θ_y, tan θ_x, 1)`` through ``(s_y, s_x, Z_s)``. The
image plane ``Z_s`` (:attr:`optimize.display.Display.image_plane_mm`) is a plane in *air
coordinates*: the ray is straight in air until it reaches the stack's front surface
(:attr:`Display.front_surface_mm`), and ``s`` is where that straight line, continued, crosses
``Z_s`` (wherever the glass lies). At the front surface and at every slab face the ray keeps
its azimuth and bends toward the normal: ``sin θ' = sin θ / n``. With the air tangent
``t = tan θ`` (of the full, not per-axis, angle) the tangent inside is

    ``tan θ' = t / sqrt(n² + (n² − 1) t²)``,

always finite for ``n ≥ 1``: a ray entering from air never meets total internal reflection
(``sin θ' = sin θ / n < 1``). The air tangent is known from the ray itself
(``t = |s − u| / (Z_u − Z_s)`` for a perspective ray), so the trace is closed-form.

Because ``tan θ'`` depends on the full angle, the exact crossings do not separate per axis:
they are computed per ray, shape ``(U, V, S, T, N)``. Two ray models serve the projectors
(:func:`optimize.projectors.make_projector`, option ``refraction``): the *paraxial* one
(``tan θ' ≈ tan θ / n``, each slab an air gap of ``d / n``: the separable per-axis tables,
as fast as air), whose error :func:`paraxial_error` reports, and the *exact* one:
:func:`exact_matrix` builds the exact ``P`` as a ``scipy.sparse`` matrix (explicit projector),
:func:`exact_rays` describes the rays for the matrix-free kernels
(:mod:`optimize.projectors.kernels.exact`): per-view offsets for oblique views
(:func:`oblique_offsets`), the radial warp's path lengths and indices for perspective ones
(:func:`perspective_media`).

Worked example (``tests/optimize/test_refract_trace.py``): a 2 mm glass cover (n = 1.52) and two
4 mm glass gaps, layers at z = −4, 0, +4 mm, front surface at z = 6 mm, image plane at the
physical mid-plane (``Z_s = 0``), camera 300 mm in front of it at x = 0, ray through
s = 30 mm: ``t = 30 / 300 = 0.1``; in air the line reaches the front surface at
``x = 30 · (300 − 6) / 300 = 29.4`` mm; in glass ``tan θ' = 0.1 / sqrt(1.52² + 1.3104 · 0.01)
= 0.0656037``, so the ray moves on outward by ``0.0656037`` mm per mm of depth and crosses the
front layer (z = 4) at ``29.4 + 2 · 0.0656037 = 29.53121`` mm, the middle one at ``29.79362``
mm and the back one at ``30.05604`` mm; the straight air line would have crossed them at 29.6,
30.0 and 30.4 mm.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from optimize.display import Display
from optimize.lightfield import Geometry, ObliqueGeometry, PerspectiveGeometry
from optimize.poses import pixel_affines, sheet_positions
from optimize.rays import Interpolation, axis_tables, crossings, image_coordinates

if TYPE_CHECKING:  # scipy is imported where it is used (explicit matrices only)
    import scipy.sparse as sp

#: :attr:`ExactRays.mode` of oblique views (per-view offsets, separable per view).
OBLIQUE = 0
#: :attr:`ExactRays.mode` of perspective rays (the radial warp about each camera's foot point).
PERSPECTIVE = 1


def refracted_tangent(tangent: np.ndarray | float, index: np.ndarray | float) -> np.ndarray:
    """``tan θ'`` inside a medium of ``index`` (≥ 1) for a ray of ``tan θ`` in air (Snell).

    ``tan θ' = t / sqrt(n² + (n² − 1) t²)``; equals ``tan(asin(sin θ / n))``.
    """
    t = np.asarray(tangent, dtype=np.float64)
    n = np.asarray(index, dtype=np.float64)
    return t / np.sqrt(n * n + (n * n - 1.0) * t * t)


def _slab_lengths(display: Display, z_a: np.ndarray, z_b: float) -> tuple[np.ndarray, np.ndarray]:
    """Length of the path between depths ``z_a`` (array, ≤ ``z_b``) and ``z_b`` in every medium.

    Returns ``(lengths of shape (*z_a.shape, M), index of shape (M,))``: the stack's slabs
    (cover, gaps front to back) and, last, air (index 1) for the rest.
    """
    za = np.asarray(z_a, dtype=np.float64)[..., None]
    if display.stack is None:
        lo = hi = n = np.zeros(0)
    else:
        lo, hi, n = display.stack.slabs_z(display.resolved_depths_mm)
    inside = np.clip(np.minimum(hi, z_b) - np.maximum(lo, za), 0.0, None)
    air = (z_b - za[..., 0]) - inside.sum(axis=-1)
    return np.concatenate([inside, air[..., None]], axis=-1), np.concatenate([n, [1.0]])


def trace_oblique(tan_y: np.ndarray, tan_x: np.ndarray, ys: np.ndarray, xs: np.ndarray,
                  display: Display, z: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact crossings of oblique rays with the planes ``z`` (default: the layers).

    Parameters
    ----------
    tan_y, tan_x
        Air tangents per view row ``(U,)`` and view column ``(V,)``.
    ys, xs
        Image-plane coordinates (mm) of the image rows ``(S,)`` and columns ``(T,)``.
    display
        Display with its stack (``None``: air).
    z
        Physical depths of the planes (default: the layers), shape ``(N,)``.

    Returns
    -------
    y, x
        Crossings in mm, each of shape ``(U, V, S, T, N)`` (float64).
    """
    oy, ox = oblique_offsets(tan_y, tan_x, display, z)
    y = ys[None, None, :, None, None] + oy[:, :, None, None, :]
    x = xs[None, None, None, :, None] + ox[:, :, None, None, :]
    y, x = np.broadcast_arrays(y, x)
    return np.ascontiguousarray(y), np.ascontiguousarray(x)


def oblique_offsets(tan_y: np.ndarray, tan_x: np.ndarray, display: Display,
                    z: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact lateral offsets ``(o_y, o_x)``, each ``(U, V, N)`` mm, of oblique views.

    Every ray of view ``(i, j)`` has the same air direction, hence the same refracted direction
    in every slab: it crosses plane ``z_n`` at ``(y_s + o_y[i, j, n], x_s + o_x[i, j, n])``, a
    per-view shift. From a plane ``z_top`` in air in front of the stack (and of ``Z_s``), where
    the straight air line is at ``s + (z_top − Z_s) · tan θ``, the ray travels ``L_m tan θ_m``
    sideways in each medium on the way down to ``z_n``:
    ``o = tan θ · h_n(t)``, ``h_n(t) = (z_top − Z_s) − Σ_m L_m / sqrt(n_m² + (n_m² − 1) t²)``
    with ``t = hypot(tan θ_y, tan θ_x)`` (``h_n = z_n − Z_s`` in air): both offsets depend on
    both view indices, so the exact crossings are per-view affine but not separable per axis.
    """
    height, lengths, n = oblique_media(display, z)  # (N, M), (M,)
    a = np.asarray(tan_y, dtype=np.float64)[:, None]
    b = np.asarray(tan_x, dtype=np.float64)[None, :]
    t = np.hypot(a, b)  # (U, V)
    inv = 1.0 / np.sqrt(n * n + (n * n - 1.0) * (t * t)[..., None])  # (U, V, M)
    h = height - inv @ lengths.T  # (U, V, N): lateral travel per unit air tangent
    return np.ascontiguousarray(a[..., None] * h), np.ascontiguousarray(b[..., None] * h)


def oblique_media(display: Display, z: np.ndarray | None = None
                  ) -> tuple[float, np.ndarray, np.ndarray]:
    """What the oblique offsets need (:func:`oblique_offsets`): ``(z_top − Z_s, L, n)``.

    ``z_top`` is a plane in air in front of the stack, of ``Z_s`` and of the planes ``z``
    (default: the layers); ``L`` ``(N, M)`` the path length from ``z_top`` down to every plane
    in each medium (the stack's slabs, then air, index 1) and ``n`` ``(M,)`` their indices. A
    view of air tangents ``(a, b)`` (``t = hypot(a, b)``) crosses plane ``k`` at
    ``s + (a, b) · h_k``, ``h_k = (z_top − Z_s) − Σ_m L[k, m] / sqrt(n_m² + (n_m² − 1) t²)``
    (the workbench's preview evaluates this per frame).
    """
    z = display.layer_z if z is None else np.asarray(z, dtype=np.float64)
    z_s = float(display.resolved_image_plane_mm)
    z_top = float(max(display.front_surface_mm, z_s, float(np.max(z))))
    lengths, n = _slab_lengths(display, z, z_top)
    return z_top - z_s, lengths, n


def _air_lengths(display: Display, distance_mm: float) -> np.ndarray:
    """Path lengths per medium (the stack's slabs, then air) of the straight air line from the
    camera plane to the image plane: all ``distance_mm`` in air, shape ``(M,)``."""
    m = 1 + (0 if display.stack is None else 1 + len(display.stack.gaps))
    out = np.zeros(m)
    out[-1] = distance_mm
    return out


def trace_perspective(cam_y: np.ndarray, cam_x: np.ndarray, ys: np.ndarray, xs: np.ndarray,
                      display: Display, camera_distance_mm: float,
                      z: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact crossings of perspective rays (camera in air, straight air line through the
    image-plane point, refracted at every slab face).

    The ray from camera ``(cam_y[i], cam_x[j])`` on the plane ``Z_u = Z_s + camera_distance``
    through ``(ys[k], xs[l])`` at ``Z_s`` (air coordinates) has the air tangent
    ``t = r / (Z_u − Z_s)``, ``r = |s − u|``; it crosses the physical plane ``z`` at
    ``u + (s − u) · Σ_m f_m L_m(z) / (Z_u − Z_s)`` with ``L_m`` its path length in each medium
    from the camera plane down to ``z`` and ``f_m = tan θ_m / t``. Returns ``(y, x)`` of shape
    ``(U, V, S, T, N)`` for the planes ``z`` (default: the layers).
    """
    z = display.layer_z if z is None else np.asarray(z, dtype=np.float64)
    z_s = float(display.resolved_image_plane_mm)
    dist = float(camera_distance_mm)
    z_u = z_s + dist
    if display.front_surface_mm >= z_u or np.any(z >= z_u):
        raise ValueError(f"camera plane (z = {z_u} mm) must lie in air in front of the stack "
                         f"(front surface at z = {display.front_surface_mm} mm)")
    l_z, n = _slab_lengths(display, z, z_u)  # (N, M)
    l_s = _air_lengths(display, dist)  # (M,)
    dy = ys[None, None, :, None] - np.asarray(cam_y, dtype=np.float64)[:, None, None, None]
    dx = xs[None, None, None, :] - np.asarray(cam_x, dtype=np.float64)[None, :, None, None]
    dy, dx = np.broadcast_arrays(dy, dx)  # (U, V, S, T)
    t = np.hypot(dy, dx) / dist
    inv = 1.0 / np.sqrt(n * n + (n * n - 1.0) * (t * t)[..., None])  # (U, V, S, T, M)
    # travel to z over travel to Z_s, as 1 + (difference) / (travel to Z_s): the same sums as
    # the matrix-free kernels, so both break nearest-neighbour ties alike
    ratio = 1.0 + (inv @ (l_z - l_s[None, :]).T) / (inv @ l_s)[..., None]
    y = np.asarray(cam_y, dtype=np.float64)[:, None, None, None, None] + dy[..., None] * ratio
    x = np.asarray(cam_x, dtype=np.float64)[None, :, None, None, None] + dx[..., None] * ratio
    return y, x


def exact_crossings(geometry: Geometry, display: Display, views: tuple[int, int],
                    resolution: tuple[int, int], z: np.ndarray | None = None,
                    view_rows: np.ndarray | None = None,
                    pixels: tuple[np.ndarray, np.ndarray] | None = None,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Exact crossings ``(y, x)``, each ``(U, V, S, T, N)`` mm, of a light field's rays.

    ``view_rows`` restricts the result to those view rows and ``pixels`` (image row and
    column indices) to those pixels (to bound memory); ``z`` gives other planes than the
    layers (physical depths), e.g. the image plane.
    """
    u_count, v_count = views
    ys, xs = image_coordinates(geometry, display, resolution)
    if pixels is not None:
        ys, xs = ys[np.asarray(pixels[0])], xs[np.asarray(pixels[1])]
    if isinstance(geometry, PerspectiveGeometry):
        cy, cx = geometry.positions(u_count, v_count)
        if view_rows is not None:
            cy = cy[np.asarray(view_rows)]
        return trace_perspective(cy, cx, ys, xs, display, geometry.camera_distance_mm, z)
    if isinstance(geometry, ObliqueGeometry):
        ty, tx = geometry.tangents(u_count, v_count)
        if view_rows is not None:
            ty = ty[np.asarray(view_rows)]
        return trace_oblique(ty, tx, ys, xs, display, z)
    raise ValueError(f"unsupported geometry {geometry!r}")


def exact_matrix(geometry: Geometry, display: Display, views: tuple[int, int],
                 resolution: tuple[int, int], dtype: type | np.dtype = np.float64,
                 interpolation: Interpolation = "bilinear") -> sp.csr_matrix:
    """``P`` with weights at the exact (Snell) crossings, as CSR (rays × layer pixels).

    Same row and column order as :class:`optimize.projectors.ExplicitProjector` (row
    ``((i·V + j)·S + k)·T + l``, column ``(n·H + y)·W + x``) and the same edge rules as
    :func:`optimize.rays.axis_tables` (a ray outside the layer on either axis misses it).
    ``interpolation`` is ``"bilinear"`` (default) or ``"nearest"``. Layers with poses
    (:attr:`Display.poses`) are read at their poses. Memory grows with rays × layers × 4:
    small problems.
    """
    import scipy.sparse as sp


    y, x = exact_crossings(geometry, display, views, resolution)
    if display.poses is not None:  # the printed positions the sheets at their poses show there
        y, x = sheet_positions(display.poses, y, x)
    ty = axis_tables(y, display.height_mm, display.rows, interpolation)
    tx = axis_tables(x, display.width_mm, display.cols, interpolation)
    n_layers = display.layers
    n_rays = y[..., 0].size
    layer = np.arange(n_layers)[None, :] * (display.rows * display.cols)
    rows_idx = np.repeat(np.arange(n_rays), n_layers).reshape(n_rays, n_layers)
    idx, val, rws = [], [], []
    for iy, wy in ((ty.i0, ty.w0), (ty.i1, ty.w1)):
        for ix, wx in ((tx.i0, tx.w0), (tx.i1, tx.w1)):
            w = (wy.astype(np.float64) * wx).reshape(n_rays, n_layers)
            c = layer + (iy.astype(np.int64) * display.cols + ix).reshape(n_rays, n_layers)
            keep = w > 0
            idx.append(c[keep])
            val.append(w[keep])
            rws.append(rows_idx[keep])
    m = sp.coo_matrix((np.concatenate(val), (np.concatenate(rws), np.concatenate(idx))),
                      shape=(n_rays, display.unknowns))
    return m.tocsr().astype(dtype)


@dataclass(frozen=True)
class ParaxialError:
    """Largest lateral error of the paraxial crossings against the exact trace.

    Attributes
    ----------
    max_mm
        Largest distance (mm) between the paraxial and the exact crossing, over all rays and
        layers inside the layer area.
    max_px
        The same in layer pixels (per axis, the larger of the two pitches' ratios).
    per_layer_mm
        Largest error per layer (mm), back to front.
    max_angle_deg
        Largest ray angle in air over the light field's rays.
    """

    max_mm: float
    max_px: float
    per_layer_mm: tuple[float, ...]
    max_angle_deg: float

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {"max_mm": self.max_mm, "max_px": self.max_px,
                "per_layer_mm": list(self.per_layer_mm), "max_angle_deg": self.max_angle_deg}


def _sample(count: int, limit: int | None) -> np.ndarray:
    """Up to ``limit`` indices of ``range(count)``, evenly spread, first and last included."""
    if limit is None or count <= limit:
        return np.arange(count)
    return np.unique(np.round(np.linspace(0, count - 1, max(2, limit))).astype(np.intp))


def paraxial_error(geometry: Geometry, display: Display, views: tuple[int, int],
                   resolution: tuple[int, int], sample: int | None = None) -> ParaxialError:
    """Paraxial (``d / n``) crossings against the exact trace, over the light field's rays.

    Computed one view row at a time (memory of one view row's rays × layers). Rays whose exact
    crossing lies outside a layer are left out for that layer. ``sample`` limits the image
    rows and columns evaluated to that many, evenly spread with the edge pixels included (the
    error varies smoothly over the image and is largest at its edges); ``None``: every ray.
    """
    rows_i, cols_i = _sample(resolution[0], sample), _sample(resolution[1], sample)
    py, px = crossings(geometry, display, views, resolution)  # (U, N, S), (V, N, T)
    py, px = py[:, :, rows_i], px[:, :, cols_i]
    pitch_y, pitch_x = display.pixel_pitch_mm
    half_h, half_w = display.height_mm / 2.0, display.width_mm / 2.0
    per_layer = np.zeros(display.layers)
    worst_px = 0.0
    max_tan = 0.0
    for i in range(views[0]):
        ey, ex = exact_crossings(geometry, display, views, resolution, view_rows=np.array([i]),
                                 pixels=(rows_i, cols_i))
        dy = ey[0] - np.transpose(py[i])[None, :, None, :]  # (V, S, T, N)
        dx = ex[0] - np.transpose(px, (0, 2, 1))[:, None, :, :]
        inside = (np.abs(ey[0]) <= half_h) & (np.abs(ex[0]) <= half_w)
        dist = np.where(inside, np.hypot(dy, dx), 0.0)
        per_layer = np.maximum(per_layer, dist.reshape(-1, display.layers).max(axis=0))
        worst_px = max(worst_px, float(np.max(np.where(inside, np.maximum(
            np.abs(dy) / pitch_y, np.abs(dx) / pitch_x), 0.0))))
        max_tan = max(max_tan, _max_air_tangent(geometry, display, views, resolution, i,
                                                (rows_i, cols_i)))
    return ParaxialError(float(per_layer.max()), worst_px, tuple(float(v) for v in per_layer),
                         float(np.degrees(np.arctan(max_tan))))


def _max_air_tangent(geometry: Geometry, display: Display, views: tuple[int, int],
                     resolution: tuple[int, int], row: int,
                     pixels: tuple[np.ndarray, np.ndarray]) -> float:
    """Largest air tangent of the rays of view row ``row``."""
    if isinstance(geometry, ObliqueGeometry):
        ty, tx = geometry.tangents(*views)
        return float(np.max(np.hypot(ty[row], tx)))
    cy, cx = geometry.positions(*views)
    ys, xs = image_coordinates(geometry, display, resolution)
    ys, xs = ys[np.asarray(pixels[0])], xs[np.asarray(pixels[1])]
    dy = np.max(np.abs(ys - cy[row]))
    dx = np.max(np.abs(xs[:, None] - cx[None, :]))
    return float(np.hypot(dy, dx) / geometry.camera_distance_mm)


# ---------------------------------------------------------------------------- matrix-free


@dataclass(frozen=True)
class ExactRays:
    """What the exact matrix-free kernels (:mod:`optimize.projectors.kernels.exact`) need, float64.

    Attributes
    ----------
    mode
        :data:`OBLIQUE` or :data:`PERSPECTIVE`.
    ys, xs
        Image-plane coordinates (mm) of the image rows ``(S,)`` and columns ``(T,)``.
    oy, ox
        Oblique: exact per-view offsets ``(U, V, N)`` mm (:func:`oblique_offsets`);
        perspective: unused ``(1, 1, 1)``.
    cy, cx
        Perspective: camera positions per view row ``(U,)`` and column ``(V,)``.
    lz, ls
        Perspective: path length (mm) in each distinct medium (air last) from the camera plane
        to every layer minus that to the image plane ``(N, M)``, and to the image plane
        ``(M,)``: ``g_n = 1 + Σ_m f_m lz[n, m] / Σ_m f_m ls[m]``.
    n2, inv_d2
        Perspective: squared refractive index of every slab medium ``(M − 1,)`` (at least one
        entry) and ``1 / D²`` (``D`` the camera distance): per ray the kernels compute
        ``f_m = tan θ_m / tan θ_air = 1 / sqrt(n_m² + (n_m² − 1) |s − u|² / D²)`` in closed
        form (:func:`perspective_media`).
    axes
        ``(H/2, rows/H, rows, W/2, cols/W, cols)`` of the layers.
    nearest
        Nearest-neighbour instead of bilinear weights.
    pose, posed
        Per layer the map from the display's pixel coordinates to the sheet's at its pose
        ``(N, 6)`` (:func:`optimize.poses.pixel_affines`), and whether to apply it (``False``:
        a display without poses, the kernels as before).
    """

    mode: int
    ys: np.ndarray
    xs: np.ndarray
    oy: np.ndarray
    ox: np.ndarray
    cy: np.ndarray
    cx: np.ndarray
    lz: np.ndarray
    ls: np.ndarray
    n2: np.ndarray
    inv_d2: float
    axes: np.ndarray
    nearest: bool
    pose: np.ndarray = field(default_factory=lambda: np.zeros((1, 6)))
    posed: bool = False

    def args(self) -> tuple:
        """The geometry arguments of the kernels, in their order."""
        return (self.mode, self.ys, self.xs, self.oy, self.ox, self.cy, self.cx, self.lz,
                self.ls, self.n2, self.inv_d2, self.axes, self.nearest, self.pose, self.posed)


def _media(display: Display, z: np.ndarray, z_u: float) -> tuple[np.ndarray, np.ndarray]:
    """Path lengths from ``z_u`` to every ``z`` grouped by distinct index: ``((..., M), (M,))``,
    air (index 1) last."""
    lengths, n = _slab_lengths(display, z, z_u)
    distinct = [v for v in np.unique(n) if v != 1.0] + [1.0]
    grouped = np.stack([lengths[..., n == v].sum(axis=-1) for v in distinct], axis=-1)
    return grouped, np.asarray(distinct)


def perspective_media(display: Display, camera_distance_mm: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the kernels need for the exact perspective crossings: ``(lz, ls, n2)``.

    A perspective ray from camera ``u`` through image-plane point ``s`` (``r = |s − u|``, air
    tangent ``t = r / D`` with ``D`` the camera distance) crosses layer ``n`` at
    ``u + (s − u) · g_n(r)``, ``g_n = 1 + Σ_m f_m (L[n, m] − L_s[m]) / Σ_m f_m L_s[m]``
    with ``f_m = 1 / sqrt(n_m² + (n_m² − 1) t²)`` (``f = 1`` in air), ``L[n, m]`` the path
    length in medium ``m`` (distinct indices, air last) from the camera plane to layer ``n``
    and ``L_s`` that of the straight air line to the image plane (``D`` in air). Returns
    ``lz = L − L_s`` ``(N, M)``, ``ls = L_s`` ``(M,)`` and the squared indices of the slab
    media ``n2`` ``(M − 1,)`` (at least one entry): the kernels evaluate ``f_m`` per ray in
    closed form, so the crossings carry no approximation (float64 rounding only).
    """
    dist = float(camera_distance_mm)
    z_u = float(display.resolved_image_plane_mm) + dist
    lz, n = _media(display, display.layer_z, z_u)  # (N, M)
    ls = np.zeros(n.size)
    ls[-1] = dist  # the air line to the image plane, all in air
    lz = lz - ls[None, :]  # relative to the image plane: g_n = 1 + Σ f L / Σ f L_s
    n2 = (n[:-1] ** 2) if n.size > 1 else np.ones(1)
    return np.ascontiguousarray(lz), np.ascontiguousarray(ls), np.ascontiguousarray(n2)


def exact_rays(geometry: Geometry, display: Display, views: tuple[int, int],
               resolution: tuple[int, int], interpolation: Interpolation = "bilinear") -> ExactRays:
    """The :class:`ExactRays` of a light field of ``views × resolution`` on ``display``."""
    if interpolation not in ("nearest", "bilinear"):
        raise ValueError(f"interpolation must be 'nearest' or 'bilinear', got {interpolation!r}")
    u_count, v_count = views
    ys, xs = image_coordinates(geometry, display, resolution)
    axes = np.asarray([display.height_mm / 2.0, display.rows / display.height_mm, display.rows,
                       display.width_mm / 2.0, display.cols / display.width_mm, display.cols],
                      dtype=np.float64)
    none3 = np.zeros((1, 1, 1))
    none1 = np.zeros(1)
    pose = np.ascontiguousarray(pixel_affines(display))
    posed = display.poses is not None
    if isinstance(geometry, PerspectiveGeometry):
        z_u = display.resolved_image_plane_mm + geometry.camera_distance_mm
        if display.front_surface_mm >= z_u:
            raise ValueError(f"camera plane (z = {z_u} mm) must lie in air in front of the stack "
                             f"(front surface at z = {display.front_surface_mm} mm)")
        cy, cx = geometry.positions(u_count, v_count)
        lz, ls, n2 = perspective_media(display, geometry.camera_distance_mm)
        dist = float(geometry.camera_distance_mm)
        return ExactRays(PERSPECTIVE, ys, xs, none3, none3, cy, cx, lz, ls, n2, 1.0 / dist**2,
                         axes, interpolation == "nearest", pose, posed)
    if isinstance(geometry, ObliqueGeometry):
        ty, tx = geometry.tangents(u_count, v_count)
        oy, ox = oblique_offsets(ty, tx, display)
        return ExactRays(OBLIQUE, ys, xs, oy, ox, none1, none1, np.zeros((1, 1)), none1,
                         np.ones(1), 0.0, axes, interpolation == "nearest", pose, posed)
    raise ValueError(f"unsupported geometry {geometry!r}")


def straight_display(display: Display) -> Display:
    """The air display whose straight rays are ``display``'s paraxial model: its layers at
    their optical depths (each slab an air gap of ``d / n``), no stack; poses kept. The 2-D
    kernels and :func:`exact_matrix` on it give the paraxial ``P`` of a rotated layer (the
    per-axis tables cannot hold a rotation)."""
    if display.stack is None:
        return display
    z = display.optical_layer_z
    thickness = float(z[-1] - z[0]) if display.layers > 1 else display.thickness_mm
    return replace(display, stack=None, depths_mm=tuple(float(v) for v in z),
                   thickness_mm=thickness, image_plane_mm=display.resolved_image_plane_mm)


def ray_display(display: Display, model: str) -> Display:
    """The display whose exact trace is the ray model ``model`` of ``display``: itself for
    ``"exact"``, :func:`straight_display` for ``"paraxial"`` and ``"air"``."""
    if model not in ("exact", "paraxial", "air"):
        raise ValueError(f"ray model must be exact, paraxial or air, got {model!r}")
    return display if model == "exact" else straight_display(display)
