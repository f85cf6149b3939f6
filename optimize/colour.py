"""sRGB transfer functions: image files hold sRGB-encoded values, attenuation multiplies linear light."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def srgb_to_linear(v: np.ndarray) -> np.ndarray:
    """Decode sRGB values in [0, 1] to linear light (IEC 61966-2-1), float32."""
    v = np.asarray(v, dtype=np.float32)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(v: np.ndarray) -> np.ndarray:
    """Encode linear light in [0, 1] to sRGB values in [0, 1], float32."""
    v = np.clip(np.asarray(v, dtype=np.float32), 0.0, 1.0)
    return np.where(v <= 0.0031308, v * 12.92, 1.055 * v ** (1 / 2.4) - 0.055).astype(np.float32)


#: Values converted at a time by :func:`to_uint8_srgb` and :func:`to_uint16_linear` (their
#: float temporaries stay a few MB whatever the image's size).
CHUNK_VALUES = 2**20


def _by_rows(v: np.ndarray, dtype: type,
             convert: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """``convert`` applied to ``v`` a band of its first axis at a time, into a ``dtype`` array."""
    a = np.asarray(v)
    if a.ndim == 0 or a.size <= CHUNK_VALUES:
        return convert(a).astype(dtype)
    out: np.ndarray = np.empty(a.shape, dtype=dtype)
    step = max(1, CHUNK_VALUES // max(1, a[0].size))
    for r0 in range(0, a.shape[0], step):
        out[r0:r0 + step] = convert(a[r0:r0 + step])
    return out


def to_uint8_srgb(v: np.ndarray) -> np.ndarray:
    """Linear [0, 1] → 8-bit sRGB (rounded), a band of rows at a time."""
    return _by_rows(v, np.uint8, lambda b: np.round(linear_to_srgb(b) * 255.0))


def srgb_to_uint8(s: np.ndarray) -> np.ndarray:
    """sRGB values in [0, 1] (:func:`linear_to_srgb`) → 8 bits (rounded)."""
    return np.round(s * 255.0).astype(np.uint8)


def to_uint16_linear(v: np.ndarray) -> np.ndarray:
    """Linear [0, 1] → 16-bit linear values (clipped, rounded), a band of rows at a time."""
    return _by_rows(v, np.uint16, lambda b: np.round(np.clip(b, 0, 1) * 65535.0))
