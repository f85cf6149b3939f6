"""Several rays per view pixel: the solve models a view pixel as the average of a ray bundle.

A camera pixel averages the light of every ray over its footprint; the printed display shows
that average of *transmittances* (products along each ray), not the transmittance of the
average ray. :class:`PixelAverageProjector` holds one projector per sub-pixel point — the
``K²`` stratified N-rooks points of :func:`optimize.as_printed.sample_offsets`, each a light
field of the same rays shifted by its offset — and presents view pixels to the solvers:

* the **transmittance pass** (the ``transmittance`` solver) is exact for the bundle: every
  pixel's displayed value is ``ē = (1/K²) Σ_k exp(−P_k α)``; the pass returns
  ``Σ_k P_kᵀ[(ē − L) ⊙ e_k] / K²`` with the error ``Σ (ē − L)²``, and the Gauss–Newton
  majorizer ``Σ_k P_kᵀ[e_k ⊙ m] / K²`` with ``m = (1/K²) Σ_k e_k r_k`` (``r_k`` the row sums):
  ``(Σ_j c_j x_j)² ≤ (Σ_j c_j)(Σ_j c_j x_j²)`` for the pixel's non-negative derivative ``c``;
* the **linear operator** (forward, adjoint, the SART pass, log-domain solvers) is the mean
  of the bundle's rows, ``P̄ = (1/K²) Σ_k P_k``: the absorbance averaged over the footprint,
  the linearisation of the pixel average; the SART pass reports the pixel-average error.

With ``nearest`` weights and the exact refraction model this *is* the as-printed model of the
layers (:func:`optimize.as_printed.simulate_as_printed` with the same ``K``), so a solve with
it minimises what the print shows. A pass holds the bundle's transmittances for one band of
view rows (at most :data:`BAND_BYTES`), so memory grows with the band, not with ``K²``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import replace

import numpy as np

from optimize.as_printed import sample_geometries
from optimize.display import Display
from optimize.lightfield import Geometry
from optimize.projectors import PassResult, Projector, TransmittancePass, log_target, make_projector
from optimize.rays import Interpolation, ray_layout

#: Largest bundle of ray arrays (bytes) one band of view rows holds during a pass.
BAND_BYTES = 256 * 2**20


class PixelAverageProjector(Projector):
    """View pixels as bundles of rays, one projector per sub-pixel point (module docstring).

    Parameters
    ----------
    samples
        One projector per sub-pixel point, all of the same rays' shape; their mean is ``P̄``.
    layout
        The ray layout of the unshifted light field (shapes and tables of the base class).
    """

    def __init__(self, samples: Sequence[Projector], layout) -> None:
        if not samples:
            raise ValueError("a pixel-average projector needs at least one sample projector")
        super().__init__(layout, samples[0].dtype)
        shape = samples[0].ray_shape
        if shape != self.ray_shape or any(p.ray_shape != shape for p in samples):
            raise ValueError(f"sample projectors must all have the rays {self.ray_shape}")
        self.samples = list(samples)
        self.model = samples[0].model
        self._bands: list[tuple[int, int, list[Projector]]] | None = None

    @property
    def rays_per_pixel(self) -> int:
        """``K²``, the rays averaged per view pixel."""
        return len(self.samples)

    # ------------------------------------------------------------------ helpers
    def bands(self, channels: int = 3) -> list[tuple[int, int, list[Projector]]]:
        """``(first view row, stop, sample projectors of those rows)`` covering all rows."""
        if self._bands is None:
            u_count, v_count, s_count, t_count = self.ray_shape
            per_row = v_count * s_count * t_count * 4 * channels * (len(self.samples) + 2)
            rows = max(1, min(u_count, BAND_BYTES // max(1, per_row)))
            if rows >= u_count:
                self._bands = [(0, u_count, self.samples)]
            else:
                self._bands = []
                for a in range(0, u_count, rows):
                    sel = np.arange(a, min(u_count, a + rows))
                    self._bands.append((a, int(sel[-1]) + 1,
                                        [p.restrict_views(sel, None) for p in self.samples]))
        return self._bands

    def prepare(self, operations: Iterable[str] = ("forward", "adjoint", "fused")) -> None:
        """Every pass of the bundle runs its samples' forward and back projections."""
        self.samples[0].prepare(("forward", "adjoint"))

    # ------------------------------------------------------------------ the linear operator P̄
    def forward(self, alpha: np.ndarray) -> np.ndarray:
        a = self._check_layers(alpha)
        out = np.zeros((*self.ray_shape, a.shape[3]), dtype=np.float64)
        for p in self.samples:
            out += p.forward(a)
        return (out / len(self.samples)).astype(self.dtype)

    def adjoint(self, rays: np.ndarray) -> np.ndarray:
        r = self._check_rays(rays)
        scaled = r * self.dtype.type(1.0 / len(self.samples))
        out = np.zeros((*self.layer_shape, r.shape[4]), dtype=np.float64)
        for p in self.samples:
            out += p.adjoint(scaled)
        return out.astype(self.dtype)

    def emitted(self, alpha: np.ndarray) -> np.ndarray:
        """The pixel averages ``ē = (1/K²) Σ_k exp(−P_k alpha)`` (what the bundle shows)."""
        a = self._check_layers(alpha)
        out = np.zeros((*self.ray_shape, a.shape[3]), dtype=np.float64)
        for p in self.samples:
            out += p.emitted(a)
        return (out / len(self.samples)).astype(self.dtype)

    def row_sums(self) -> np.ndarray:
        if self._row_sums is None:
            acc = np.zeros(self.ray_shape, dtype=np.float64)
            for p in self.samples:
                acc += p.row_sums()
            self._row_sums = (acc / len(self.samples)).astype(self.dtype)
        return self._row_sums

    def column_sums(self) -> np.ndarray:
        if self._column_sums is None:
            acc = np.zeros(self.layer_shape, dtype=np.float64)
            for p in self.samples:
                acc += p.column_sums()
            self._column_sums = (acc / len(self.samples)).astype(self.dtype)
        return self._column_sums

    def missed_rays(self) -> int:
        """View pixels none of whose rays crosses a layer."""
        return int(np.count_nonzero(self.row_sums() == 0))

    def restrict_views(self, view_rows: np.ndarray | None,
                       view_cols: np.ndarray | None) -> PixelAverageProjector:
        samples = [p.restrict_views(view_rows, view_cols) for p in self.samples]
        layout = self.layout
        rows = layout.rows if view_rows is None else layout.rows.select(np.asarray(view_rows))
        cols = layout.cols if view_cols is None else layout.cols.select(np.asarray(view_cols))
        u_count, v_count = samples[0].ray_shape[:2]
        sub = replace(layout, views=(u_count, v_count), rows=rows, cols=cols)
        return PixelAverageProjector(samples, sub)

    # ------------------------------------------------------------------ passes
    def residual_backprojection(self, alpha: np.ndarray, target: np.ndarray | None,
                                linear: np.ndarray) -> PassResult:
        """SART pass on ``P̄``; ``squared_error`` is that of the pixel averages
        ``ē = mean exp(−P_k alpha)`` (what the bundle shows)."""
        a = self._check_layers(alpha)
        lin = np.asarray(linear)
        if target is None:
            target = log_target(lin, self.row_sums(), self.display.max_absorbance)
        k2 = len(self.samples)
        rs_all = self.row_sums()[..., None].astype(np.float64)
        back = np.zeros((*self.layer_shape, a.shape[3]), dtype=np.float64)
        sq = wres = 0.0
        for first, stop, projs in self.bands(a.shape[3]):
            q_bar: np.ndarray | float = 0.0
            e_bar: np.ndarray | float = 0.0
            for p in projs:
                q = p.forward(a).astype(np.float64)
                q_bar = q_bar + q
                e_bar = e_bar + np.exp(-q)
            q_bar, e_bar = q_bar / k2, e_bar / k2
            sq += float(np.sum((e_bar - lin[first:stop]) ** 2))
            rs = rs_all[first:stop]
            d = target[first:stop].astype(np.float64) - q_bar
            hit = rs > 0
            safe = np.where(hit, rs, 1.0)
            wres += float(np.sum(np.where(hit, d * d / safe, 0.0)))
            weighted = (np.where(hit, d / safe, 0.0) / k2).astype(self.dtype)
            for p in projs:
                back += p.adjoint(weighted)
        return PassResult(back.astype(self.dtype), sq, wres)

    def transmittance_backprojection(self, alpha: np.ndarray, linear: np.ndarray, *,
                                     weighted: bool = False,
                                     curvature: bool = False) -> TransmittancePass:
        """The exact pass of the bundle model (see the module docstring)."""
        a, _, lin = self._check_pass(alpha, None, linear)
        k2 = len(self.samples)
        chans = a.shape[3]
        back = np.zeros((*self.layer_shape, chans), dtype=np.float64)
        curv = np.zeros_like(back) if curvature else None
        sq = 0.0
        rs_all = self.row_sums()[..., None] if weighted else None
        for first, stop, projs in self.bands(chans):
            es = [p.emitted(a) for p in projs]  # e_k per sub-pixel point, projector dtype
            d = np.mean(es, axis=0, dtype=np.float64) - lin[first:stop]  # ē − L per view pixel
            sq += float(np.sum(d * d))
            w = None
            if rs_all is not None:
                rs = rs_all[first:stop]
                w = np.divide(1.0, rs, out=np.zeros(rs.shape, dtype=np.float64), where=rs > 0)
                d *= w
            d = (d / k2).astype(self.dtype)
            for p, e in zip(projs, es):
                back += p.adjoint(d * e)
            if curv is not None:
                ones = np.ones((*self.layer_shape, 1), dtype=self.dtype)
                m = np.zeros(d.shape, dtype=np.float64)
                for p, e in zip(projs, es):
                    m += e * p.forward(ones)  # e_k r_k
                m /= k2
                if w is not None:
                    m *= w
                m = (m / k2).astype(self.dtype)
                for p, e in zip(projs, es):
                    curv += p.adjoint(m * e)
        return TransmittancePass(back.astype(self.dtype), sq,
                                 None if curv is None else curv.astype(self.dtype))


def pixel_average_projector(geometry: Geometry, display: Display, views: tuple[int, int],
                            resolution: tuple[int, int], samples: int,
                            interpolation: Interpolation = "nearest", kind: str = "matrix-free",
                            dtype: type | np.dtype = np.float32, refraction: str | None = None) -> Projector:
    """A projector whose view pixels are bundles of ``samples²`` rays (the as-printed model's
    sub-pixel points); ``samples=1`` returns the plain projector of
    :func:`optimize.projectors.make_projector`."""
    if samples == 1:
        return make_projector(geometry, display, views, resolution, interpolation, kind,
                              dtype, refraction)
    subs = [make_projector(g, display, views, resolution, interpolation, kind,
                           dtype, refraction)
            for g in sample_geometries(geometry, display, resolution, samples)]
    return PixelAverageProjector(subs, ray_layout(geometry, display, views, resolution,
                                                  interpolation))
