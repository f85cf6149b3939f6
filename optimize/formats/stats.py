"""Statistics of a light field for ``layered3d info``, read one view at a time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from optimize.formats.lazy import LazyLightField


@dataclass(frozen=True)
class LightFieldStats:
    """Value statistics over all selected views (linear values)."""

    minimum: float
    maximum: float
    mean: float
    min_positive: float | None
    saturated_fraction: float
    dark_fraction: float
    view_means: np.ndarray

    @property
    def dynamic_range_stops(self) -> float | None:
        """log2(max / smallest positive value), ``None`` if nothing is positive."""
        if self.min_positive is None or self.maximum <= 0:
            return None
        return float(np.log2(self.maximum / self.min_positive))


def light_field_stats(lf: LazyLightField, dark_below: float = 0.01,
                      saturated_at: float = 1.0 - 1e-6) -> LightFieldStats:
    """Min, max, mean, smallest positive value, fractions of saturated pixels (any channel at
    ``saturated_at`` or above) and of pixels darker than ``dark_below`` (they will hit the
    minimum transmission), and every view's mean — holding one view in memory at a time."""
    lo, hi, total, count = np.inf, -np.inf, 0.0, 0
    min_pos = np.inf
    sat = dark = pixels = 0
    means = np.empty(lf.views)
    for i, j, view in lf.iter_views():
        lo, hi = min(lo, float(view.min())), max(hi, float(view.max()))
        pos = view[view > 0]
        if pos.size:
            min_pos = min(min_pos, float(pos.min()))
        s = float(view.sum(dtype=np.float64))
        total, count = total + s, count + view.size
        means[i, j] = s / view.size
        sat += int(np.count_nonzero((view >= saturated_at).any(axis=2)))
        dark += int(np.count_nonzero((view < dark_below).all(axis=2)))
        pixels += view.shape[0] * view.shape[1]
    return LightFieldStats(lo, hi, total / count, None if np.isinf(min_pos) else min_pos,
                           sat / pixels, dark / pixels, means)


def exposure_outliers(view_means: np.ndarray,
                      tolerance: float = 0.1) -> list[tuple[int, int, float]]:
    """Views whose mean differs from the median view mean by more than ``tolerance`` (relative):
    ``(i, j, ratio)``; a sign of views taken with different exposure."""
    med = float(np.median(view_means))
    if med <= 0:
        return []
    ratio = view_means / med
    bad = np.argwhere(np.abs(ratio - 1) > tolerance)
    return [(int(i), int(j), float(ratio[i, j])) for i, j in bad]
