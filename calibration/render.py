"""Pinhole renderer of planar sheets: synthetic photos and the simulated view of a stack.

Each sheet is a transmittance image in the layer frame (mm) at its depth; a pinhole camera
``K, R, t`` maps it to the image by a plane homography (with the sheet's misalignment), and the
view is ``backlight × Π sheets``. Through a refracting stack (glass spacers, a cover plate:
:class:`calibration.geometry.Slabs`) the map is no homography: every photo pixel's ray is
traced forward — in air from the camera, refracted at each slab interface (Snell) — to the
exact point where it crosses each sheet, and the sheet is sampled there (``cv2.remap``).
The same renderer draws the simulated view for an estimated camera pose (photo against
simulation) and the synthetic photos the tests use; camera effects (blur, noise, vignetting,
gamma, quantisation) are a separate step, :func:`camera_effects`.
Lens distortion is not rendered: undistort a photo before comparing (see
:func:`calibration.compare.undistort_photo`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from calibration.camera import CameraModel
from calibration.geometry import Misalignment, Pose, Slabs, plane_homography
from calibration.stack_layout import StackLayout
from fab.fiducials import marker_bits
from optimize.colour import linear_to_srgb

#: Transmittance of full ink in a printed marker (what the renderer assumes by default).
MARKER_INK_TRANSMITTANCE = 0.03


@dataclass(frozen=True)
class PlaneTexture:
    """A planar image at depth ``z_mm``.

    Attributes
    ----------
    image
        ``(rows, cols, C)`` float32 transmittance (or reflectance) in [0, 1].
    origin_mm
        Layer-frame position ``(x, y)`` of the image's top-left *edge*.
    px_per_mm
        Texture resolution.
    z_mm
        Depth (toward the viewer).
    misalignment, centre_mm
        Where the sheet really lies (see :class:`calibration.geometry.Misalignment`).
    outside
        Value beyond the texture (1: clear film).
    """

    image: np.ndarray
    origin_mm: tuple[float, float]
    px_per_mm: float
    z_mm: float
    misalignment: Misalignment | None = None
    centre_mm: tuple[float, float] = (0.0, 0.0)
    outside: float = 1.0

    def pixel_to_mm(self) -> np.ndarray:
        """``(3, 3)`` map from texture pixel coordinates (centres at integers) to mm."""
        s = 1.0 / self.px_per_mm
        x0, y0 = self.origin_mm
        return np.array([[s, 0, x0 + 0.5 * s], [0, s, y0 + 0.5 * s], [0, 0, 1.0]])


def _cell_coverage(a: float, cell: float, cells: int, n: int) -> tuple[int, np.ndarray]:
    """Pixels ``i0..`` (pixel ``i`` spans [i, i+1)) and their covered fraction of each of
    ``cells`` intervals ``[a + k cell, a + (k+1) cell)``: ``(pixels, cells)``."""
    i0 = max(0, math.floor(a))
    i1 = min(n, math.ceil(a + cells * cell))
    if i1 <= i0:
        return i0, np.zeros((0, cells))
    idx = np.arange(i0, i1, dtype=np.float64)[:, None]
    lo = a + cell * np.arange(cells)[None, :]
    cov = np.minimum(idx + 1, lo + cell) - np.maximum(idx, lo)
    return i0, np.clip(cov, 0.0, 1.0)


def add_marker_coverage(coverage: np.ndarray, bits: np.ndarray, x: float, y: float,
                        side: float) -> None:
    """Add the exact area coverage of a marker's black cells (pixel units) in place.

    Parameters
    ----------
    coverage
        ``(rows, cols)`` float64 accumulator.
    bits
        ``(k, k)`` bool, True where black.
    x, y, side
        Top-left edge and side of the marker in pixel units.
    """
    rows, cols = coverage.shape
    k = bits.shape[0]
    c0, cx = _cell_coverage(x, side / k, k, cols)
    r0, cy = _cell_coverage(y, side / k, k, rows)
    if cx.size and cy.size:
        coverage[r0:r0 + cy.shape[0], c0:c0 + cx.shape[0]] += cy @ bits.astype(np.float64) @ cx.T


def layout_extent_mm(layout: StackLayout,
                     margin_mm: float = 3.0) -> tuple[float, float, float, float]:
    """``(x0, y0, x1, y1)`` covering the mask and every marker, plus ``margin_mm``."""
    pts = [c for s in layout.sheets for c in s.markers.values()]
    h, w = layout.layer_size_mm
    allp = np.concatenate([np.asarray(pts).reshape(-1, 2), [[0, 0], [w, h]]]) if pts else \
        np.array([[0, 0], [w, h]], float)
    lo, hi = allp.min(axis=0) - margin_mm, allp.max(axis=0) + margin_mm
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def printed_sheet(layout: StackLayout, sheet: int, mask: np.ndarray | None, px_per_mm: float,
                  *, ink: float = MARKER_INK_TRANSMITTANCE,
                  extent_mm: tuple[float, float, float, float] | None = None
                  ) -> tuple[np.ndarray, tuple[float, float]]:
    """A printed sheet as a transmittance image in the layer frame.

    Parameters
    ----------
    layout
        The stack's fiducial layout.
    sheet
        Which sheet.
    mask
        ``(H, W)`` or ``(H, W, C)`` transmittance printed over ``[0, w] × [0, h]`` mm (square
        printed pixels, no interpolation), or ``None`` for a clear mask area.
    px_per_mm
        Resolution of the result.
    ink
        Transmittance of the markers' full ink.
    extent_mm
        Layer-frame rectangle to cover (default :func:`layout_extent_mm`).

    Returns
    -------
    image, origin_mm
        ``(rows, cols, C)`` float32 transmittance and the layer-frame position of its
        top-left edge.
    """
    x0, y0, x1, y1 = extent_mm if extent_mm is not None else layout_extent_mm(layout)
    cols = round((x1 - x0) * px_per_mm)
    rows = round((y1 - y0) * px_per_mm)
    h_mm, w_mm = layout.layer_size_mm
    if mask is None:
        chans = 1
        img = np.ones((rows, cols, 1), np.float32)
    else:
        m = np.asarray(mask, np.float32)
        if m.ndim == 2:
            m = m[..., None]
        chans = m.shape[2]
        mh, mw = m.shape[:2]
        # raster pixel centre -> mask pixel index (nearest: printed pixels are squares)
        xs = x0 + (np.arange(cols) + 0.5) / px_per_mm
        ys = y0 + (np.arange(rows) + 0.5) / px_per_mm
        ci = np.floor(xs / w_mm * mw).astype(np.int64)
        ri = np.floor(ys / h_mm * mh).astype(np.int64)
        cin = np.flatnonzero((ci >= 0) & (ci < mw))
        rin = np.flatnonzero((ri >= 0) & (ri < mh))
        img = np.ones((rows, cols, chans), np.float32)
        if cin.size and rin.size:
            img[rin[0]:rin[-1] + 1, cin[0]:cin[-1] + 1] = m[ri[rin]][:, ci[cin]]
    cover = np.zeros((rows, cols), np.float64)
    for mid, c in layout.sheet(sheet).markers.items():
        side = float(c[1, 0] - c[0, 0])
        add_marker_coverage(cover, marker_bits(mid), (float(c[0, 0]) - x0) * px_per_mm,
                            (float(c[0, 1]) - y0) * px_per_mm, side * px_per_mm)
    factor = (1.0 - np.clip(cover, 0, 1) * (1.0 - ink)).astype(np.float32)
    img *= factor[..., None]
    return img, (x0, y0)


def stack_textures(layout: StackLayout, masks: np.ndarray | None, px_per_mm: float,
                   misalignments: dict[int, Misalignment] | None = None,
                   *, ink: float = MARKER_INK_TRANSMITTANCE,
                   copies_sqrt: bool = True) -> list[PlaneTexture]:
    """One :class:`PlaneTexture` per sheet of ``layout``.

    Parameters
    ----------
    masks
        ``(N, H, W, C)`` layer transmittances (the optimised layers) or ``None`` (clear masks).
    misalignments
        ``sheet -> Misalignment`` (default: all aligned).
    copies_sqrt
        With double printing (two sheets per layer) each sheet prints ``sqrt(t)``.
    """
    ext = layout_extent_mm(layout)
    per_layer: dict[int, int] = {}
    for s in layout.sheets:
        per_layer[s.layer] = per_layer.get(s.layer, 0) + 1
    out = []
    c = layout.mask_centre_mm
    for s in layout.sheets:
        m = None
        if masks is not None:
            m = np.asarray(masks[s.layer], np.float32)
            if copies_sqrt and per_layer[s.layer] == 2:
                m = np.sqrt(m)
        img, origin = printed_sheet(layout, s.sheet, m, px_per_mm, ink=ink, extent_mm=ext)
        mis = (misalignments or {}).get(s.sheet)
        out.append(PlaneTexture(img, origin, px_per_mm, s.z_mm, mis, (float(c[0]), float(c[1]))))
    return out


def texture_resolution(camera: CameraModel, pose: Pose, supersample: int = 2,
                       target_mm: tuple[float, float] = (0.0, 0.0)) -> float:
    """Texture px/mm that matches the (supersampled) photo resolution at ``target_mm``."""
    centre = pose.centre_stack()
    dist = float(np.linalg.norm(centre - np.array([target_mm[0], target_mm[1], 0.0])))
    return max(2.0, 1.25 * supersample * camera.focal_px / max(dist, 1e-6))


class _PixelRays:
    """The air rays of every supersampled pixel, for tracing them through refracting slabs.

    Supersampled pixel ``j`` sits at photo pixel ``(j + 0.5) / f − 0.5``. A ray leaves the
    camera centre ``C`` (stack frame) along ``(a_x, a_y, −1)`` per unit of depth, so its air
    tangent is ``t = |a|`` and it crosses depth ``z`` at ``C_xy + a · D(t) / t``
    (:meth:`calibration.geometry.Slabs.travel_per_tangent`, computed here one medium at a time
    and shared by all sheets). The per-pixel arrays are float32 (``cv2.remap`` takes float32
    maps, and interpolates on a 1/32-pixel grid): the traced positions are good to ~1e-5 mm.
    """

    def __init__(self, camera: CameraModel, pose: Pose, width: int, height: int, f: int) -> None:
        xs = (np.arange(width * f, dtype=np.float64) + 0.5) / f - 0.5
        ys = (np.arange(height * f, dtype=np.float64) + 0.5) / f - 0.5
        m = pose.rotation.T @ np.linalg.inv(camera.matrix)  # pixel (x, y, 1) -> world dir
        down = m[2, 0] * xs[None, :] + m[2, 1] * ys[:, None] + m[2, 2]  # world z = -stack z
        away = down <= 1e-12  # rays that do not go toward the stack
        down[away] = 1e-12  # they end far outside every sheet
        self.ax = ((m[0, 0] * xs[None, :] + m[0, 1] * ys[:, None] + m[0, 2]) / down
                   ).astype(np.float32)
        self.ay = ((m[1, 0] * xs[None, :] + m[1, 1] * ys[:, None] + m[1, 2]) / down
                   ).astype(np.float32)
        self.t2 = self.ax * self.ax + self.ay * self.ay
        self.centre = pose.centre_stack()
        self._inv_cos: dict[float, np.ndarray] = {}

    def medium(self, index: float) -> np.ndarray:
        """``1 / sqrt(n² + (n² − 1) t²)`` per pixel (cached: all sheets share it)."""
        if index not in self._inv_cos:
            n2 = np.float32(index * index)
            v = self.t2 * (n2 - np.float32(1.0))
            v += n2
            np.sqrt(v, out=v)
            self._inv_cos[index] = np.reciprocal(v, out=v)
        return self._inv_cos[index]

    def maps(self, refraction: Slabs, plane: PlaneTexture) -> tuple[np.ndarray, np.ndarray]:
        """Texture-pixel coordinates (``cv2.remap`` maps) where every ray crosses ``plane``.

        The crossing ``C_xy + a · D(t) / t`` (the exact Snell trace) is moved back to where
        the sheet was printed (its misalignment undone) and turned into texture pixels.
        """
        g = np.zeros_like(self.t2)
        for index, length in refraction.media_lengths(plane.z_mm, self.centre[2]).items():
            if index == 1.0:
                g += np.float32(length)
            else:
                g += np.float32(length) * self.medium(index)
        m = np.eye(3) if plane.misalignment is None else plane.misalignment.matrix(
            np.asarray(plane.centre_mm))
        a = np.linalg.inv(plane.pixel_to_mm()) @ np.linalg.inv(m)
        cx, cy = float(self.centre[0]), float(self.centre[1])
        out = []
        for row in a[:2]:
            v = np.float32(row[0]) * self.ax
            v += np.float32(row[1]) * self.ay
            v *= g
            v += np.float32(row[0] * cx + row[1] * cy + row[2])
            out.append(v)
        return out[0], out[1]


def render_view(camera: CameraModel, pose: Pose, planes: Sequence[PlaneTexture],
                *, backlight: float = 1.0, supersample: int = 2,
                channels: int | None = None, refraction: Slabs | None = None) -> np.ndarray:
    """Render ``backlight × Π planes`` through a distortion-free pinhole camera.

    Parameters
    ----------
    camera, pose
        Intrinsics (image size) and pose.
    planes
        Sheets (any order: transmittances multiply).
    backlight
        Linear radiance of the backlight.
    supersample
        Render at this factor and area-average down (anti-aliasing).
    channels
        Output channels (default: the largest of the planes').
    refraction
        The stack's refracting slabs (:attr:`calibration.stack_layout.StackLayout.refraction`):
        each pixel's ray is traced through them to every sheet. ``None``: straight rays (one
        plane homography per sheet).

    Returns
    -------
    np.ndarray
        ``(height, width, C)`` float32 linear radiance.
    """
    w, h = camera.image_size
    f = int(supersample)
    if f < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    c = channels or max((p.image.shape[2] for p in planes), default=1)
    out = np.full((h * f, w * f, c), backlight, np.float32)
    s = np.array([[f, 0, 0.5 * f - 0.5], [0, f, 0.5 * f - 0.5], [0, 0, 1.0]])
    rays = None if refraction is None or refraction.is_air else _PixelRays(camera, pose, w, h, f)
    for p in planes:
        img = p.image if p.image.shape[2] > 1 else p.image[..., 0]
        img = np.ascontiguousarray(img, np.float32)
        if rays is None or refraction is None:  # (rays exist only with a refraction)
            hom = s @ plane_homography(camera, pose, p.z_mm, p.misalignment,
                                       np.asarray(p.centre_mm)) @ p.pixel_to_mm()
            warped = cv2.warpPerspective(img, hom, (w * f, h * f), flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_CONSTANT,
                                         borderValue=(p.outside,) * 4)
        else:
            mx, my = rays.maps(refraction, p)
            warped = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                               borderValue=(p.outside,) * 4)
        if warped.ndim == 2:
            warped = warped[..., None]
        out *= warped
    if f > 1:
        out = cv2.resize(out, (w, h), interpolation=cv2.INTER_AREA)
        if out.ndim == 2:
            out = out[..., None]
    return np.ascontiguousarray(out, np.float32)


def camera_effects(linear: np.ndarray, rng: np.random.Generator, *, exposure: float = 0.85,
                   blur_px: float = 1.5, noise: float = 0.004, vignetting: float = 0.25,
                   encoding: str = "srgb", bits: int = 8) -> np.ndarray:
    """What a camera does to linear radiance: exposure, vignetting, blur, noise, gamma, bits.

    Parameters
    ----------
    linear
        ``(H, W, C)`` linear radiance (backlight = 1).
    exposure
        Scale before clipping.
    blur_px
        Gaussian σ of the lens blur in pixels (0: none).
    noise
        Standard deviation of the additive noise (linear units) plus a shot-noise term of the
        same size at full scale.
    vignetting
        Relative fall-off at the image corners (``1 - v r²``).
    encoding
        ``"srgb"``, ``"linear"`` or ``"gamma:G"``.
    bits
        8 or 16 (the dtype of the result).
    """
    img: np.ndarray = np.asarray(linear, np.float32) * exposure
    h, w = img.shape[:2]
    if vignetting:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - (w - 1) / 2) ** 2 + (yy - (h - 1) / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        img = img * (1.0 - vignetting * r2)[..., None]
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
        if img.ndim == 2:
            img = img[..., None]
    if noise > 0:
        img = img + rng.normal(0.0, 1.0, img.shape).astype(np.float32) * \
            noise * np.sqrt(1.0 + np.clip(img, 0, None))
    img = np.clip(img, 0.0, 1.0)
    enc = encode(img, encoding)
    top = 255 if bits == 8 else 65535
    return np.rint(enc * top).astype(np.uint8 if bits == 8 else np.uint16)


def encode(linear: np.ndarray, encoding: str) -> np.ndarray:
    """Linear [0, 1] → encoded values (``"srgb"``, ``"linear"``, ``"gamma:G"``)."""
    if encoding == "srgb":
        return linear_to_srgb(linear)
    if encoding == "linear":
        return np.clip(linear, 0, 1).astype(np.float32)
    if encoding.startswith("gamma:"):
        g = float(encoding.split(":", 1)[1])
        return (np.clip(linear, 0, 1) ** (1.0 / g)).astype(np.float32)
    raise ValueError(f"encoding must be srgb, linear or gamma:G, got {encoding!r}")
