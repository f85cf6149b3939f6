"""Loading light fields: the single entry point :func:`load_light_field`, which detects the
format (image folder, Stanford archive, HCI benchmark, Looking Glass quilt, ``.npy/.npz``),
applies a selection lazily and returns a :class:`~optimize.lightfield.LightField`.

Files are data, never code: arrays load with ``allow_pickle=False``. Every problem raises
``ValueError`` (or ``FileNotFoundError``) naming the file and what is wrong. The formats
themselves live in :mod:`optimize.formats`; :func:`optimize.formats.open_light_field` opens one
without reading its pixels.
"""

from __future__ import annotations

import os
from pathlib import Path

from optimize.formats import AxisRange, open_light_field
from optimize.formats.arrays import open_array
from optimize.formats.folder import open_folder
from optimize.formats.imagefile import IMAGE_SUFFIXES, read_image
from optimize.lightfield import Geometry, LightField

__all__ = ["IMAGE_SUFFIXES", "load_array", "load_image_folder", "load_light_field", "read_image"]


def load_image_folder(folder: str | os.PathLike, grid: tuple[int, int], geometry: Geometry,
                      linear: bool = False) -> LightField:
    """Load a folder of views, sorted by file name, row-major into a ``grid = (U, V)``."""
    path = Path(folder)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such folder")
    return open_folder(path, grid, linear).materialise(geometry)


def load_array(file: str | os.PathLike, geometry: Geometry | None = None) -> LightField:
    """Load ``.npy`` or ``.npz`` holding a ``(U, V, S, T[, C])`` array with values in [0, 1]."""
    return open_array(Path(file)).materialise(geometry)


def load_light_field(source: str | os.PathLike, geometry: Geometry | None = None,
                     grid: tuple[int, int] | None = None, linear: bool = False, *,
                     invert_u: bool = False, invert_v: bool = False, transpose: bool = False,
                     angular: tuple[AxisRange | None, AxisRange | None] = (None, None),
                     crop: tuple[int, int, int, int] | None = None, downsample: int = 1,
                     format: str = "auto") -> LightField:
    """Load ``source`` in whatever supported format it is, select part of it, read it.

    Parameters
    ----------
    geometry
        Geometry of the *stored* light field (adapted to the selection); ``None`` uses the
        geometry the format carries (HCI ``parameters.cfg``, an array's JSON sidecar) and
        raises ``ValueError`` if it carries none.
    grid
        ``(U, V)`` for a generic image folder; checked against the views of other formats.
    angular, crop, downsample
        Views ``From:Step:To`` per angular axis, crop ``(y0, y1, x0, x1)`` in source pixels,
        integer area-averaging factor (see :mod:`optimize.formats.selection`).
    """
    lazy = open_light_field(source, grid, linear, invert_u=invert_u, invert_v=invert_v,
                            transpose=transpose, format=format)
    lazy = lazy.select(angular[0], angular[1], crop, downsample)
    return lazy.materialise(geometry)
