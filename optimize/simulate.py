"""What the display shows: the emitted light field ``exp(−P alpha)`` for any set of views."""

from __future__ import annotations

import numpy as np

from optimize.display import Display
from optimize.lightfield import Geometry, LightField
from optimize.projectors import make_projector, resolve_refraction
from optimize.rays import Interpolation
from optimize.validation import require_finite_array


def simulate(display: Display, transmittance: np.ndarray, geometry: Geometry,
             views: tuple[int, int], resolution: tuple[int, int],
             interpolation: Interpolation = "bilinear", name: str = "simulation",
             refraction: str = "exact") -> LightField:
    """Render the light field the layers emit for ``views × resolution`` rays of ``geometry``.

    Parameters
    ----------
    display
        The display the layers belong to.
    transmittance
        ``(N, H, W, C)`` in ``(0, 1]``.
    geometry
        Which rays to render: the input's geometry, or one with explicit camera positions
        (``camera_y_mm``/``camera_x_mm``) or angles for views that were not in the input.
    views, resolution
        ``(U, V)`` and ``(S, T)`` of the rendered light field.
    interpolation
        As used by the solve (the printed pixels are what the projector models); ``"box"``
        through the exact trace reads ``"bilinear"`` (the exact kernels have no box weights;
        the two agree for a footprint of one layer pixel).
    name
        Name of the returned light field.
    refraction
        Ray model of a refracting stack: ``"exact"`` (default: Snell's law per ray, what the
        printed stack shows) or ``"paraxial"`` (what a paraxial solve assumed); ignored in air.
    """
    t = np.asarray(transmittance)
    expected = (display.layers, display.rows, display.cols)
    if t.ndim != 4 or t.shape[:3] != expected:
        raise ValueError(f"transmittance must have shape {(*expected, 'C')}, got {t.shape}")
    require_finite_array("transmittance", t)
    if t.min() <= 0 or t.max() > 1 + 1e-6:
        raise ValueError(f"transmittance must lie in (0, 1], found [{t.min()}, {t.max()}]")
    if interpolation == "box" and resolve_refraction(display, refraction) == "exact":
        interpolation = "bilinear"  # no exact box kernels; equal to box at a 1 px footprint
    proj = make_projector(geometry, display, views, resolution, interpolation,
                          refraction=refraction)
    alpha = -np.log(t.astype(np.float32))
    e = proj.emitted(alpha)
    return LightField(np.clip(e, 0.0, 1.0, out=e), geometry, name=name)
