"""The scene's depth range from the light field itself, and the baseline scale that fits it.

Plane sweep: a point at depth ``z`` appears in the view with camera coordinate ``c`` (camera
position in mm for perspective, ``tan θ`` for oblique views) shifted on the image plane by
``m · c`` mm, with the *slope* ``m = (z − Z_s) / (z − Z_u)`` (perspective, from the ray
crossing formula) or ``m = −(z − Z_s)`` (oblique). For candidate slopes the views of the
centre row and column are shifted back and compared; the per-pixel variance across views,
averaged over a small window, is least at the true slope. Texture-less pixels (whose cost
hardly varies with the slope) are not trusted; the range is taken from robust extremes of the
trusted pixels, so a few wrong pixels do not widen it.

Scaling the baseline by ``k`` (the cameras, or the view tangents, ``k`` times farther apart,
same images) divides every slope by ``k``: the scene's depth shrinks toward the image plane.
:func:`suggest_baseline` picks the smallest ``k ≥ 1`` that brings the scene into the display's
depth of field (:mod:`optimize.dof`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from optimize.display import Display
from optimize.dof import Bound, default_frequency, depth_of_field
from optimize.lightfield import Geometry, ObliqueGeometry, PerspectiveGeometry, image_plane_size


def camera_coordinates(geometry: Geometry, views: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Camera coordinate per view row and column (mm for perspective, ``tan θ`` for oblique)."""
    if isinstance(geometry, PerspectiveGeometry):
        return geometry.positions(*views)
    return geometry.tangents(*views)


def slope_of_depth(geometry: Geometry, display: Display, z_mm: np.ndarray | float) -> np.ndarray:
    """Image-plane shift per unit camera coordinate of a point at depth ``z_mm``."""
    w = np.asarray(z_mm, dtype=np.float64) - display.resolved_image_plane_mm
    if isinstance(geometry, PerspectiveGeometry):
        return w / (w - geometry.camera_distance_mm)
    return -w


def depth_of_slope(geometry: Geometry, display: Display, slope: np.ndarray | float) -> np.ndarray:
    """Inverse of :func:`slope_of_depth`: depth ``z`` (mm) of a slope."""
    m = np.asarray(slope, dtype=np.float64)
    if isinstance(geometry, PerspectiveGeometry):
        if np.any(m >= 1):
            raise ValueError(f"slope {m.max()} lies behind the camera plane")
        return display.resolved_image_plane_mm + m * geometry.camera_distance_mm / (m - 1.0)
    return display.resolved_image_plane_mm - m


#: Below this fraction of trusted pixels a depth range is called partial (the baseline
#: suggestion says so): large regions, e.g. smooth or dark ones, did not take part.
PARTIAL_TRUST = 0.25


def _trusted(contrast: np.ndarray, mean: np.ndarray, edge: np.ndarray) -> np.ndarray:
    """Pixels whose cost curve is distinct enough to trust, judged relative to the local
    signal: the cost is a variance of intensities, so a dark region's contrast is small in
    absolute terms although its texture is as clear as a bright one's; dividing by the local
    mean intensity squared makes trust independent of brightness (a region ``k`` times
    brighter has ``k²`` the contrast and ``k²`` the normaliser)."""
    floor = 1e-3 * max(float(np.max(mean)), 1e-6)  # black: no signal, no trust
    relative = contrast / (np.maximum(mean, floor) ** 2)
    return (relative >= 0.2 * np.percentile(relative, 95)) & ~edge & (mean > floor)


@dataclass(frozen=True)
class DepthRange:
    """Estimated depth range of a scene.

    Attributes
    ----------
    z_min_mm, z_max_mm
        Farthest and nearest depth (display coordinates, ``z`` toward the viewer).
    slope_min, slope_max
        The matching slopes (see the module docstring).
    disparity_px
        ``(at z_max, at z_min)``: image shift in pixels between adjacent views along the axis
        with more views (horizontal when equal); "at z_max" is the near end.
    trusted_fraction
        Fraction of the pixels whose cost curve was distinct enough to trust.
    trusted_map
        Which pixels were trusted, ``(S', T')`` bool at the resolution analysed (the views
        block-averaged to at most ``max_size``); ``None`` if not kept.
    """

    z_min_mm: float
    z_max_mm: float
    slope_min: float
    slope_max: float
    disparity_px: tuple[float, float]
    trusted_fraction: float
    trusted_map: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def partial(self) -> bool:
        """``True`` if the range rests on fewer than :data:`PARTIAL_TRUST` of the pixels."""
        return self.trusted_fraction < PARTIAL_TRUST

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {"z_range_mm": [self.z_min_mm, self.z_max_mm],
                "slope_range": [self.slope_min, self.slope_max],
                "disparity_px_per_view": list(self.disparity_px),
                "trusted_fraction": self.trusted_fraction}


def _shift(img: np.ndarray, dy: float, dx: float) -> tuple[np.ndarray, np.ndarray]:
    """``img`` sampled at ``(k + dy, l + dx)`` (bilinear) and where that lies inside."""
    s_count, t_count = img.shape
    out = img
    valid = np.ones((s_count, t_count), dtype=bool)
    for axis, d, n in ((0, dy, s_count), (1, dx, t_count)):
        k0 = math.floor(d)
        f = d - k0
        idx = np.arange(n) + k0
        ok = (idx >= 0) & (idx + (1 if f > 0 else 0) <= n - 1)
        a = np.take(out, np.clip(idx, 0, n - 1), axis=axis)
        b = np.take(out, np.clip(idx + 1, 0, n - 1), axis=axis)
        out = (1.0 - f) * a + f * b
        valid &= ok[:, None] if axis == 0 else ok[None, :]
    return out, valid


def _costs(views: list[tuple[np.ndarray, float, float]], slopes: np.ndarray, window: int) -> np.ndarray:
    """Window-averaged variance across views per candidate slope: ``(slopes, S, T)``."""
    from scipy.ndimage import uniform_filter  # here: a solve without --baseline auto needs no scipy

    s_count, t_count = views[0][0].shape
    out = np.empty((slopes.size, s_count, t_count), dtype=np.float32)
    for n, m in enumerate(slopes):
        total = np.zeros((s_count, t_count))
        square = np.zeros((s_count, t_count))
        count = np.zeros((s_count, t_count))
        for img, sy, sx in views:
            v, ok = _shift(img, m * sy, m * sx)
            total += np.where(ok, v, 0.0)
            square += np.where(ok, v * v, 0.0)
            count += ok
        safe = np.maximum(count, 1)
        var = np.where(count >= 2, square / safe - (total / safe) ** 2, 1.0)
        out[n] = uniform_filter(np.maximum(var, 0.0), size=window, mode="nearest")
    return out


def _best(costs: np.ndarray, slopes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel: refined best slope (parabola through the minimum), cost contrast, edge flag."""
    k = np.argmin(costs, axis=0)
    n = slopes.size
    rows, cols = np.indices(k.shape)
    c0 = costs[k, rows, cols]
    km = np.clip(k - 1, 0, n - 1)
    kp = np.clip(k + 1, 0, n - 1)
    cm = costs[km, rows, cols]
    cp = costs[kp, rows, cols]
    denom = cm - 2 * c0 + cp
    inner = (denom > 1e-12) & (k > 0) & (k < n - 1)
    off = np.where(inner, 0.5 * (cm - cp) / np.where(denom > 1e-12, denom, 1), 0)
    step = slopes[1] - slopes[0] if n > 1 else 0.0
    best = slopes[k] + np.clip(off, -0.5, 0.5) * step
    contrast = costs.mean(axis=0) - c0
    edge = (k == 0) | (k == n - 1)
    return best, contrast, edge


def estimate_depth_range(data: np.ndarray, geometry: Geometry, display: Display, *,
                         max_shift_px: float | None = None, window: int = 5,
                         tail: float = 0.01, max_size: int = 160) -> DepthRange:
    """Estimate the depth range of the light field ``data`` ``(U, V, S, T, C)`` by plane sweep.

    Parameters
    ----------
    data
        The light field (linear, in [0, 1]).
    geometry, display
        Its rays and the display's image plane.
    max_shift_px
        Largest image shift searched at the outermost view (default: a quarter of the image).
    window
        Side of the cost-averaging window (pixels).
    tail
        Fraction of trusted pixels ignored at each end of the range (objects covering less of
        the view than this are not counted).
    max_size
        Views larger than this are block-averaged down first.
    """
    from scipy.ndimage import uniform_filter

    a = np.asarray(data)
    if a.ndim != 5:
        raise ValueError(f"light field must have shape (U, V, S, T, C), got {a.shape}")
    u_count, v_count, s_count, t_count, _c = a.shape
    if u_count * v_count < 2:
        raise ValueError("depth estimation needs at least two views")
    if not 0 <= tail < 0.5:
        raise ValueError(f"tail must lie in [0, 0.5), got {tail!r}")
    cy, cx = camera_coordinates(geometry, (u_count, v_count))
    img_h, img_w = image_plane_size(geometry, display.height_mm, display.width_mm)
    f = max(1, math.ceil(max(s_count, t_count) / max_size))
    s2, t2 = s_count // f, t_count // f
    py, px = img_h / s_count * f, img_w / t_count * f
    ic, jc = u_count // 2, v_count // 2
    picks = sorted({(ic, j) for j in range(v_count)} | {(i, jc) for i in range(u_count)})
    views = []
    for i, j in picks:
        img = a[i, j, : s2 * f, : t2 * f].astype(np.float64).mean(axis=-1)
        img = img.reshape(s2, f, t2, f).mean(axis=(1, 3))
        views.append((img, cy[i] / py, cx[j] / px))  # shift in px per unit slope
    reach = max(max(abs(sy), abs(sx)) for _img, sy, sx in views)
    if reach == 0:
        raise ValueError("all views share one camera coordinate: no parallax to measure")
    limit = (max_shift_px / f if max_shift_px else 0.25 * min(s2, t2)) / reach
    coarse = np.linspace(-limit, limit, 2 * math.ceil(limit * reach) + 1)
    # local signal of the centre view, the scale the cost contrast is judged against
    mean = uniform_filter(views[picks.index((ic, jc))][0], size=window, mode="nearest")
    best, contrast, edge = _best(_costs(views, coarse, window), coarse)
    trusted = _trusted(contrast, mean, edge)
    if not trusted.any():
        raise ValueError("the light field has no texture to measure depth from")
    lo, hi = np.quantile(best[trusted], [tail, 1 - tail])
    step = coarse[1] - coarse[0]
    fine = np.arange(lo - 2 * step, hi + 2 * step + 1e-12, 0.05 / reach)
    best, contrast, edge = _best(_costs(views, fine, window), fine)
    trusted = _trusted(contrast, mean, edge)
    if not trusted.any():
        raise ValueError("the light field has no texture to measure depth from")
    m_lo, m_hi = (float(v) for v in np.quantile(best[trusted], [tail, 1 - tail]))
    z = depth_of_slope(geometry, display, np.array([m_lo, m_hi]))
    axis_c, pitch = (cx, img_w / t_count) if v_count >= u_count else (cy, img_h / s_count)
    spacing = (axis_c.max() - axis_c.min()) / max(1, axis_c.size - 1)
    disp = (float(m_lo * spacing / pitch), float(m_hi * spacing / pitch))
    near_first = z[0] > z[1]
    return DepthRange(float(min(z)), float(max(z)), m_lo, m_hi,
                      disp if near_first else disp[::-1], float(trusted.mean()), trusted)


#: Smallest baseline scale :func:`suggest_baseline` applies. The plane sweep's range is good to
#: about 10–20 % of the slope at its ends (the sample glass scenes, whose masks lie exactly on
#: the layers, are estimated 0.6 and 1.9 mm beyond the front layer, asking for ×1.08 and
#: ×1.22), and scaling an exactly displayable scene by that much cost 2.2 and 4.1 dB as
#: printed (bench/RESULTS.md, "baseline auto"); a scene that truly exceeds the depth
#: of field asks for far more (the sample scenes: ×4.2–4.5, +2.8 to +3.4 dB).
MIN_BASELINE_SCALE = 1.25


@dataclass(frozen=True)
class BaselineSuggestion:
    """A baseline scale ``scale ≥ 1`` and why (``reason``), with the depth of field it targets."""

    scale: float
    reason: str
    depth_of_field: dict
    scaled_range_mm: tuple[float, float]

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {"scale": self.scale, "reason": self.reason, "depth_of_field": self.depth_of_field,
                "scaled_z_range_mm": list(self.scaled_range_mm)}


def suggest_baseline(depth: DepthRange, geometry: Geometry, display: Display,
                     resolution: tuple[int, int], *, frequency: float | None = None,
                     bound: Bound = "expected") -> BaselineSuggestion:
    """The smallest baseline scale that brings ``depth`` into the display's depth of field.

    The depth of field is where the bound (eq. 4.8 by default) reaches ``frequency`` (default:
    :func:`optimize.dof.default_frequency`, full resolution). Scaling by ``k`` divides every
    slope by ``k``; ``k = 1`` when the scene already fits.
    """
    img_h, img_w = image_plane_size(geometry, display.height_mm, display.width_mm)
    pitch = max(img_h / resolution[0], img_w / resolution[1])
    freq = frequency if frequency is not None else default_frequency(display, pitch)
    dof = depth_of_field(display, freq, bound)
    if dof.half_mm <= 0:
        raise ValueError(f"the display shows {freq:.3g} cycles/mm at no depth; lower the frequency")
    if not dof.near_mm < display.resolved_image_plane_mm < dof.far_mm:
        rng = f"[{depth.z_min_mm:.1f}, {depth.z_max_mm:.1f}] mm"
        return BaselineSuggestion(
            1.0, (f"scene depth {rng}; the image plane (z = {display.image_plane_mm:+.3g} mm) lies "
                  f"outside the depth of field [{dof.near_mm:.1f}, {dof.far_mm:.1f}] mm, so no "
                  "baseline scale brings the scene into it (scaling compresses depth toward the "
                  "image plane): put the image plane inside it (--image-plane-mm)"),
            dof.to_dict(), (depth.z_min_mm, depth.z_max_mm))
    near_lim, far_lim = slope_of_depth(geometry, display, np.array([dof.far_mm, dof.near_mm]))
    k = 1.0
    if depth.slope_min < 0:
        k = max(k, depth.slope_min / near_lim)
    if depth.slope_max > 0:
        k = max(k, depth.slope_max / far_lim)
    scaled = depth_of_slope(geometry, display, np.array([depth.slope_max, depth.slope_min]) / k)
    rng = f"[{depth.z_min_mm:.1f}, {depth.z_max_mm:.1f}] mm"
    dof_txt = (f"depth of field [{dof.near_mm:.1f}, {dof.far_mm:.1f}] mm at {freq:.3g} cycles/mm "
               f"(eq. {'4.8' if bound == 'expected' else '4.7'})")
    if k <= 1.0 + 1e-9:
        reason = f"scene depth {rng} lies inside the {dof_txt}"
        k = 1.0
    elif k < MIN_BASELINE_SCALE:
        reason = (f"scene depth {rng} exceeds the {dof_txt} by less than the estimate's "
                  f"uncertainty (×{k:.3g} < ×{MIN_BASELINE_SCALE:g}): not scaled")
        k, scaled = 1.0, np.array([depth.z_max_mm, depth.z_min_mm])
    else:
        reason = (f"scene depth {rng} exceeds the {dof_txt}: baseline ×{k:.3g} compresses it to "
                  f"[{scaled[0]:.1f}, {scaled[1]:.1f}] mm")
    if depth.partial:
        reason += (f" (a partial estimate: only {depth.trusted_fraction:.0%} of the pixels had "
                   "texture to measure depth from; see trusted.png)")
    return BaselineSuggestion(float(k), reason, dof.to_dict(), (float(scaled[0]), float(scaled[1])))


def scale_baseline(geometry: Geometry, scale: float, views: tuple[int, int]) -> Geometry:
    """``geometry`` with the cameras (perspective) or view tangents (oblique) ``scale`` times apart."""
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"baseline scale must be a finite number > 0, got {scale!r}")
    if scale == 1.0:
        return geometry
    if isinstance(geometry, PerspectiveGeometry):
        cy, cx = geometry.positions(*views)
        return replace(geometry, baseline_y_mm=geometry.baseline_y_mm * scale,
                       baseline_x_mm=geometry.baseline_x_mm * scale,
                       camera_y_mm=tuple(float(v * scale) for v in cy) if geometry.camera_y_mm else None,
                       camera_x_mm=tuple(float(v * scale) for v in cx) if geometry.camera_x_mm else None)
    assert isinstance(geometry, ObliqueGeometry)
    ty, tx = geometry.tangents(*views)
    ay = tuple(math.degrees(math.atan(scale * t)) for t in ty)
    ax = tuple(math.degrees(math.atan(scale * t)) for t in tx)
    if max(abs(v) for v in (*ay, *ax)) >= 85:
        raise ValueError(f"baseline scale {scale:.3g} turns the views past 85 degrees")
    return replace(geometry, angle_y_deg=ay, angle_x_deg=ax)
