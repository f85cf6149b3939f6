"""A light field opened without reading its pixels: views are read on demand, optionally a
spatial window at a time, with view selection, crop and downsampling applied lazily.

A *source* (one per format) knows the full grid and reads one block of views;
:class:`LazyLightField` holds a source plus a selection, and :meth:`LazyLightField.read_window`
reads a window of every selected view — all that tiling needs for light fields larger than
memory. :meth:`LazyLightField.materialise` reads everything into a :class:`LightField`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from optimize.formats.selection import AxisRange, Window, area_downsample, select_geometry
from optimize.lightfield import Geometry, LightField, geometry_from_dict
from optimize.validation import require_finite_array


class ViewSource(Protocol):
    """Reads views of one stored light field (linear float32, 1 or 3 channels)."""

    views: tuple[int, int]
    resolution: tuple[int, int]
    channels: int

    def read(self, u_idx: np.ndarray, v_idx: np.ndarray, rows: slice, cols: slice) -> np.ndarray:
        """``(len(u_idx), len(v_idx), h, w, C)`` float32 of source rows/cols."""
        ...


@dataclass(frozen=True)
class GeometryHint:
    """Geometry a format carries: fields of ``Geometry.to_dict`` (possibly partial) and where
    they came from (e.g. ``"parameters.cfg"``)."""

    values: dict
    source: str

    def complete(self) -> Geometry | None:
        """The geometry if every required field is present, else ``None``."""
        try:
            return geometry_from_dict(self.values)
        except (KeyError, TypeError, ValueError):
            return None


@dataclass(frozen=True)
class LazyLightField:
    """A light field on disk plus a selection of it; nothing is read until asked.

    Attributes
    ----------
    source
        The format's reader of the full grid.
    name
        File or folder, for messages.
    format
        Detected format name (``folder``, ``stanford``, ``hci``, ``quilt``, ``array``).
    hint
        Geometry the format carries for the *full* grid, or ``None``.
    details
        Format facts for ``layered3d info`` (bit depth, files, …).
    warnings
        Problems found while opening that do not stop loading.
    exposure_ev
        Exposure change in stops applied to every value read (linear light times
        ``2**exposure_ev``, clipped at 1): brightens a dark capture (:meth:`with_exposure`).
    """

    source: ViewSource
    name: str
    format: str
    hint: GeometryHint | None = None
    details: dict = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    u_idx: np.ndarray | None = None
    v_idx: np.ndarray | None = None
    window: Window | None = None
    exposure_ev: float = 0.0

    def __post_init__(self) -> None:
        u, v = self.source.views
        s, t = self.source.resolution
        if self.u_idx is None:
            object.__setattr__(self, "u_idx", np.arange(u))
        if self.v_idx is None:
            object.__setattr__(self, "v_idx", np.arange(v))
        if self.window is None:
            object.__setattr__(self, "window", Window(0, s, 0, t, 1))

    # -- resolved selection (set by __post_init__) -------------------------------------
    @property
    def _u(self) -> np.ndarray:
        if self.u_idx is None:
            raise RuntimeError("LazyLightField.u_idx is unset: not constructed normally")
        return self.u_idx

    @property
    def _v(self) -> np.ndarray:
        if self.v_idx is None:
            raise RuntimeError("LazyLightField.v_idx is unset: not constructed normally")
        return self.v_idx

    @property
    def _window(self) -> Window:
        if self.window is None:
            raise RuntimeError("LazyLightField.window is unset: not constructed normally")
        return self.window

    # -- shape ---------------------------------------------------------------------------
    @property
    def full_views(self) -> tuple[int, int]:
        """Views of the stored light field, before selection."""
        return self.source.views

    @property
    def full_resolution(self) -> tuple[int, int]:
        """Resolution of the stored light field, before crop and downsampling."""
        return self.source.resolution

    @property
    def views(self) -> tuple[int, int]:
        """Selected ``(U, V)``."""
        return len(self._u), len(self._v)

    @property
    def resolution(self) -> tuple[int, int]:
        """Selected ``(S, T)``."""
        return self._window.shape

    @property
    def channels(self) -> int:
        """1 or 3."""
        return self.source.channels

    @property
    def nbytes(self) -> int:
        """Bytes of the selection as float32."""
        return int(np.prod(self.views) * np.prod(self.resolution) * self.channels * 4)

    @property
    def is_selected(self) -> bool:
        """Whether a selection (views, crop or downsampling) is applied."""
        return (self.views != self.full_views or self._window.factor != 1
                or self.resolution != self.full_resolution)

    # -- selection -----------------------------------------------------------------------
    def select(self, u: AxisRange | None = None, v: AxisRange | None = None,
               crop: tuple[int, int, int, int] | None = None,
               downsample: int = 1) -> LazyLightField:
        """A new lazy light field with views, a crop ``(y0, y1, x0, x1)`` and downsampling.

        Indices and crop refer to the current selection (so selections compose). The crop's
        end is trimmed to a multiple of ``downsample``.
        """
        u_idx = self._u if u is None else self._u[u.indices(self.views[0], "view row")]
        v_idx = self._v if v is None else self._v[v.indices(self.views[1], "view column")]
        if (isinstance(downsample, bool) or not isinstance(downsample, int | np.integer)
                or downsample < 1):
            raise ValueError(f"downsample factor must be an integer >= 1, got {downsample!r}")
        s, t = self.resolution
        w, f = self._window, self._window.factor
        y0, y1, x0, x1 = crop if crop is not None else (0, s, 0, t)
        if not (0 <= y0 < y1 <= s and 0 <= x0 < x1 <= t):
            raise ValueError(f"{self.name}: crop rows {y0}:{y1}, columns {x0}:{x1} must lie inside "
                             f"the {s}×{t} px image and be non-empty")
        k = int(downsample)
        if (y1 - y0) < k or (x1 - x0) < k:
            raise ValueError(f"{self.name}: downsampling by {k} leaves no pixel of the "
                             f"{y1 - y0}×{x1 - x0} px image")
        y1, x1 = y0 + (y1 - y0) // k * k, x0 + (x1 - x0) // k * k
        new = Window(w.y0 + y0 * f, w.y0 + y1 * f, w.x0 + x0 * f, w.x0 + x1 * f, f * k)
        return replace(self, u_idx=u_idx, v_idx=v_idx, window=new)

    def take_views(self, rows: ArrayLike, cols: ArrayLike) -> LazyLightField:
        """The view rows ``rows`` and columns ``cols`` (indices into the current selection)."""
        return replace(self, u_idx=self._u[np.asarray(rows, dtype=int)],
                       v_idx=self._v[np.asarray(cols, dtype=int)])

    def geometry(self, full: Geometry | None = None) -> Geometry | None:
        """Geometry of the selection, from ``full`` (of the stored grid) or the format's hint."""
        if full is None:
            full = self.hint.complete() if self.hint is not None else None
        if full is None:
            return None
        return select_geometry(full, self.full_views, self.full_resolution, self._u,
                               self._v, self._window)

    # -- reading -------------------------------------------------------------------------
    def read_window(self, rows: tuple[int, int] | slice | None = None,
                    cols: tuple[int, int] | slice | None = None,
                    views: tuple[ArrayLike, ArrayLike] | None = None) -> np.ndarray:
        """Read rows × cols (of the selection's pixels) of every selected view.

        Returns float32 ``(U, V, h, w, C)`` linear values in [0, 1]; only that window of each
        view is held in memory (plus one decoded view for compressed image files).
        ``views`` optionally restricts to ``(row indices, column indices)`` of the selection.
        """
        s, t = self.resolution
        r0, r1 = _bounds(rows, s, "rows")
        c0, c1 = _bounds(cols, t, "cols")
        w = self._window
        f = w.factor
        src_rows = slice(w.y0 + r0 * f, w.y0 + r1 * f)
        src_cols = slice(w.x0 + c0 * f, w.x0 + c1 * f)
        u_idx, v_idx = self._u, self._v
        if views is not None:
            u_idx, v_idx = u_idx[np.asarray(views[0])], v_idx[np.asarray(views[1])]
        if f == 1:
            out = self.source.read(u_idx, v_idx, src_rows, src_cols)
        else:  # downsample view row by view row, so at most one row of full-size views is held
            out = np.empty((len(u_idx), len(v_idx), r1 - r0, c1 - c0, self.channels), np.float32)
            for n, i in enumerate(u_idx):
                row = self.source.read(np.array([i]), v_idx, src_rows, src_cols)[0]
                out[n] = area_downsample(row, f)
        if self.exposure_ev:
            np.multiply(out, np.float32(2.0 ** self.exposure_ev), out=out)
            np.minimum(out, 1.0, out=out)
        return _checked(out, self.name)

    def with_exposure(self, ev: float) -> LazyLightField:
        """The same light field with its exposure changed by ``ev`` stops (linear light, values
        clipped at 1); ``ValueError`` if ``ev`` is not finite or beyond ±16 stops."""
        if not (math.isfinite(ev) and abs(ev) <= 16):
            raise ValueError(f"exposure must be a finite number of stops in -16..16, got {ev!r}")
        return replace(self, exposure_ev=float(ev))

    def iter_views(self) -> Iterator[tuple[int, int, np.ndarray]]:
        """Yield ``(i, j, view)`` for every selected view, one view row in memory at a time
        (one read per view row: a quilt or a grid image is decoded once per row, not per view);
        views the dataset lacks are skipped."""
        missing = set(getattr(self.source, "missing", ()))
        for i in range(self.views[0]):
            # a dataset's missing views (see ImageGridSource) are skipped
            columns = np.array([j for j in range(self.views[1])
                                if (int(self._u[i]), int(self._v[j])) not in missing], dtype=int)
            if not len(columns):
                continue
            row = self.read_window(views=(np.array([i]), columns))[0]
            for n, j in enumerate(columns):
                yield i, int(j), row[n]

    def materialise(self, geometry: Geometry | None = None) -> LightField:
        """Read the whole selection into a :class:`LightField`.

        ``geometry`` describes the *stored* grid (it is adapted to the selection); ``None``
        takes the format's own. Raises ``ValueError`` if neither is available.
        """
        geo = self.geometry(geometry)
        if geo is None:
            raise ValueError(f"{self.name}: the {self.format} format carries no (complete) "
                             "geometry; give the projection and its parameters")
        return LightField(self.read_window(), geo, name=self.name)


def _bounds(sel: tuple[int, int] | slice | None, n: int, what: str) -> tuple[int, int]:
    if sel is None:
        return 0, n
    if isinstance(sel, slice):
        if sel.step not in (None, 1):
            raise ValueError(f"{what} window must be contiguous (step 1)")
        a, b, _ = sel.indices(n)
    else:
        a, b = int(sel[0]), int(sel[1])
    if not 0 <= a < b <= n:
        raise ValueError(f"{what} window {a}:{b} must be non-empty and lie inside 0:{n}")
    return a, b


def _checked(out: np.ndarray, name: str) -> np.ndarray:
    require_finite_array(name, out)
    lo, hi = float(out.min()), float(out.max())
    if lo < -1e-3 or hi > 1 + 1e-3:
        raise ValueError(f"{name}: values must lie in [0, 1], found range [{lo}, {hi}]")
    if lo < 0 or hi > 1:
        np.clip(out, 0.0, 1.0, out=out)
    return out
