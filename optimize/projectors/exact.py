"""The matrix-free projector with the exact (Snell) crossings of a refracting stack.

:class:`ExactProjector` computes every ray's crossings on the fly with the kernels of
:mod:`optimize.projectors.kernels.exact`: perspective rays through the radial warp about each
camera's foot point, oblique views through per-view tables (separable per view).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from optimize.display import Display
from optimize.lightfield import Geometry, ObliqueGeometry, PerspectiveGeometry
from optimize.projectors.base import (
    OPERATIONS,
    FusedProjector,
    Kernels,
    Projector,
    Scratch,
    exercise,
    restricted,
    warm_up_once,
)
from optimize.projectors.kernels import exact as exact_kernels
from optimize.projectors.kernels.fused import absent
from optimize.projectors.kernels.separable import default_chunks
from optimize.projectors.separable import TableKernels, table_tuple
from optimize.rays import AxisTables, RayLayout, axis_tables, posed_crossings, ray_layout
from optimize.refraction import OBLIQUE, ExactRays, exact_matrix, exact_rays, ray_display
from optimize.stack import Stack

if TYPE_CHECKING:  # scipy is imported where it is used (a solve needs none)
    import scipy.sparse as sp


def oblique_view_tables(rays: ExactRays, layout: RayLayout) -> tuple[AxisTables, AxisTables]:
    """Per-view tables ``(rows, cols)``, each ``(U·V, N, pixels)``, of oblique views through a
    stack: view ``v = i·V + j`` crosses layer ``n`` at ``(y_s + o_y[i, j, n], x_s +
    o_x[i, j, n])`` (:func:`optimize.refraction.oblique_offsets`), exact and separable per view."""
    display = layout.display
    n_views = rays.oy.shape[0] * rays.oy.shape[1]
    y = rays.ys[None, None, :] + rays.oy.reshape(n_views, -1)[:, :, None]
    x = rays.xs[None, None, :] + rays.ox.reshape(n_views, -1)[:, :, None]
    y, x, _fy, _fx = posed_crossings(display, y, x, None, None)  # unrotated poses only
    return (axis_tables(y, display.height_mm, display.rows, layout.interpolation),
            axis_tables(x, display.width_mm, display.cols, layout.interpolation))


def tiny_exact_projector(oblique: bool, dtype: type | np.dtype) -> ExactProjector:
    """An :class:`ExactProjector` of a tiny glass stack (perspective, or ``oblique``): what the
    exact kernels are compiled on (:meth:`~optimize.projectors.base.FusedProjector.prepare`)."""
    display = Display(layers=2, rows=4, cols=4, height_mm=4.0, width_mm=4.0, thickness_mm=1.0,
                      stack=Stack.uniform(2, 1.0, "glass"))
    g: Geometry = ObliqueGeometry(2.0, 2.0) if oblique else PerspectiveGeometry(1.0, 1.0, 20.0)
    return ExactProjector(ray_layout(g, display, (2, 2), (4, 4)),
                          exact_rays(g, display, (2, 2), (4, 4)), g, dtype)


class PerspectiveKernels:
    """The exact kernels (:mod:`optimize.projectors.kernels.exact`) of the rays ``ray``
    (:meth:`optimize.refraction.ExactRays.args`) over ``layout`` with their scratch: the
    :class:`Kernels <optimize.projectors.base.Kernels>` of the perspective
    :class:`ExactProjector`."""

    name = "exact"
    dispatchers: ClassVar[dict[str, tuple]] = {
        "forward": (exact_kernels.forward_kernel,),
        "adjoint": (exact_kernels.adjoint_kernel,),
        "fused": (exact_kernels.fused_pass_kernel,),
        "row_sums": (exact_kernels.row_sums_kernel,),
    }

    def __init__(self, ray: tuple, layout: RayLayout, chunks: int, scratch: Scratch) -> None:
        self.ray, self.layout, self.stat_rows, self._scratch = ray, layout, chunks, scratch
        u_count, v_count = layout.views
        self.tasks = exact_kernels.default_tasks(u_count * v_count * layout.resolution[0])
        self._chunks: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def chunk(self) -> tuple[np.ndarray, np.ndarray]:
        """The layer rows each chunk of image rows touches, from the crossings (computed on
        first use: a forward projection alone does not need them)."""
        if self._chunks is None:
            layout = self.layout
            self._chunks = exact_kernels.chunk_rows(self.ray, layout.views, layout.resolution[0],
                                                    layout.display.layers, self.stat_rows)
        return self._chunks

    def _lanes(self, chans: int) -> int:
        return exact_kernels.lanes(chans, bool(self.ray[12]))

    def _spread(self, chans: int, name: str = "zt") -> np.ndarray:
        """Scratch of the chunks' spread layer rows, ``(chunks, N, rows, W, lanes)``: four
        lanes per pixel for bilinear RGB (:func:`optimize.projectors.kernels.exact.lanes`)."""
        base, stop = self.chunk
        rows = max(1, int((stop - base).max()))
        d = self.layout.display
        return self._scratch.get(name, (self.stat_rows, d.layers, rows, d.cols, self._lanes(chans)))

    def _padded(self, chans: int) -> np.ndarray:
        """Scratch of the layers in four lanes per pixel, ``(N, H·W·4)``, for bilinear RGB
        (a placeholder otherwise)."""
        if self._lanes(chans) != 4:
            return self._scratch.get("a4", (1, 4))
        d = self.layout.display
        return self._scratch.get("a4", (d.layers, d.rows * d.cols * 4))

    def forward(self, alpha: np.ndarray, out: np.ndarray) -> None:
        exact_kernels.forward_kernel(alpha, self._padded(alpha.shape[3]), self.ray, self.tasks, out)

    def adjoint(self, rays: np.ndarray, out: np.ndarray) -> None:
        exact_kernels.adjoint_kernel(rays, self.ray, self.chunk, self._spread(rays.shape[4]), out)

    def fused_pass(self, kind: int, weighted: bool, alpha: np.ndarray, target: np.ndarray,
                   linear: np.ndarray, consts: tuple, out: np.ndarray, curv: np.ndarray,
                   stats: np.ndarray) -> None:
        chans = alpha.shape[3]
        zt_curv = self._spread(chans, "zt_curv") if curv.shape[0] > 0 else absent(out.dtype, 5)
        bits = self._scratch.bits((self.stat_rows, linear.shape[3] * chans))
        exact_kernels.fused_pass_kernel(alpha, self._padded(chans), target, linear, self.ray,
                                        consts, kind, weighted, self.chunk, self._spread(chans),
                                        zt_curv, bits, out, curv, stats)


class ExactProjector(FusedProjector):
    """Matrix-free ``P`` with the exact (Snell) crossings of every ray (refracting stacks).

    The crossings are computed on the fly, ray row by ray row, and interpolated in 2-D directly
    from ``alpha`` (:mod:`optimize.projectors.kernels.exact`): perspective rays through the
    tabulated radial warp about each camera's foot point. Oblique views, separable per view,
    run the separable kernels on their exact per-view tables
    (:func:`oblique_view_tables`, :class:`~optimize.projectors.separable.TableKernels`). Row
    and column sums come from the exact kernels (``P 1`` and ``Pᵀ 1``); for oblique views,
    whose ``P`` is applied from per-view float32 tables, they agree with it to float32 rounding
    (hits and misses identical).

    Parameters
    ----------
    layout
        Rays and display (its paraxial tables are not used: shapes and interpolation only).
    rays
        The exact ray description, :func:`optimize.refraction.exact_rays`.
    geometry
        The light field's geometry (to restrict views).
    dtype
        ``float32`` (default) or ``float64``.
    chunks
        Image-row chunks of the back projection (default: one per thread, at most 8).
    model
        The ray model ``rays`` trace: ``"exact"`` (default), or ``"paraxial"`` / ``"air"``
        for the straight rays of :func:`optimize.refraction.ray_display`: the 2-D path of a
        display with a rotated layer, whose per-axis tables cannot hold the rotation.

    Layers at a pose (:attr:`optimize.display.Display.poses`) are read at their poses; a
    rotated layer makes oblique views non-separable too, and they then run the 2-D kernels.
    """

    def __init__(self, layout: RayLayout, rays: ExactRays, geometry: Geometry,
                 dtype: type | np.dtype = np.float32, chunks: int | None = None,
                 model: str = "exact"):
        super().__init__(layout, dtype)
        ray_display(layout.display, model)  # checks the model's name
        self.model = model
        self.rays = rays
        self.geometry = geometry
        self.chunks = min(chunks or default_chunks(), layout.resolution[0])
        self._ray = rays.args()
        self._perspective = PerspectiveKernels(self._ray, layout, self.chunks, self._scratch)
        self._kernels: Kernels = self._perspective
        if rays.mode == OBLIQUE and not layout.display.rotated:
            # separable per view: the separable kernels on per-view tables
            rows, cols = oblique_view_tables(rays, layout)
            self._kernels = TableKernels(table_tuple(rows, self.dtype), table_tuple(cols, self.dtype),
                                         True, self.chunks, self._scratch)

    def sparse_matrix(self) -> sp.csr_matrix:
        """The same exact (Snell) crossings as a CSR matrix (:func:`optimize.refraction.exact_matrix`)."""
        layout = self.layout
        return exact_matrix(self.geometry, ray_display(layout.display, self.model), layout.views,
                            layout.resolution, self.dtype, layout.interpolation)

    def _tiny(self) -> ExactProjector:
        return tiny_exact_projector(self.rays.mode == OBLIQUE, self.dtype)

    def prepare(self, operations: Iterable[str] = tuple(OPERATIONS)) -> None:
        super().prepare(operations)
        if "row_sums" in operations:  # the exact kernels' own, whatever the view mode
            warm_up_once("exact", self.dtype, "row_sums", (exact_kernels.row_sums_kernel,),
                         lambda: exercise(tiny_exact_projector(False, self.dtype), "row_sums"))

    def row_sums(self) -> np.ndarray:
        if self._row_sums is None:
            self.prepare(("row_sums",))
            out = np.empty(self.ray_shape, dtype=self.dtype)
            exact_kernels.row_sums_kernel(self._ray, self.layer_shape[0], self._perspective.tasks,
                                          out)
            self._row_sums = out
        return self._row_sums

    def column_sums(self) -> np.ndarray:
        if self._column_sums is None:
            ones = np.ones((*self.ray_shape, 1), dtype=self.dtype)
            self._column_sums = np.maximum(self.adjoint(ones)[..., 0], 0)
        return self._column_sums

    def missed_rays(self) -> int:
        return int(np.count_nonzero(self.row_sums() == 0))

    def restrict_views(self, view_rows: np.ndarray | None,
                       view_cols: np.ndarray | None) -> Projector:
        geometry, views, layout = restricted(self.geometry, self.layout, view_rows, view_cols)
        return ExactProjector(layout, exact_rays(geometry, ray_display(layout.display, self.model),
                                                 views, layout.resolution, layout.interpolation),
                              geometry, self.dtype, self.chunks, self.model)
