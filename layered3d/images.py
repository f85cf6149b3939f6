"""Writing images: sRGB previews, 16-bit layer masks, colour-mapped error maps (all atomic)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from layered3d import colormaps
from optimize.atomic import atomic_path
from optimize.colour import to_uint8_srgb, to_uint16_linear

# OpenCV (PNG encoding) is imported where it is used: ``--help`` and the commands that write
# no image start without it.

#: Error maps are colour-mapped over [0, ERROR_MAP_MAX] RMSE (same scale for every view).
ERROR_MAP_MAX = 0.25
#: zlib level of the PNGs that hold data (the 16-bit layer masks).
PNG_COMPRESSION = 3
#: zlib level of the pictures (views, error maps, previews): 1.6× faster to write than level
#: 3 for 10 % more bytes (a 512² view: 25 against 41 ms); every pixel stays exact.
PREVIEW_COMPRESSION = 1


def _opencv_order(pixels: np.ndarray) -> np.ndarray:
    img = pixels[..., 0] if pixels.ndim == 3 and pixels.shape[2] == 1 else pixels
    if img.ndim == 3:
        img = np.ascontiguousarray(img[..., ::-1])  # OpenCV writes BGR
    return img


def write_png(path: str | os.PathLike, pixels: np.ndarray,
              compression: int = PNG_COMPRESSION) -> None:
    """Write an ``(H, W)``, ``(H, W, 1)`` or ``(H, W, 3)`` RGB uint8/uint16 array as PNG,
    atomically, at zlib level ``compression``."""
    import cv2

    img = _opencv_order(pixels)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img, [cv2.IMWRITE_PNG_COMPRESSION, int(compression)]):
            raise OSError(f"{path}: could not write PNG")


def srgb_png_bytes(linear: np.ndarray) -> bytes:
    """A linear ``(H, W, C)`` image in [0, 1] as the bytes of an 8-bit sRGB PNG."""
    import cv2

    ok, data = cv2.imencode(".png", _opencv_order(to_uint8_srgb(linear)),
                            [cv2.IMWRITE_PNG_COMPRESSION, PREVIEW_COMPRESSION])
    if not ok:
        raise OSError("could not encode a PNG")
    return data.tobytes()


def write_srgb_png(path: str | os.PathLike, linear: np.ndarray) -> None:
    """Write a linear ``(H, W, C)`` image in [0, 1] as an 8-bit sRGB PNG (a picture:
    :data:`PREVIEW_COMPRESSION`)."""
    write_png(path, to_uint8_srgb(linear), PREVIEW_COMPRESSION)


def write_layer_png(path: str | os.PathLike, transmittance: np.ndarray) -> None:
    """Write a layer's transmittance ``(H, W, C)`` as a 16-bit PNG of *linear* values."""
    write_png(path, to_uint16_linear(transmittance))


def error_colours(err: np.ndarray, vmax: float = ERROR_MAP_MAX) -> np.ndarray:
    """Colour-map an ``(H, W)`` error map to uint8 RGB (matplotlib's *inferno*,
    :mod:`layered3d.colormaps`)."""
    return colormaps.apply("inferno", np.clip(err / vmax, 0.0, 1.0))


def write_error_png(path: str | os.PathLike, err: np.ndarray, vmax: float = ERROR_MAP_MAX) -> None:
    """Write an error map as a colour-mapped PNG (a picture: :data:`PREVIEW_COMPRESSION`)."""
    write_png(path, error_colours(err, vmax), PREVIEW_COMPRESSION)


#: Threads that encode PNGs at once (:func:`write_many`; the output stage's pool).
WRITE_THREADS = 4


def write_many(jobs: list[tuple], workers: int = WRITE_THREADS) -> None:
    """Run ``(function, *args)`` image writes on a thread pool (PNG encoding releases the GIL)."""
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for f in [pool.submit(fn, *args) for fn, *args in jobs]:
            f.result()


def view_name(i: int, j: int) -> str:
    """File stem of view ``(i, j)``: row then column, from the top left."""
    return f"r{i:02d}_c{j:02d}"


def ensure_dir(path: str | os.PathLike) -> Path:
    """Create ``path`` (and parents) if needed; error clearly if it is a file."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise NotADirectoryError(f"{p}: exists and is not a folder")
    p.mkdir(parents=True, exist_ok=True)
    return p


#: Longest side of a parallax animation frame (larger views are shrunk by area averaging).
PARALLAX_MAX_SIDE = 512
#: Milliseconds per frame of a parallax animation.
PARALLAX_FRAME_MS = 110


def parallax_path(views: tuple[int, int]) -> list[tuple[int, int]]:
    """Views a viewer passes moving across the display: along the centre view row and back,
    then down the centre view column and back (where the grid has more than one)."""
    u, v = views
    path: list[tuple[int, int]] = []
    for line in ([(u // 2, j) for j in range(v)], [(i, v // 2) for i in range(u)]):
        if len(line) > 1:
            path += line + line[-2:0:-1]
    return path


def parallax_frame(pixels: np.ndarray) -> np.ndarray:
    """A view's 8-bit sRGB pixels ``(H, W[, C])`` as a parallax animation frame: RGB, shrunk
    by area averaging to :data:`PARALLAX_MAX_SIDE` where larger."""
    img = pixels[..., 0] if pixels.ndim == 3 and pixels.shape[2] == 1 else pixels
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    scale = PARALLAX_MAX_SIDE / max(img.shape[:2])
    if scale < 1:
        import cv2

        size = (max(1, round(img.shape[1] * scale)), max(1, round(img.shape[0] * scale)))
        img = cv2.resize(np.ascontiguousarray(img), size, interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img)


def write_parallax(path: str | os.PathLike, frames: Mapping[tuple[int, int], np.ndarray],
                   views: tuple[int, int]) -> Path | None:
    """Write an animated PNG (APNG, every browser shows it) of the views along
    :func:`parallax_path`, ``frames[(i, j)]`` each (:func:`parallax_frame`); ``None`` (nothing
    written) for one view.

    A preview: written with fast compression (:data:`PREVIEW_COMPRESSION`; every frame stays
    exact).

    Raises
    ------
    KeyError
        If ``frames`` lacks a view of the path.
    """
    from PIL import Image

    order = parallax_path(views)
    if not order:
        return None
    missing = [ij for ij in order if ij not in frames]
    if missing:
        raise KeyError(f"parallax animation: no frame for the views {missing[:3]}")
    images = [Image.fromarray(frames[ij]) for ij in order]
    with atomic_path(path) as tmp:
        images[0].save(tmp, format="PNG", save_all=True, append_images=images[1:],
                       duration=PARALLAX_FRAME_MS, loop=0, compress_level=PREVIEW_COMPRESSION)
    return Path(path)


def write_colour_bar(path: str | os.PathLike, vmax: float = ERROR_MAP_MAX,
                     label: str = "per-pixel RMSE over channels (linear light)") -> None:
    """Write the error maps' colour scale (:func:`error_colours`: *inferno* over 0–``vmax``) as
    a small horizontal bar with ticks, for reports (:mod:`layered3d.rasterplot`)."""
    from layered3d.rasterplot import plot_colour_bar

    plot_colour_bar(path, "inferno", vmax, label)
