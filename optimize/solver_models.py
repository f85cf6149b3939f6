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

One model is not log-linear: bilinear interpolation of the *transmittance*
(:mod:`optimize.transmittance_model`).

This module holds the helpers of the supersampled model: the replicated target, the mean of a
pixel's rays, the per-view-pixel error of a supersampled solve (:class:`PixelHistory`).
"""

from __future__ import annotations

import math

import numpy as np

from optimize.metrics import psnr_from_mse
from optimize.projector import Projector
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
