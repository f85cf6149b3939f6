"""Light fields larger than memory: read from disk a window or a view at a time, never whole.

A :class:`StreamedLightField` is a lazily opened light field (:class:`~optimize.formats.lazy.
LazyLightField`: a ``.npy`` read by positioned file reads, an image folder, …) bound to its
geometry. It has the shape of a :class:`~optimize.lightfield.LightField` (``views``,
``resolution``, ``channels``, ``nbytes``, ``geometry``) but no ``data``: tiles read the window
their rays need (:meth:`StreamedLightField.read_window`, a picklable window reader, so workers
of a process pool or a dask cluster read their own), and the output stage reads the views it
compares with (:meth:`StreamedLightField.views_block`). Values are checked (finite, in
[0, 1]) as each window is read.

:func:`window_reader`, :func:`views_block` and :func:`iter_views` serve both kinds, so code
that takes either needs no ``isinstance``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np

from optimize.formats.lazy import LazyLightField
from optimize.formats.selection import area_downsample
from optimize.lightfield import Geometry, LightField
from optimize.windows import ArrayWindow, WindowReader


@dataclass(frozen=True)
class StreamedLightField:
    """A light field on disk with its geometry, read a window at a time.

    Attributes
    ----------
    source
        The lazily opened light field (its selection, crop, downsampling and exposure apply).
    geometry
        The geometry of the selection.
    name
        For messages (default: the source's).
    """

    source: LazyLightField
    geometry: Geometry
    name: str = ""

    in_memory = False

    def __post_init__(self) -> None:
        if not self.name:
            object.__setattr__(self, "name", self.source.name)

    views = property(lambda self: self.source.views, doc="Angular resolution ``(U, V)``.")
    resolution = property(lambda self: self.source.resolution,
                          doc="Spatial resolution ``(S, T)``.")
    channels = property(lambda self: self.source.channels, doc="1 or 3.")
    nbytes = property(lambda self: self.source.nbytes,
                      doc="Bytes the light field would take in memory (float32).")

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        """``(U, V, S, T, C)``."""
        return (*self.views, *self.resolution, self.channels)

    def read_window(self, rows: slice, cols: slice) -> np.ndarray:
        """Image rows ``rows`` × columns ``cols`` of every view, float32 ``(U, V, h, w, C)``."""
        return self.source.read_window(rows, cols)

    def views_block(self, row: int, cols: Sequence[int]) -> np.ndarray:
        """The views ``(row, j)`` for ``j`` in ``cols``, float32 ``(len(cols), S, T, C)``."""
        return self.source.read_window(views=(np.array([row]), np.asarray(cols, dtype=int)))[0]

    def select_views(self, rows: Sequence[int], cols: Sequence[int], geometry: Geometry,
                     ) -> StreamedLightField:
        """The view rows ``rows`` and columns ``cols`` (indices of this selection), whose
        geometry is ``geometry``."""
        return replace(self, source=self.source.take_views(rows, cols), geometry=geometry)

    def with_geometry(self, geometry: Geometry) -> StreamedLightField:
        """The same views with another geometry (e.g. the baseline scaled)."""
        return replace(self, geometry=geometry)

    def downsampled(self, max_size: int) -> LightField:
        """An in-memory copy whose views are area-averaged to at most ``max_size`` pixels
        per side (read view row by view row): for analyses that need every view but not
        every pixel (depth estimation). The geometry is unchanged (the image plane keeps its
        size; its pixels grow)."""
        s, t = self.resolution
        k = max(1, math.ceil(max(s, t) / max(1, int(max_size))))
        u, v = self.views
        out = np.empty((u, v, s // k, t // k, self.channels), np.float32)
        for i in range(u):
            out[i] = area_downsample(self.views_block(i, range(v))[:, :s // k * k, :t // k * k], k)
        return LightField(out, self.geometry, name=self.name)


#: A light field held in memory or streamed from disk.
AnyLightField = LightField | StreamedLightField


class ChannelWindow:
    """A window reader returning the first ``channels`` channels of another (picklable if
    ``reader`` is)."""

    def __init__(self, reader: WindowReader, channels: int) -> None:
        self.reader = reader
        self.channels = int(channels)
        self.in_memory = bool(getattr(reader, "in_memory", False))

    def __call__(self, rows: slice, cols: slice) -> np.ndarray:
        w = self.reader(rows, cols)
        return w if w.shape[4] == self.channels else np.ascontiguousarray(w[..., :self.channels])


def window_reader(lf: AnyLightField, channels: int | None = None) -> WindowReader:
    """A window reader of ``lf`` (:mod:`optimize.windows`), of its first ``channels`` channels
    if given: the array's windows, or reads from the file."""
    if isinstance(lf, LightField):
        data = lf.data if channels in (None, lf.channels) else lf.data[..., :channels]
        return ArrayWindow(data)
    reader: WindowReader = lf.read_window
    return reader if channels in (None, lf.channels) else ChannelWindow(reader, int(channels or 1))


def views_block(lf: AnyLightField, row: int, cols: Sequence[int]) -> np.ndarray:
    """Views ``(row, j)``, ``j`` in ``cols``, of either kind: ``(len(cols), S, T, C)`` float32
    (for an in-memory light field a view of its array, no copy when ``cols`` is a range)."""
    if isinstance(lf, LightField):
        c = list(cols)
        if c and c == list(range(c[0], c[-1] + 1)):
            return lf.data[row, c[0]:c[-1] + 1]
        return lf.data[row, c]
    return lf.views_block(row, cols)


def iter_views(lf: AnyLightField) -> Iterator[np.ndarray]:
    """Every view ``(S, T, C)``, row-major, one in memory at a time (streamed: one read each)."""
    u, v = lf.views
    for i in range(u):
        for j in range(v):
            yield views_block(lf, i, [j])[0]


def rebind(lf: AnyLightField, geometry: Geometry,
           views: tuple[Sequence[int], Sequence[int]] | None = None) -> AnyLightField:
    """``lf`` with ``geometry`` and, if given, only the view rows and columns ``views``
    (an in-memory light field is copied and checked again; a streamed one stays on disk)."""
    if isinstance(lf, LightField):
        data = lf.data if views is None else lf.data[np.ix_(list(views[0]), list(views[1]))]
        return LightField(data, geometry, name=lf.name)
    return lf.with_geometry(geometry) if views is None else lf.select_views(*views, geometry)
