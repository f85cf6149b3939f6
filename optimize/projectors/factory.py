"""Choosing and building a projector: kinds, ray models of a refracting stack, and the
factories :func:`make_projector` (from a geometry) and :func:`projector_for_layout` (from ready
ray tables)."""

from __future__ import annotations

import numpy as np

from optimize import choices
from optimize.display import Display
from optimize.lightfield import Geometry
from optimize.projectors.base import Projector
from optimize.projectors.exact import ExactProjector
from optimize.projectors.explicit import ExplicitProjector
from optimize.projectors.rowwise import RowwiseProjector, decoupled_rows
from optimize.projectors.separable import MatrixFreeProjector
from optimize.rays import Interpolation, RayLayout, ray_layout
from optimize.refraction import exact_rays, ray_display

#: Projector kinds of :func:`projector_for_layout` (defined without kernels in
#: :mod:`optimize.choices`, for the command-line parsers).
PROJECTOR_KINDS = choices.PROJECTOR_KINDS

#: Ray models of a refracting stack (see :func:`resolve_refraction`).
REFRACTION_MODELS = ("exact", "paraxial")

#: The model a projector uses when none is asked for and the stack refracts: the paraxial
#: tables, because the exact kernels cost about 6× (perspective) and 3× (oblique) an air
#: iteration (bench/bench_refract.py), beyond the 1.5× the speed target allows. The plan
#: (:mod:`optimize.plan`) switches to ``"exact"`` where the paraxial error is visible; the
#: simulation always uses ``"exact"``.
DEFAULT_REFRACTION = "paraxial"


def resolve_refraction(display: Display, refraction: str | None = None) -> str:
    """The ray model a projector for ``display`` uses: ``"air"``, ``"paraxial"`` or ``"exact"``.

    Without a refracting stack every model is the same straight-line model (``"air"``).
    With one, ``refraction`` picks ``"exact"`` (Snell's law per ray; non-separable kernels) or
    ``"paraxial"`` (each slab an air gap of ``d / n``; the separable per-axis tables);
    ``None`` means :data:`DEFAULT_REFRACTION`.
    """
    if refraction is not None and refraction not in REFRACTION_MODELS:
        raise ValueError(f"refraction must be one of {', '.join(REFRACTION_MODELS)}, "
                         f"got {refraction!r}")
    if not display.refracting:
        return "air"
    return refraction or DEFAULT_REFRACTION


def make_projector(geometry: Geometry, display: Display, views: tuple[int, int],
                   resolution: tuple[int, int], interpolation: Interpolation = "bilinear",
                   kind: str = "matrix-free", dtype: type | np.dtype = np.float32,
                   refraction: str | None = None) -> Projector:
    """Build a projector for a light field of ``views × resolution`` on ``display``.

    ``kind`` is one of :data:`PROJECTOR_KINDS` (see :func:`projector_for_layout`);
    ``refraction`` the ray model of a refracting stack, ``"exact"`` or ``"paraxial"``
    (:func:`resolve_refraction`; ignored in air). The exact model's matrix-free projector is
    :class:`ExactProjector` for both matrix-free kinds; it has nearest and bilinear weights
    only (``"box"`` needs the per-axis tables: air or paraxial). Several rays per view pixel:
    :func:`optimize.supersample.pixel_average_projector`.

    Layers at a pose (:attr:`Display.poses`) are read at their poses: offsets and scales
    shift and scale the per-axis tables (the separable kernels, as fast as without poses); a
    rotated layer is not separable, and its projector traces every ray (the 2-D kernels of
    :class:`ExactProjector`, or the per-ray explicit matrix) in the same ray model.
    """
    model = resolve_refraction(display, refraction)
    if model == "exact" and interpolation == "box":
        raise ValueError("box weights exist for the per-axis ray tables only (air or paraxial "
                         "refraction); the exact kernels have nearest and bilinear weights: use "
                         "refraction='paraxial' or another interpolation")
    if display.rotated and interpolation == "box":
        raise ValueError("box weights exist for the per-axis ray tables only, and a layer's "
                         "pose rotates it (the 2-D kernels have nearest and bilinear weights): "
                         "use another interpolation")
    layout = ray_layout(geometry, display, views, resolution, interpolation)
    if model != "exact" and not display.rotated:
        return projector_for_layout(layout, kind, dtype)
    # per-ray crossings: the exact trace, or the straight rays of a rotated layer (the
    # per-axis tables cannot hold a rotation)
    if kind in ("matrix-free", "matrix-free-2d"):
        return ExactProjector(layout, exact_rays(geometry, ray_display(display, model), views,
                                                 resolution, interpolation), geometry, dtype,
                              model=model)
    if kind == "explicit":
        return ExplicitProjector(layout, dtype, (geometry, interpolation), model)
    raise ValueError(f"projector kind must be one of {', '.join(PROJECTOR_KINDS)}, got {kind!r}")


def projector_for_layout(layout: RayLayout, kind: str = "matrix-free",
                         dtype: type | np.dtype = np.float32) -> Projector:
    """A projector of ``kind`` over ready ray tables (e.g. a tile's, from :mod:`optimize.tiling`).

    ``"matrix-free"`` (default) picks the 1-D row kernels
    (:class:`~optimize.projectors.rowwise.RowwiseProjector`) when the rows of ``layout`` do not couple
    and the 2-D kernels otherwise; ``"matrix-free-2d"`` always takes the 2-D kernels;
    ``"explicit"`` builds the CSR matrix. All use the per-axis (air or paraxial) model.
    """
    if kind == "matrix-free":
        if decoupled_rows(layout) is not None:
            return RowwiseProjector(layout, dtype)
        return MatrixFreeProjector(layout, dtype)
    if kind == "matrix-free-2d":
        return MatrixFreeProjector(layout, dtype)
    if kind == "explicit":
        return ExplicitProjector(layout, dtype)
    raise ValueError(f"projector kind must be one of {', '.join(PROJECTOR_KINDS)}, got {kind!r}")
