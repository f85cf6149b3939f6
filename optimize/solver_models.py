"""Solver models of the display, and supersampled rays.

A solver works on a *model* of what the printed stack shows (:mod:`optimize.as_printed` is the
print itself: constant squares, exact refraction, a bundle of rays averaged per view pixel).
The log-linear models (``exp(−P α)``, :mod:`optimize.projector`) differ in the weights of
``P`` and in the rays it holds:

``nearest``
    one ray per view pixel, through its centre, reads the layer pixel it crosses;
``bilinear``
    one ray per view pixel, bilinear interpolation of the *absorbance* between pixel centres
    (what no print does, but smooth in the crossing position);
``box``
    one ray per view pixel whose weights are the overlaps of the pixel's footprint on each
    layer with the layer pixels (:func:`optimize.rays.axis_tables`);
``nearest`` with ``ray_samples = K``
    ``K × K`` stratified rays per view pixel (the rays the as-printed model traces), each
    solved against its pixel's value (the light field replicated, :func:`supersample`).

Two models are not log-linear: bilinear interpolation of the *transmittance*
(:mod:`optimize.transmittance_model`), and supersampled rays whose view pixel shows the *mean*
of its rays' transmittances (:class:`PixelMeanProjector`: the as-printed model itself, up to
the paraxial tables, for the ``transmittance`` solver).

This module holds the helpers of the supersampled model: the replicated target, the mean of a
pixel's rays, the per-view-pixel error of a supersampled solve (:class:`PixelHistory`).
"""

from __future__ import annotations

import math

import numpy as np

from optimize.metrics import psnr_from_mse
from optimize.projector import PassResult, Projector, TransmittancePass
from optimize.solvers.base import HistoryEntry, Step
from optimize.validation import require_int_at_least

#: Largest ``ray_samples`` accepted (``K²`` rays per view pixel: ``K²`` times the rays).
MAX_RAY_SAMPLES = 8


def check_ray_samples(k: int) -> int:
    """``k`` as an int if it is a valid ``ray_samples`` (1 … :data:`MAX_RAY_SAMPLES`)."""
    require_int_at_least("ray_samples", k, 1)
    if k > MAX_RAY_SAMPLES:
        raise ValueError(f"ray_samples must be at most {MAX_RAY_SAMPLES} ({MAX_RAY_SAMPLES}² "
                         f"rays per view pixel), got {k}")
    return int(k)


def supersample(light_field: np.ndarray, k: int) -> np.ndarray:
    """The light field ``(U, V, S, T, C)`` replicated ``k × k``: ``(U, V, S·k, T·k, C)``, every
    ray of a view pixel's bundle with that pixel's value (the target of a supersampled solve)."""
    k = check_ray_samples(k)
    lf = np.asarray(light_field)
    if lf.ndim != 5:
        raise ValueError(f"light field must have shape (U, V, S, T, C), got {lf.shape}")
    if k == 1:
        return lf
    return np.repeat(np.repeat(lf, k, axis=2), k, axis=3)


def pixel_mean(rays: np.ndarray, k: int) -> np.ndarray:
    """Mean over each view pixel's ``k × k`` rays: ``(…, S·k, T·k, C)`` → ``(…, S, T, C)``
    (float64 accumulation, returned in ``rays``' dtype)."""
    k = check_ray_samples(k)
    r = np.asarray(rays)
    if k == 1:
        return r
    *lead, sk, tk, chans = r.shape
    if sk % k or tk % k:
        raise ValueError(f"ray array of {sk}×{tk} px is not {k}× a view's resolution")
    shaped = r.reshape(*lead, sk // k, k, tk // k, k, chans)
    axes = (len(lead) + 1, len(lead) + 3)
    return shaped.mean(axis=axes, dtype=np.float64).astype(r.dtype)


def displayed_pixels(projector: Projector, alpha: np.ndarray, k: int,
                     view_rows: list[int] | None = None):
    """Yield ``(i, row)``: view row ``i`` as a view pixel shows it, ``(V, S, T, C)`` float32,
    the mean transmittance ``exp(−P α)`` of each pixel's ``k × k`` rays (one view row of rays
    at a time)."""
    u_count = projector.ray_shape[0]
    for i in (range(u_count) if view_rows is None else view_rows):
        q = projector.restrict_views(np.array([i]), None).forward(alpha)[0]
        np.negative(q, out=q)
        np.exp(q, out=q)
        yield i, pixel_mean(q, k)


def pixel_squared_error(projector: Projector, alpha: np.ndarray, light_field: np.ndarray,
                        k: int, restricted: list[Projector] | None = None) -> float:
    """``Σ (mean of a pixel's rays − L)²`` over the view pixels of ``light_field``
    ``(U, V, S, T, C)`` for a supersampled ``projector`` (``restricted``: its view rows,
    prebuilt)."""
    total = 0.0
    rows = restricted or [projector.restrict_views(np.array([i]), None)
                          for i in range(projector.ray_shape[0])]
    for i, proj in enumerate(rows):
        q = proj.forward(alpha)[0]
        np.negative(q, out=q)
        np.exp(q, out=q)
        d = pixel_mean(q, k).astype(np.float64) - light_field[i]
        total += float(np.vdot(d, d))
    return total


class PixelHistory:
    """A solver callback that measures the error of a supersampled solve *per view pixel*.

    The solver's own history is the error of every ray against the replicated target (what it
    minimises: ``Σ_rays (e − L_pixel)²`` = ``K² Σ_pixels (ē − L)²`` plus the spread of each
    pixel's rays). This callback evaluates, after every iteration, what a view pixel shows —
    the mean ``ē`` of its ``K × K`` rays — against the light field; it costs one forward
    projection per iteration (inside the solve's time) and chains to ``callback``.

    ``entries`` holds the per-pixel :class:`~optimize.solvers.base.HistoryEntry` list
    (iteration, the solver's seconds, RMSE, PSNR); :meth:`history` returns it.
    """

    def __init__(self, projector: Projector, light_field: np.ndarray, k: int,
                 callback=None) -> None:
        self.k = check_ray_samples(k)
        self.light_field = np.asarray(light_field)
        self.values = int(self.light_field.size)
        self.callback = callback
        self._rows = [projector.restrict_views(np.array([i]), None)
                      for i in range(projector.ray_shape[0])]
        self._projector = projector
        self.entries: list[HistoryEntry] = []

    def __call__(self, step: Step) -> object:
        sq = pixel_squared_error(self._projector, step.alpha, self.light_field, self.k,
                                 self._rows)
        mse = sq / self.values
        self.entries.append(HistoryEntry(step.iteration, step.seconds, math.sqrt(mse),
                                         psnr_from_mse(mse)))
        if self.callback is not None:
            return self.callback(Step(step.iteration, step.seconds, math.sqrt(mse),
                                      psnr_from_mse(mse), step.alpha))
        return None

    def history(self) -> list[HistoryEntry]:
        """The per-view-pixel history recorded so far."""
        return list(self.entries)


class PixelMeanProjector(Projector):
    """Supersampled rays whose view pixel shows the mean of its ``K × K`` rays' transmittance.

    Wraps the projector of the fine rays (``make_projector(..., ray_samples=K)``) and changes
    one thing: its transmittance pass (the ``transmittance`` solver's) minimises the error of
    each **view pixel**, ``g = ½ Σ_pixels (ē − L)²`` with ``ē`` the mean of the pixel's
    ``exp(−P α)``, instead of every ray's against the replicated target (which also charges the
    spread of a pixel's rays, a spread the print does show inside the pixel). That is the
    as-printed model (printed squares with nearest weights, stratified rays averaged per view
    pixel), with the refraction model of the wrapped projector. Everything else (forward,
    adjoint, sums, the log-domain pass of the warm start) is the wrapped projector's.

    The pass runs unfused: a forward projection, the pixel means in numpy, one adjoint (two
    with the curvature). ``∂g/∂α = −Pᵀ[(ē − L)_pixel ⊙ e / K²]``; the Gauss–Newton majorizer is
    ``Pᵀ[e / K² ⊙ (Σ_k e_k r_k / K²)_pixel]`` (``r`` the row sums). The squared error it reports
    is ``K² Σ_pixels (ē − L)²``, so that the problem's error (divided by the replicated light
    field's size) is the per-pixel error.
    """

    def __init__(self, inner: Projector, k: int) -> None:
        super().__init__(inner.layout, inner.dtype)
        self.inner = inner
        self.k = check_ray_samples(k)
        self.model = inner.model
        self._target: tuple[int, np.ndarray] | None = None

    def forward(self, alpha: np.ndarray) -> np.ndarray:
        return self.inner.forward(alpha)

    def adjoint(self, rays: np.ndarray) -> np.ndarray:
        return self.inner.adjoint(rays)

    def row_sums(self) -> np.ndarray:
        return self.inner.row_sums()

    def column_sums(self) -> np.ndarray:
        return self.inner.column_sums()

    def missed_rays(self) -> int:
        return self.inner.missed_rays()

    def restrict_views(self, view_rows, view_cols) -> Projector:
        return PixelMeanProjector(self.inner.restrict_views(view_rows, view_cols), self.k)

    def residual_backprojection(self, alpha: np.ndarray, target: np.ndarray | None,
                                linear: np.ndarray) -> PassResult:
        return self.inner.residual_backprojection(alpha, target, linear)

    def _pixel_target(self, linear: np.ndarray) -> np.ndarray:
        """The view pixels' values: the mean of the (replicated) light field's blocks, kept."""
        if self._target is None or self._target[0] != id(linear):
            self._target = (id(linear), pixel_mean(linear, self.k).astype(np.float64))
        return self._target[1]

    def transmittance_backprojection(self, alpha: np.ndarray, linear: np.ndarray, *,
                                     weighted: bool = False,
                                     curvature: bool = False) -> TransmittancePass:
        if weighted:
            raise ValueError("the pixel-mean model has no weighted transmittance pass")
        a = self._check_pass(alpha, None, linear)[0]
        k = self.k
        k2 = self.dtype.type(1.0 / (k * k))
        e = self.inner.forward(a)
        np.negative(e, out=e)
        np.exp(e, out=e)
        mean = pixel_mean(e, k).astype(np.float64)
        r = mean - self._pixel_target(linear)
        sq = float(np.vdot(r, r))
        d = supersample(r.astype(self.dtype), k) * e
        d *= k2
        back = self.inner.adjoint(d)
        curv = None
        if curvature:
            rs = self.inner.row_sums()[..., None]
            spread = pixel_mean(e * rs, k)  # Σ_k e_k r_k / K² per pixel
            d = supersample(spread, k) * e
            d *= k2
            curv = self.inner.adjoint(d)
        return TransmittancePass(back, sq * k * k, curv)
