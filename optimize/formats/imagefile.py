"""Reading one image file as linear light: PNG, TIFF, JPEG, BMP (8/16 bit), PFM and EXR (float).

Decoding goes through OpenCV (``cv2.imread(..., IMREAD_UNCHANGED)``), which keeps 16 bits per
channel for RGB PNG and TIFF (Pillow, imageio's default for PNG, truncates those to 8 bits)
and reads PFM the right way up (PFM stores its rows bottom to top). OpenEXR support depends on
how OpenCV was built; where it is missing, an ``.exr`` file gets a clear error.

Colour: 8- and 16-bit values are sRGB-encoded and are linearised unless ``linear`` is set;
float images (PFM, EXR) are linear already. Alpha is composited over white (the backlight).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from optimize.colour import srgb_to_linear

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")  # read .exr where OpenCV has OpenEXR

#: Image file suffixes that hold one view.
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp", ".pfm", ".exr")

_GREY_MODES = {"1", "L", "LA", "La", "I", "I;16", "I;16B", "I;16L", "I;16N", "F"}


@dataclass(frozen=True)
class ImageHeader:
    """What a file's header says: size, channel count (1 or 3, alpha dropped)."""

    height: int
    width: int
    channels: int


def _cv2():
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # no imread warnings
    return cv2


def _pfm_header(path: Path) -> ImageHeader:
    try:
        with path.open("rb") as fh:
            magic = fh.readline().strip()
            dims = fh.readline().split()
            scale = fh.readline().strip()
        if magic not in (b"PF", b"Pf") or len(dims) != 2:
            raise ValueError
        w, h = int(dims[0]), int(dims[1])
        float(scale)
    except (ValueError, OSError):
        raise ValueError(f"{path}: cannot read image (not a valid PFM header)") from None
    return ImageHeader(h, w, 3 if magic == b"PF" else 1)


def probe_image(path: str | os.PathLike) -> ImageHeader:
    """Size and channel count from the header, without decoding the pixels where possible."""
    p = Path(path)
    if p.suffix.lower() == ".pfm":
        return _pfm_header(p)
    if p.suffix.lower() != ".exr":
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(p) as im:
                w, h = im.size
                return ImageHeader(h, w, 1 if im.mode in _GREY_MODES else 3)
        except (UnidentifiedImageError, OSError, ValueError):
            pass  # let the decoder have its say (and give the error)
    img = decode_image(p)
    return ImageHeader(img.shape[0], img.shape[1], 1 if img.shape[2] in (1, 2) else 3)


def decode_image(path: str | os.PathLike) -> np.ndarray:
    """The stored values of an image: ``(H, W, C)``, C in 1–4, RGB(A) order, dtype as stored.

    Raises ``ValueError`` naming the file if it cannot be decoded.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such file")
    cv2 = _cv2()
    try:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        raise ValueError(f"{p}: cannot read image ({str(exc).strip().splitlines()[-1]})") from None
    if img is None:
        if p.suffix.lower() == ".exr":
            raise ValueError(f"{p}: cannot read image (this OpenCV build has no OpenEXR support; "
                             "convert the views to 16-bit PNG/TIFF or PFM)")
        raise ValueError(f"{p}: cannot read image (corrupt, truncated or not an image)")
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[2] not in (1, 2, 3, 4):
        raise ValueError(f"{p}: unsupported image shape {img.shape}")
    if img.shape[2] == 3:
        img = img[..., ::-1]
    elif img.shape[2] == 4:
        img = img[..., [2, 1, 0, 3]]
    return np.ascontiguousarray(img)


def to_linear(img: np.ndarray, linear: bool = False, name: str = "image") -> np.ndarray:
    """Stored values → float32 linear light in [0, 1], 1 or 3 channels, alpha over white."""
    if img.dtype == np.uint8:
        v = img.astype(np.float32) / np.float32(255.0)
    elif img.dtype == np.uint16:
        v = img.astype(np.float32) / np.float32(65535.0)
    elif np.issubdtype(img.dtype, np.floating):
        v = img.astype(np.float32)
        linear = True
    else:
        raise ValueError(f"{name}: unsupported pixel type {img.dtype}")
    alpha = None
    if v.shape[2] in (2, 4):
        alpha = v[..., -1:]
        v = v[..., :-1]
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: image holds NaN or Inf values")
    if not linear:
        v = srgb_to_linear(v)
    if alpha is not None:
        v = v * alpha + (np.float32(1.0) - alpha)
    return np.clip(v, 0.0, 1.0).astype(np.float32, copy=False)


def read_image(path: str | os.PathLike, linear: bool = False) -> np.ndarray:
    """Read one image as float32 ``(H, W, C)`` linear light in [0, 1], C = 1 or 3."""
    return to_linear(decode_image(path), linear, name=str(path))


def bit_depth(dtype: np.dtype) -> str:
    """Human-readable sample format of a decoded image."""
    dtype = np.dtype(dtype)
    if dtype == np.uint8:
        return "8-bit"
    if dtype == np.uint16:
        return "16-bit"
    if np.issubdtype(dtype, np.floating):
        return f"float{dtype.itemsize * 8}"
    return str(dtype)
