"""Selecting part of a light field: views (From/Step/To per angular axis), a spatial crop, and
downsampling by area averaging — and what each does to the geometry.

* Angular selection picks views ``From, From+Step, …, ≤ To`` (inclusive, as the thesis GUI);
  no prefilter in angle: the kept views are the original views.
* A crop keeps rows ``[y0, y1)`` and columns ``[x0, x1)`` (source pixels).
* Downsampling by an integer factor ``k`` averages each ``k × k`` block (a box prefilter
  matched to the decimation, so frequencies above the new Nyquist rate are attenuated rather
  than aliased, and the image still spans the same area). The crop is trimmed at its end to a
  multiple of ``k``. Averaging happens on linear values, as light adds.

Geometry follows the selection exactly: the kept views keep their camera positions / view
angles (stored explicitly), a crop shrinks the image plane and, for perspective views, moves
the cameras by minus the crop's centre offset (the image plane stays centred on the layers).
Without an image-plane size the crop cannot be placed in mm and is taken as the new image.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from optimize.lightfield import Geometry, ObliqueGeometry, PerspectiveGeometry, _grid_positions


@dataclass(frozen=True)
class AxisRange:
    """``From:Step:To`` over one angular axis, inclusive; ``None`` parts mean first / 1 / last."""

    start: int | None = None
    step: int = 1
    stop: int | None = None

    @classmethod
    def parse(cls, text: str) -> AxisRange:
        """Parse ``FROM:STEP:TO`` (parts may be empty, e.g. ``::2`` or ``2::6``) or ``FROM:TO``."""
        parts = text.split(":")
        if len(parts) == 2:
            parts = [parts[0], "", parts[1]]
        if len(parts) != 3:
            raise ValueError(f"view range must look like FROM:STEP:TO (e.g. 0:2:8), got {text!r}")
        try:
            start, step, stop = (int(p) if p.strip() else None for p in parts)
        except ValueError:
            raise ValueError(f"view range must hold integers, got {text!r}") from None
        return cls(start, 1 if step is None else step, stop)

    def indices(self, count: int, axis: str = "view") -> np.ndarray:
        """The kept indices of ``count`` views; ``ValueError`` if the range is empty or outside."""
        start = 0 if self.start is None else self.start
        stop = count - 1 if self.stop is None else self.stop
        if self.step < 1:
            raise ValueError(f"{axis} step must be >= 1, got {self.step}")
        if not (0 <= start < count and 0 <= stop < count):
            raise ValueError(f"{axis} range {start}:{self.step}:{stop} lies outside the {count} "
                             f"views (0 to {count - 1})")
        if stop < start:
            raise ValueError(f"{axis} range {start}:{self.step}:{stop} is empty (To < From)")
        return np.arange(start, stop + 1, self.step)


def area_downsample(img: np.ndarray, factor: int) -> np.ndarray:
    """Average ``factor × factor`` blocks of ``(..., H, W, C)`` (H, W multiples of ``factor``)."""
    if factor == 1:
        return img
    *lead, h, w, c = img.shape
    blocks = img.reshape(*lead, h // factor, factor, w // factor, factor, c)
    return blocks.mean(axis=(-4, -2), dtype=np.float32)


@dataclass(frozen=True)
class Window:
    """Source-pixel rectangle ``rows [y0, y1)``, ``cols [x0, x1)`` and a downsampling factor."""

    y0: int
    y1: int
    x0: int
    x1: int
    factor: int = 1

    @property
    def shape(self) -> tuple[int, int]:
        """Output size ``(rows, cols)`` after downsampling."""
        return (self.y1 - self.y0) // self.factor, (self.x1 - self.x0) // self.factor


def _positions(geometry: Geometry, full_views: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(geometry, PerspectiveGeometry):
        return geometry.positions(*full_views)
    ay = (np.asarray(geometry.angle_y_deg) if geometry.angle_y_deg is not None
          else _grid_positions(full_views[0], geometry.fov_y_deg))
    ax = (np.asarray(geometry.angle_x_deg) if geometry.angle_x_deg is not None
          else _grid_positions(full_views[1], geometry.fov_x_deg))
    if ay.size != full_views[0] or ax.size != full_views[1]:
        raise ValueError(f"geometry has {ay.size}×{ax.size} view angles but the light field has "
                         f"{full_views[0]}×{full_views[1]} views")
    return ay, ax


def select_geometry(geometry: Geometry, full_views: tuple[int, int], full_res: tuple[int, int],
                    u_idx: np.ndarray, v_idx: np.ndarray, window: Window) -> Geometry:
    """The geometry of the selected views and window, given that of the whole light field.

    Returns ``geometry`` itself when the selection keeps everything.
    """
    s_full, t_full = full_res
    all_views = (len(u_idx) == full_views[0] and len(v_idx) == full_views[1]
                 and np.array_equal(u_idx, np.arange(full_views[0]))
                 and np.array_equal(v_idx, np.arange(full_views[1])))
    whole = (window.y0, window.y1, window.x0, window.x1) == (0, s_full, 0, t_full)
    if all_views and whole:
        return geometry
    py, px = _positions(geometry, full_views)
    py, px = py[u_idx].astype(float), px[v_idx].astype(float)
    size = geometry.image_size_mm
    if size is not None and not whole:
        pitch_y, pitch_x = size[0] / s_full, size[1] / t_full
        dy = ((window.y0 + window.y1) / 2 - s_full / 2) * pitch_y
        dx = ((window.x0 + window.x1) / 2 - t_full / 2) * pitch_x
        size = ((window.y1 - window.y0) * pitch_y, (window.x1 - window.x0) * pitch_x)
        if isinstance(geometry, PerspectiveGeometry):
            py, px = py - dy, px - dx
    ext_y, ext_x = float(py.max() - py.min()), float(px.max() - px.min())
    if isinstance(geometry, PerspectiveGeometry):
        return replace(geometry, baseline_y_mm=ext_y, baseline_x_mm=ext_x, image_size_mm=size,
                       camera_y_mm=tuple(py.tolist()), camera_x_mm=tuple(px.tolist()))
    assert isinstance(geometry, ObliqueGeometry)
    return replace(geometry, fov_y_deg=ext_y, fov_x_deg=ext_x, image_size_mm=size,
                   angle_y_deg=tuple(py.tolist()), angle_x_deg=tuple(px.tolist()))


def scale_geometry(geometry: Geometry, factor: float) -> Geometry:
    """Scale every length of ``geometry`` by ``factor`` (ray directions stay the same).

    A light field captured at scene scale (the HCI benchmark's image plane is about a metre
    wide) shows the same views on a display of another size when its geometry is scaled
    uniformly: the rays keep their angles, depths scale with the factor.
    """
    if not factor > 0:
        raise ValueError(f"geometry scale must be > 0, got {factor!r}")
    size = None if geometry.image_size_mm is None else (
        geometry.image_size_mm[0] * factor, geometry.image_size_mm[1] * factor)
    shift = (geometry.image_shift_mm[0] * factor, geometry.image_shift_mm[1] * factor)
    if isinstance(geometry, ObliqueGeometry):
        return replace(geometry, image_size_mm=size, image_shift_mm=shift)
    return replace(
        geometry, image_shift_mm=shift, baseline_y_mm=geometry.baseline_y_mm * factor,
        baseline_x_mm=geometry.baseline_x_mm * factor,
        camera_distance_mm=geometry.camera_distance_mm * factor, image_size_mm=size,
        camera_y_mm=None if geometry.camera_y_mm is None else tuple(
            c * factor for c in geometry.camera_y_mm),
        camera_x_mm=None if geometry.camera_x_mm is None else tuple(
            c * factor for c in geometry.camera_x_mm))
