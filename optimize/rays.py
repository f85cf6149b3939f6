"""Ray–layer intersections, separated per axis.

For fronto-parallel layers every ray of view row ``i`` through image row ``k`` crosses layer
``n`` at a height ``y`` that depends on ``(i, n, k)`` only, and its horizontal position on
``(j, n, l)`` only. So the propagation matrix factors, per view and layer, into a row table
and a column table; both projectors are built from these :class:`AxisTables`.

Pixel centres map to pixel centres: image pixel ``k`` of ``S`` has its centre at
``y_s = (k + 0.5) · H_s / S − H_s / 2``, and a position ``y`` on a layer of ``R`` pixels over
``H`` mm has the continuous pixel coordinate ``p = (y + H/2) · R / H − 0.5``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np

from optimize.display import Display
from optimize.lightfield import Geometry, ObliqueGeometry, PerspectiveGeometry, image_plane_size
from optimize.poses import axis_poses

Interpolation = Literal["nearest", "bilinear", "box"]

#: The ray–layer weights a solver model can use (``--interp``): ``nearest`` (the pixel the ray
#: crosses), ``bilinear`` (linear interpolation of the absorbance between pixel centres) and
#: ``box`` (the overlap of the view pixel's footprint with each layer pixel, see
#: :func:`axis_tables`).
INTERPOLATIONS: tuple[str, ...] = ("nearest", "bilinear", "box")

#: A box footprint wider than one layer pixel is clamped to one pixel (two taps per axis); a
#: warning is given when the widest footprint exceeds one pixel by more than this fraction.
BOX_CLAMP_TOLERANCE = 0.05


def pixel_centres(count: int, size_mm: float) -> np.ndarray:
    """Centres of ``count`` pixels spanning ``size_mm`` centred on 0 (float64, mm)."""
    return (np.arange(count, dtype=np.float64) + 0.5) * (size_mm / count) - size_mm / 2.0


def image_coordinates(geometry: Geometry, display: Display,
                      resolution: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Image-plane coordinates (mm) of the pixel centres: rows ``(S,)`` and columns ``(T,)``,
    centred on the layers and shifted by the geometry's ``image_shift_mm``."""
    img_h, img_w = image_plane_size(geometry, display.height_mm, display.width_mm)
    dy, dx = geometry.image_shift_mm
    return pixel_centres(resolution[0], img_h) + dy, pixel_centres(resolution[1], img_w) + dx


def crossing_perspective(camera: np.ndarray, s: np.ndarray, z: np.ndarray,
                         z_s: float, z_u: float) -> np.ndarray:
    """Lateral position where the ray from ``camera`` (at ``z_u``) through ``s`` (at ``z_s``)
    crosses the planes ``z``: ``x = u + (s − u)(z − Z_u)/(Z_s − Z_u)``.

    Broadcasts ``camera[:, None, None]``, ``z[None, :, None]``, ``s[None, None, :]`` to
    ``(cameras, planes, pixels)``.
    """
    u = camera[:, None, None]
    ratio = ((z - z_u) / (z_s - z_u))[None, :, None]
    return u + (s[None, None, :] - u) * ratio


def crossing_oblique(tangent: np.ndarray, s: np.ndarray, z: np.ndarray, z_s: float) -> np.ndarray:
    """Lateral position where the ray of direction ``tan θ`` through ``s`` crosses ``z``:
    ``x = s + (z − Z_s) tan θ``; shape ``(views, planes, pixels)``."""
    return s[None, None, :] + (z - z_s)[None, :, None] * tangent[:, None, None]


@dataclass(frozen=True)
class AxisTables:
    """Interpolation tables of one axis, each of shape ``(views, layers, pixels)``.

    Ray ``(view, pixel)`` reads layer ``n`` as ``w0 · a[i0] + w1 · a[i1]``; a ray that misses
    the layer has ``w0 = w1 = 0`` (and ``i0 = i1 = 0``, a valid index).
    """

    i0: np.ndarray
    i1: np.ndarray
    w0: np.ndarray
    w1: np.ndarray

    def select(self, views: np.ndarray) -> AxisTables:
        """The tables of the views ``views`` only (a copy)."""
        return AxisTables(*(np.ascontiguousarray(a[views]) for a in (self.i0, self.i1, self.w0, self.w1)))

    @property
    def hit(self) -> np.ndarray:
        """``True`` where the ray crosses the layer inside its area (per axis)."""
        return (self.w0 + self.w1) > 0


def axis_tables(position_mm: np.ndarray, size_mm: float, count: int,
                interpolation: Interpolation,
                footprint_mm: np.ndarray | float | None = None) -> AxisTables:
    """Tables for crossing positions ``position_mm`` on layers of ``count`` pixels over ``size_mm``.

    A crossing inside the layer (``|x| ≤ size/2``) but outside the hull of pixel centres reads
    the edge pixel; one outside the layer misses it (weight 0): the layer is clear there.
    Bilinear weights are ``1 − f`` and ``f`` with ``f = p − ⌊p⌋``, so an integer position puts
    weight 1 on its pixel (the weights never vanish together inside the layer).

    ``"box"`` weights need ``footprint_mm`` (broadcastable to ``position_mm``): the width of
    the view pixel's footprint on the layer (:func:`footprints`). The footprint
    ``[x − w/2, x + w/2]`` is cut to the layer's area and each of the (at most two) layer
    pixels it covers gets the length of its overlap with the pixel's cell, divided by the
    length of the cut footprint: the weights of a crossing inside the layer sum to 1, like
    the other models' (a ray's row sum stays the number of layers it crosses). A footprint of
    exactly one layer pixel gives the bilinear weights; a footprint of zero width, nearest.
    Two taps per axis hold the overlaps of a footprint up to one layer pixel wide; a wider one
    (light field pixels coarser than the layer's, or a perspective factor > 1 behind the image
    plane) is **clamped to one layer pixel**, with a warning when the widest exceeds one pixel
    by more than :data:`BOX_CLAMP_TOLERANCE` (supersample the rays instead: ``ray_samples``).
    """
    p = (position_mm + size_mm / 2.0) * (count / size_mm) - 0.5
    inside = (p >= -0.5 - 1e-9) & (p <= count - 0.5 + 1e-9)
    if interpolation == "nearest":
        i0 = np.clip(np.floor(p + 0.5), 0, count - 1).astype(np.int32)
        i1 = i0.copy()
        w0 = inside.astype(np.float32)
        w1 = np.zeros_like(w0)
    elif interpolation == "bilinear":
        f = np.floor(p)
        frac = p - f
        i0 = np.clip(f, 0, count - 1).astype(np.int32)
        i1 = np.clip(f + 1, 0, count - 1).astype(np.int32)
        w1 = np.where(inside, frac, 0.0).astype(np.float32)
        w0 = np.where(inside, 1.0 - frac, 0.0).astype(np.float32)
    elif interpolation == "box":
        i0, i1, w0, w1 = _box_weights(p, inside, count, size_mm, footprint_mm)
    else:
        raise ValueError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}, "
                         f"got {interpolation!r}")
    zero = ~inside
    i0[zero] = 0
    i1[zero] = 0
    return AxisTables(np.ascontiguousarray(i0), np.ascontiguousarray(i1),
                      np.ascontiguousarray(w0), np.ascontiguousarray(w1))


def _box_weights(p: np.ndarray, inside: np.ndarray, count: int, size_mm: float,
                 footprint_mm: np.ndarray | float | None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Box-footprint taps ``(i0, i1, w0, w1)`` at pixel coordinates ``p`` (see :func:`axis_tables`)."""
    if footprint_mm is None:
        raise ValueError("box weights need the footprint of the view pixels on the layers "
                         "(footprint_mm)")
    width = np.broadcast_to(np.asarray(footprint_mm, dtype=np.float64) * (count / size_mm),
                            p.shape)
    if not np.isfinite(width).all() or (width < 0).any():
        raise ValueError("box footprints must be finite and >= 0")
    widest = float(width.max()) if width.size else 0.0
    if widest > 1.0 + BOX_CLAMP_TOLERANCE:
        warnings.warn(f"box footprint up to {widest:.3g} layer px: clamped to 1 px (two taps "
                      "per axis); supersample the rays (ray_samples) to model a wider "
                      "footprint", stacklevel=4)
    half = 0.5 * np.minimum(width, 1.0)
    lo = np.maximum(p - half, -0.5)  # the footprint cut to the layer's area
    hi = np.minimum(p + half, count - 0.5)
    first = np.clip(np.floor(np.minimum(lo, hi) + 0.5), 0, count - 1)
    edge = first + 0.5  # the boundary between the cells first and first + 1
    length = hi - lo
    point = length <= 1e-12  # zero width: the pixel the ray crosses (nearest)
    safe = np.where(point, 1.0, length)
    beyond = np.clip(hi - edge, 0.0, None)
    w1 = np.where(inside & ~point, beyond / safe, 0.0)
    w0 = np.where(inside, 1.0 - w1, 0.0)
    near = np.clip(np.floor(p + 0.5), 0, count - 1)
    i0 = np.where(point, near, first).astype(np.int32)
    i1 = np.where(w1 > 0, np.minimum(i0 + 1, count - 1), i0).astype(np.int32)
    return i0, i1, w0.astype(np.float32), w1.astype(np.float32)


def footprints(geometry: Geometry, display: Display,
               resolution: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Width (mm) of a view pixel's footprint on every layer, ``(rows (1, N, 1), cols (1, N, 1))``.

    The image pitch scaled as the crossings scale: by the perspective factor
    ``(z_n − Z_u)/(Z_s − Z_u)`` (``z_n`` the layer's optical depth, as in :func:`crossings`),
    or 1 for oblique views (parallel rays keep the pitch on every plane).
    """
    s_count, t_count = resolution
    img_h, img_w = image_plane_size(geometry, display.height_mm, display.width_mm)
    z = np.asarray(display.optical_layer_z, dtype=np.float64)
    if isinstance(geometry, PerspectiveGeometry):
        z_s = float(display.resolved_image_plane_mm)
        z_u = z_s + geometry.camera_distance_mm
        scale = (z - z_u) / (z_s - z_u)
    elif isinstance(geometry, ObliqueGeometry):
        scale = np.ones_like(z)
    else:
        raise ValueError(f"unsupported geometry {geometry!r}")
    return ((img_h / s_count) * scale)[None, :, None], ((img_w / t_count) * scale)[None, :, None]


@dataclass(frozen=True)
class RayLayout:
    """Everything the projectors need: light field shape, display, and per-axis tables."""

    views: tuple[int, int]
    resolution: tuple[int, int]
    display: Display
    interpolation: Interpolation
    rows: AxisTables
    cols: AxisTables

    @property
    def n_rays(self) -> int:
        """Rays per channel, ``U · V · S · T``."""
        u, v = self.views
        s, t = self.resolution
        return u * v * s * t


def crossings(geometry: Geometry, display: Display, views: tuple[int, int],
              resolution: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Crossing positions ``(y of shape (U, N, S), x of shape (V, N, T))`` in mm.

    The light field's rays are straight lines in air through their image-plane point at
    ``z = Z_s`` (:attr:`Display.image_plane_mm`, air coordinates). With a refracting stack
    (``display.stack``) the crossings are paraxial: every slab acts as an air gap of thickness
    ``d / n``, so a ray keeps its air line in *optical* depth and meets layer ``n`` at its
    optical depth (:attr:`Display.optical_layer_z`), which keeps the tables separable per
    axis. The exact crossings are not (the refracted angle depends on the full angle, so a
    view row's offset changes with the view column): :mod:`optimize.refraction` traces them
    and the exact projectors use that (``make_projector(refraction="exact")``).
    """
    u_count, v_count = views
    ys, xs = image_coordinates(geometry, display, resolution)
    # Paraxial refraction: optical depths of the layers (identity without a stack). The image
    # plane and the camera plane are air coordinates already: a straight air line keeps them.
    z = display.optical_layer_z
    z_s = float(display.resolved_image_plane_mm)
    if isinstance(geometry, PerspectiveGeometry):
        cy, cx = geometry.positions(u_count, v_count)
        z_u = z_s + geometry.camera_distance_mm
        if display.front_surface_mm >= z_u:
            raise ValueError(
                f"camera plane (z = {z_u} mm) must lie in front of every layer "
                f"(front surface at z = {display.front_surface_mm} mm): increase camera_distance_mm"
            )
        return (crossing_perspective(cy, ys, z, z_s, z_u),
                crossing_perspective(cx, xs, z, z_s, z_u))
    if isinstance(geometry, ObliqueGeometry):
        ty, tx = geometry.tangents(u_count, v_count)
        return crossing_oblique(ty, ys, z, z_s), crossing_oblique(tx, xs, z, z_s)
    raise ValueError(f"unsupported geometry {geometry!r}")


def posed_crossings(display: Display, y: np.ndarray, x: np.ndarray, fy: np.ndarray | None,
                    fx: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None,
                                                     np.ndarray | None]:
    """Per-axis crossings ``y (U, N, S)``, ``x (V, N, T)`` and box footprints as the sheets at
    their poses read them: ``(y − dy) / (1 + s)`` per layer (:func:`optimize.poses.axis_poses`).

    Rotations are left out: a rotated layer is not separable, and its projectors use the 2-D
    kernels (:func:`optimize.projectors.make_projector`); the tables of a rotated display
    serve its shapes only (:func:`require_separable`)."""
    poses = display.poses
    if poses is None:
        return y, x, fy, fx
    dy, dx, k = axis_poses(poses)  # rotations left out
    y = (y - dy[None, :, None]) * k[None, :, None]
    x = (x - dx[None, :, None]) * k[None, :, None]
    if fy is not None and fx is not None:
        fy, fx = fy * k[None, :, None], fx * k[None, :, None]
    return y, x, fy, fx


def require_separable(layout: RayLayout, what: str) -> None:
    """Refuse ``what`` (a projector or model built on the per-axis tables) for a display with
    a rotated layer: its tables leave the rotation out (:func:`posed_crossings`)."""
    if layout.display.rotated:
        raise ValueError(f"{what} needs layers separable per axis, but a layer's pose rotates "
                         "it: use make_projector (2-D kernels for rotated layers)")


def ray_layout(geometry: Geometry, display: Display, views: tuple[int, int],
               resolution: tuple[int, int], interpolation: Interpolation = "bilinear") -> RayLayout:
    """Build the :class:`RayLayout` of a light field of ``views × resolution`` on ``display``."""
    y, x = crossings(geometry, display, views, resolution)
    fy = fx = None
    if interpolation == "box":
        fy, fx = footprints(geometry, display, resolution)
    y, x, fy, fx = posed_crossings(display, y, x, fy, fx)
    rows = axis_tables(y, display.height_mm, display.rows, interpolation, fy)
    cols = axis_tables(x, display.width_mm, display.cols, interpolation, fx)
    (u_count, v_count), (s_count, t_count) = views, resolution  # tuples even if given lists
    return RayLayout((u_count, v_count), (s_count, t_count), display, interpolation, rows, cols)
