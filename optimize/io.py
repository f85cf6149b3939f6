"""Loading light fields: a folder of images in grid order, or a ``.npy`` / ``.npz`` array.

Files are data, never code: arrays load with ``allow_pickle=False``. Every problem raises
``ValueError`` (or ``FileNotFoundError``) naming the file and what is wrong.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from optimize.colour import srgb_to_linear
from optimize.lightfield import Geometry, LightField

#: Image file suffixes a folder loader reads.
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp")


def read_image(path: Path, linear: bool = False) -> np.ndarray:
    """Read one image as float32 ``(H, W, C)`` linear light in [0, 1], C = 1 or 3.

    8- and 16-bit values are sRGB-decoded unless ``linear``; float images are taken as
    linear. An alpha channel is composited over white (the backlight).
    """
    import imageio.v3 as iio

    try:
        plugin = "pillow" if path.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp") else None
        img = np.asarray(iio.imread(path, plugin=plugin))
    except Exception as exc:  # imageio raises many types for corrupt files
        raise ValueError(f"{path}: cannot read image ({exc.__class__.__name__}: {exc})") from None
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[2] not in (1, 2, 3, 4):
        raise ValueError(f"{path}: unsupported image shape {img.shape}")
    if img.dtype == np.uint8:
        v = img.astype(np.float32) / 255.0
    elif img.dtype == np.uint16:
        v = img.astype(np.float32) / 65535.0
    elif np.issubdtype(img.dtype, np.floating):
        v = img.astype(np.float32)
        linear = True
    else:
        raise ValueError(f"{path}: unsupported pixel type {img.dtype}")
    alpha = None
    if v.shape[2] in (2, 4):
        alpha = v[..., -1:]
        v = v[..., :-1]
    if not linear:
        v = srgb_to_linear(v)
    if alpha is not None:
        v = v * alpha + (1.0 - alpha)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{path}: image holds NaN or Inf values")
    return np.clip(v, 0.0, 1.0)


def load_image_folder(folder: str | os.PathLike, grid: tuple[int, int], geometry: Geometry,
                      linear: bool = False) -> LightField:
    """Load a folder of views, sorted by file name, row-major into a ``grid = (U, V)``.

    Raises ``ValueError`` if the number of images does not match the grid, if sizes or
    channel counts differ, or if an image cannot be read.
    """
    path = Path(folder)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such folder")
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    u_count, v_count = grid
    if u_count < 1 or v_count < 1:
        raise ValueError(f"grid must be at least 1×1, got {u_count}×{v_count}")
    if not files:
        raise ValueError(f"{path}: no images found (looked for {', '.join(IMAGE_SUFFIXES)})")
    if len(files) != u_count * v_count:
        raise ValueError(
            f"{path}: found {len(files)} images but the grid {u_count}×{v_count} needs "
            f"{u_count * v_count}"
        )
    first = read_image(files[0], linear)
    data = np.empty((u_count, v_count, *first.shape), dtype=np.float32)
    for n, f in enumerate(files):
        img = first if n == 0 else read_image(f, linear)
        if img.shape[:2] != first.shape[:2]:
            raise ValueError(
                f"{f}: image is {img.shape[1]}×{img.shape[0]} px but {files[0].name} is "
                f"{first.shape[1]}×{first.shape[0]} px (all views must have one size)"
            )
        if img.shape[2] != first.shape[2]:
            img = np.repeat(img, 3, axis=2) if img.shape[2] == 1 else img
            if first.shape[2] == 1:
                raise ValueError(f"{f}: colour image in a folder whose first view {files[0].name} is grey")
        data[n // v_count, n % v_count] = img
    return LightField(data, geometry, name=str(path))


def load_array(file: str | os.PathLike, geometry: Geometry) -> LightField:
    """Load ``.npy`` or ``.npz`` holding a ``(U, V, S, T[, C])`` array with values in [0, 1].

    A ``.npz`` must hold one array, or one named ``lightfield`` (or ``light_field``).
    """
    path = Path(file)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        loaded = np.load(path, allow_pickle=False, mmap_mode="r" if path.suffix == ".npy" else None)
    except ValueError as exc:
        raise ValueError(f"{path}: not a plain numeric array ({exc})") from None
    except Exception as exc:
        raise ValueError(f"{path}: cannot read array ({exc.__class__.__name__}: {exc})") from None
    if isinstance(loaded, np.lib.npyio.NpzFile):
        with loaded:
            keys = list(loaded.keys())
            key = next((k for k in ("lightfield", "light_field") if k in keys), None)
            if key is None:
                if len(keys) != 1:
                    raise ValueError(f"{path}: holds arrays {keys}; name the light field 'lightfield'")
                key = keys[0]
            arr = loaded[key]
    else:
        arr = loaded
    if arr.ndim == 4:
        arr = arr[..., None]
    if arr.ndim != 5:
        raise ValueError(f"{path}: array must have shape (U, V, S, T[, C]), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"{path}: array must be floating point in [0, 1], got dtype {arr.dtype}")
    try:
        return LightField(np.asarray(arr, dtype=np.float32), geometry, name=str(path))
    except ValueError as exc:
        raise ValueError(str(exc)) from None


def load_light_field(source: str | os.PathLike, geometry: Geometry,
                     grid: tuple[int, int] | None = None, linear: bool = False) -> LightField:
    """Load a folder (needs ``grid``) or an array file, by what ``source`` is."""
    path = Path(source)
    if path.is_dir():
        if grid is None:
            raise ValueError(f"{path}: a folder of images needs the grid (--grid U V)")
        return load_image_folder(path, grid, geometry, linear)
    if path.suffix.lower() in (".npy", ".npz"):
        return load_array(path, geometry)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file or folder")
    raise ValueError(f"{path}: unknown input (expected an image folder, .npy or .npz)")
