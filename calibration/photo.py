"""Reading photos and undoing the camera's tone curve (attenuation multiplies linear light).

Shoot RAW and convert to 16-bit linear TIFF/PNG (``encoding="linear"``), or use fixed
exposure JPEGs and decode them as sRGB (``encoding="srgb"``, the default) or with a plain
power law (``"gamma:2.2"``).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from calibration.errors import CalibrationError
from optimize.colour import srgb_to_linear


def read_photo(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a photo as uint8/uint16, grey ``(H, W)`` or RGB ``(H, W, 3)`` (alpha dropped).

    Raises
    ------
    FileNotFoundError, OSError
        When the file is missing or not an image OpenCV can read.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: photo not found")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise OSError(f"{p}: not an image OpenCV can read (use PNG, TIFF or JPEG)")
    if img.dtype not in (np.uint8, np.uint16):
        raise CalibrationError(f"{p}: {img.dtype} images are not supported (8 or 16 bit)")
    if img.ndim == 3:
        img = img[..., :3][..., ::-1]  # BGR(A) -> RGB
        if np.array_equal(img[..., 0], img[..., 1]) and np.array_equal(img[..., 1], img[..., 2]):
            img = img[..., 0]
    return np.ascontiguousarray(img)


def decode(image: np.ndarray, encoding: str = "srgb") -> np.ndarray:
    """Encoded pixel values → linear float32 in [0, 1], shape ``(H, W, C)``.

    Parameters
    ----------
    image
        uint8, uint16 or float in [0, 1].
    encoding
        ``"srgb"``, ``"linear"`` or ``"gamma:G"``.
    """
    a = np.asarray(image)
    if a.dtype == np.uint8:
        v = a.astype(np.float32) / 255.0
    elif a.dtype == np.uint16:
        v = a.astype(np.float32) / 65535.0
    else:
        v = np.clip(a.astype(np.float32), 0.0, 1.0)
    if v.ndim == 2:
        v = v[..., None]
    if encoding == "srgb":
        return srgb_to_linear(v)
    if encoding == "linear":
        return v
    if encoding.startswith("gamma:"):
        try:
            g = float(encoding.split(":", 1)[1])
        except ValueError:
            g = -1.0
        if not g > 0:
            raise CalibrationError(f"encoding {encoding!r}: the gamma must be a number > 0")
        return (v ** g).astype(np.float32)
    raise CalibrationError(f"encoding must be srgb, linear or gamma:G, got {encoding!r}")


def write_photo(path: str | os.PathLike[str], pixels: np.ndarray) -> None:
    """Write a uint8/uint16 grey or RGB photo (PNG/TIFF by extension), atomically."""
    from optimize.atomic import atomic_path

    a = np.asarray(pixels)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim == 3:
        a = np.ascontiguousarray(a[..., ::-1])
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), a):
            raise OSError(f"{path}: could not write the image")
