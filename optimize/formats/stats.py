"""Statistics of a light field for ``layered3d info``, read one view at a time."""

from __future__ import annotations

import math
from collections.abc import Iterable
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
    bright_value: float = 1.0

    def suggested_exposure(self, dark_below: float) -> float | None:
        """Stops to brighten a dark capture by (:func:`suggest_exposure`), or ``None``."""
        return suggest_exposure(self.dark_fraction, self.bright_value, dark_below)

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
    minimum transmission), every view's mean and the :data:`BRIGHT_QUANTILE` of the pixels'
    brightest channel (``bright_value``) — holding one view in memory at a time."""
    lo, hi, total, count = np.inf, -np.inf, 0.0, 0
    min_pos = np.inf
    sat = dark = pixels = 0
    means = np.empty(lf.views)
    histogram = np.zeros(_BINS, dtype=np.int64)
    for i, j, view in lf.iter_views():
        brightest = brightest_channel(view)
        histogram += np.bincount(_bins(brightest).ravel(), minlength=_BINS)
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
                           sat / pixels, dark / pixels, means,
                           _quantile(histogram, BRIGHT_QUANTILE))


#: The quantile of the pixels' brightest channel that an exposure suggestion puts at
#: :data:`BRIGHT_TARGET` (a few specular highlights may then clip).
BRIGHT_QUANTILE = 0.995
BRIGHT_TARGET = 0.9
#: A capture is called dark when more than this fraction of its pixels lies below the
#: minimum transmission (the display shows them all alike, at its darkest).
DARK_FRACTION = 0.05
#: Brightness histogram: 1/64-stop bins from 2^-16 up to 1 (bin 0 holds everything darker).
_STOPS, _PER_STOP = 16, 64
_BINS = _STOPS * _PER_STOP + 1


def brightest_channel(view: np.ndarray) -> np.ndarray:
    """Each pixel's largest channel of a view ``(S, T, C)``: ``view.max(axis=2)``, computed
    channel by channel (a reduction over a short last axis is about 30× slower: 28 ms
    against 1 ms for a 512² RGB view)."""
    out = np.array(view[..., 0])
    for c in range(1, view.shape[2]):
        np.maximum(out, view[..., c], out=out)
    return out


def _bins(brightest: np.ndarray) -> np.ndarray:
    """Histogram bin of each value (log2 spaced, see :data:`_BINS`)."""
    with np.errstate(divide="ignore"):
        stops = np.log2(np.maximum(brightest, 2.0 ** -_STOPS))
    return np.clip(((stops + _STOPS) * _PER_STOP).astype(np.int64), 0, _BINS - 1)


def _quantile(histogram: np.ndarray, q: float) -> float:
    """The value at quantile ``q`` of a :func:`_bins` histogram (upper edge of its bin)."""
    cumulative = np.cumsum(histogram)
    k = int(np.searchsorted(cumulative, q * cumulative[-1]))
    return min(1.0, 2.0 ** ((k + 1) / _PER_STOP - _STOPS))


def suggest_exposure(dark_fraction: float, bright_value: float,
                     dark_below: float) -> float | None:
    """Stops (``--exposure EV``, linear light) that bring a dark capture's
    :data:`BRIGHT_QUANTILE` up to :data:`BRIGHT_TARGET`: when more than
    :data:`DARK_FRACTION` of the pixels are darker than ``dark_below`` and the gain is at
    least half a stop; else ``None``. Rounded to 0.1 stop."""
    if dark_fraction <= DARK_FRACTION or bright_value <= 0 or dark_below <= 0:
        return None
    ev = round(math.log2(BRIGHT_TARGET / bright_value), 1)
    return ev if ev >= 0.5 else None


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


def dark_capture_warning(data: np.ndarray | Iterable[np.ndarray], dark_below: float) -> str | None:
    """A warning with the suggested ``--exposure`` when the light field (an array
    ``(U, V, S, T, C)``, or its views ``(S, T, C)`` one by one) is a dark capture
    (:func:`suggest_exposure`), else ``None``; one view at a time."""
    dark = pixels = 0
    histogram = np.zeros(_BINS, dtype=np.int64)
    views = (view for row in data for view in row) if isinstance(data, np.ndarray) else data
    for view in views:
        brightest = brightest_channel(view)
        dark += int(np.count_nonzero(brightest < dark_below))
        pixels += brightest.size
        histogram += np.bincount(_bins(brightest).ravel(), minlength=_BINS)
    ev = suggest_exposure(dark / pixels, _quantile(histogram, BRIGHT_QUANTILE), dark_below)
    if ev is None:
        return None
    return (f"a dark capture: {dark / pixels:.0%} of the pixels are darker than the minimum "
            f"transmission {dark_below:g} (the display shows them all at its darkest); "
            f"--exposure {ev:+.1f} (stops, linear light) puts the brightest 0.5 % at "
            f"{BRIGHT_TARGET:g}")
