"""Several rays per view pixel: the solve models a view pixel as the average of a ray bundle.

A camera pixel averages the light of every ray over its footprint; the printed display shows
that average of *transmittances* (products along each ray), not the transmittance of the
average ray. :class:`PixelAverageProjector` wraps a projector of ``K × K`` times the image
resolution (``K²`` stratified rays per view pixel, as :mod:`optimize.as_printed` renders
them) and presents view pixels to the solvers:

* the **transmittance pass** (the ``transmittance`` solver) is exact for the bundle: every
  pixel's displayed value is ``ē = (1/K²) Σ_k exp(−P_k α)`` and the pass returns
  ``Pᵀ`` of ``(ē − L) ⊙ e_k / K²`` per ray with the error ``Σ (ē − L)²``, and the Gauss–Newton
  majorizer ``(1/K²) Pᵀ[e_k · (1/K²) Σ_k' e_k' r_k']`` (``r`` the rays' row sums);
* the **linear operator** (forward, adjoint, the SART pass, log-domain solvers) is the mean
  of the bundle's rows, ``P̄ = (1/K²) Σ_k P_k``: the absorbance averaged over the footprint,
  the linearisation of the pixel average; the SART pass reports the pixel-average error.

With ``nearest`` weights and the exact refraction model this *is* the as-printed model of the
layers (:func:`optimize.as_printed.simulate_as_printed` with the same ``K``), so a solve with
it minimises what the print shows. Memory: the bundle's rays, ``K²`` times the light field's
(the passes run one band of view rows at a time when that exceeds :data:`BAND_BYTES`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from optimize.display import Display
from optimize.lightfield import Geometry
from optimize.projector import PassResult, Projector, TransmittancePass, log_target, make_projector
from optimize.rays import Interpolation, ray_layout
from optimize.validation import require_int_at_least

#: Largest bundle array (bytes per channel) one pass holds at once; above it view rows run in bands.
BAND_BYTES = 256 * 2**20


def _mean(fine: np.ndarray, k: int) -> np.ndarray:
    """Mean over ``k × k`` blocks of the image axes of ``(U, V, S·k, T·k, C)`` (float64 sums)."""
    u, v, sk, tk, c = fine.shape
    return fine.reshape(u, v, sk // k, k, tk // k, k, c).mean(axis=(3, 5), dtype=np.float64)


def _spread(coarse: np.ndarray, k: int) -> np.ndarray:
    """Every pixel repeated over its ``k × k`` block: ``(U, V, S, T, C)`` → ``(U, V, S·k, T·k, C)``."""
    return np.repeat(np.repeat(coarse, k, axis=2), k, axis=3)


class PixelAverageProjector(Projector):
    """View pixels as bundles of ``samples²`` rays (see the module docstring).

    Parameters
    ----------
    fine
        Projector of the light field's views at ``samples ×`` its image resolution.
    samples
        ``K``, rays per view pixel along each axis (≥ 1).
    layout
        The ray layout at the light field's own resolution (shapes; its tables are unused).
    """

    def __init__(self, fine: Projector, samples: int, layout) -> None:
        super().__init__(layout, fine.dtype)
        require_int_at_least("samples", samples, 1)
        s, t = layout.resolution
        if fine.ray_shape != (*layout.views, s * samples, t * samples):
            raise ValueError(f"fine projector rays {fine.ray_shape} are not {samples}× the "
                             f"light field's {(*layout.views, s, t)}")
        self.fine = fine
        self.samples = int(samples)
        self.model = fine.model
        self._bands: list[tuple[int, int, Projector]] | None = None

    # ------------------------------------------------------------------ helpers
    def bands(self) -> list[tuple[int, int, Projector]]:
        """``(first view row, stop, projector of those rows)`` covering all view rows."""
        if self._bands is None:
            u_count, v_count, s_fine, t_fine = self.fine.ray_shape
            per_row = v_count * s_fine * t_fine * 4 * 3
            rows = max(1, min(u_count, BAND_BYTES // max(1, per_row)))
            if rows >= u_count:
                self._bands = [(0, u_count, self.fine)]
            else:
                self._bands = [(a, min(u_count, a + rows),
                                self.fine.restrict_views(np.arange(a, min(u_count, a + rows)), None))
                               for a in range(0, u_count, rows)]
        return self._bands

    # ------------------------------------------------------------------ the linear operator P̄
    def forward(self, alpha: np.ndarray) -> np.ndarray:
        a = self._check_layers(alpha)
        out = np.empty((*self.ray_shape, a.shape[3]), dtype=self.dtype)
        for first, stop, proj in self.bands():
            out[first:stop] = _mean(proj.forward(a), self.samples)
        return out

    def adjoint(self, rays: np.ndarray) -> np.ndarray:
        r = self._check_rays(rays)
        out = np.zeros((*self.layer_shape, r.shape[4]), dtype=np.float64)
        inv = self.dtype.type(1.0 / self.samples**2)
        for first, stop, proj in self.bands():
            out += proj.adjoint(_spread(r[first:stop], self.samples) * inv)
        return out.astype(self.dtype)

    def row_sums(self) -> np.ndarray:
        if self._row_sums is None:
            fine = self.fine.row_sums()[..., None]
            self._row_sums = _mean(fine, self.samples)[..., 0].astype(self.dtype)
        return self._row_sums

    def column_sums(self) -> np.ndarray:
        if self._column_sums is None:
            self._column_sums = (self.fine.column_sums() / self.samples**2).astype(self.dtype)
        return self._column_sums

    def missed_rays(self) -> int:
        """View pixels none of whose rays crosses a layer."""
        return int(np.count_nonzero(self.row_sums() == 0))

    def restrict_views(self, view_rows: np.ndarray | None,
                       view_cols: np.ndarray | None) -> PixelAverageProjector:
        fine = self.fine.restrict_views(view_rows, view_cols)
        layout = self.layout
        rows = layout.rows if view_rows is None else layout.rows.select(np.asarray(view_rows))
        cols = layout.cols if view_cols is None else layout.cols.select(np.asarray(view_cols))
        sub = replace(layout, views=tuple(fine.ray_shape[:2]), rows=rows, cols=cols)
        return PixelAverageProjector(fine, self.samples, sub)

    def emitted(self, alpha: np.ndarray) -> np.ndarray:
        """The pixel averages ``ē = (1/K²) Σ_k exp(−P_k alpha)`` (what the bundle shows)."""
        a = self._check_layers(alpha)
        out = np.empty((*self.ray_shape, a.shape[3]), dtype=self.dtype)
        for first, stop, proj in self.bands():
            out[first:stop] = _mean(proj.emitted(a), self.samples)
        return out

    # ------------------------------------------------------------------ passes
    def residual_backprojection(self, alpha: np.ndarray, target: np.ndarray | None,
                                linear: np.ndarray) -> PassResult:
        """SART pass on ``P̄``; ``squared_error`` is that of the pixel averages
        ``ē = mean exp(−P_k alpha)`` (what the bundle shows)."""
        a = self._check_layers(alpha)
        lin = np.asarray(linear)
        if target is None:
            target = log_target(lin, self.row_sums(), self.display.max_absorbance)
        k = self.samples
        rs_all = self.row_sums()[..., None].astype(np.float64)
        back = np.zeros((*self.layer_shape, a.shape[3]), dtype=np.float64)
        sq = 0.0
        wres = 0.0
        for first, stop, proj in self.bands():
            q = proj.forward(a)
            q_bar = _mean(q, k)
            np.negative(q, out=q)
            np.exp(q, out=q)
            e_bar = _mean(q, k)
            del q
            sq += float(np.sum((e_bar - lin[first:stop]) ** 2))
            rs = rs_all[first:stop]
            d = target[first:stop].astype(np.float64) - q_bar
            hit = rs > 0
            safe = np.where(hit, rs, 1.0)
            wres += float(np.sum(np.where(hit, d * d / safe, 0.0)))
            weighted = np.where(hit, d / safe, 0.0) / k**2
            back += proj.adjoint(_spread(weighted.astype(self.dtype), k))
        return PassResult(back.astype(self.dtype), sq, wres)

    def transmittance_backprojection(self, alpha: np.ndarray, linear: np.ndarray, *,
                                     weighted: bool = False,
                                     curvature: bool = False) -> TransmittancePass:
        """The exact pass of the bundle model (see the module docstring)."""
        a, _, lin = self._check_pass(alpha, None, linear)
        k = self.samples
        rs_all = self.row_sums()[..., None]
        chans = a.shape[3]
        back = np.zeros((*self.layer_shape, chans), dtype=np.float64)
        curv = np.zeros_like(back) if curvature else None
        sq = 0.0
        inv = 1.0 / k**2
        for first, stop, proj in self.bands():
            e = proj.forward(a)
            np.negative(e, out=e)
            np.exp(e, out=e)  # e_k, per ray of the bundle
            d = _mean(e, k) - lin[first:stop]  # ē − L per view pixel (float64)
            sq += float(np.sum(d * d))
            if weighted:
                rs = rs_all[first:stop]
                w = np.divide(1.0, rs, out=np.zeros(rs.shape, dtype=np.float64), where=rs > 0)
                d *= w
            g = _spread((d * inv).astype(self.dtype), k)
            g *= e
            back += proj.adjoint(g)
            if curv is not None:
                fine_rs = proj.row_sums()[..., None]
                m = _mean(e * fine_rs, k)  # (1/K²) Σ_k e_k r_k per view pixel
                if weighted:
                    m *= w
                g = _spread((m * inv).astype(self.dtype), k)
                g *= e
                curv += proj.adjoint(g)
        return TransmittancePass(back.astype(self.dtype), sq,
                                 None if curv is None else curv.astype(self.dtype))


def pixel_average_projector(geometry: Geometry, display: Display, views: tuple[int, int],
                            resolution: tuple[int, int], samples: int,
                            interpolation: Interpolation = "nearest", kind: str = "matrix-free",
                            dtype: type = np.float32, refraction: str | None = None) -> Projector:
    """A projector whose view pixels are bundles of ``samples²`` stratified rays; ``samples=1``
    returns the plain projector of :func:`optimize.projector.make_projector`."""
    require_int_at_least("samples", samples, 1)
    if samples == 1:
        return make_projector(geometry, display, views, resolution, interpolation, kind, dtype,
                              refraction)
    s, t = resolution
    fine = make_projector(geometry, display, views, (s * samples, t * samples), interpolation,
                          kind, dtype, refraction)
    return PixelAverageProjector(fine, samples, ray_layout(geometry, display, views, resolution,
                                                           interpolation))
