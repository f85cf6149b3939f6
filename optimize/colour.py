"""sRGB transfer functions: image files hold sRGB-encoded values, attenuation multiplies linear light."""

from __future__ import annotations

import numpy as np


def srgb_to_linear(v: np.ndarray) -> np.ndarray:
    """Decode sRGB values in [0, 1] to linear light (IEC 61966-2-1), float32."""
    v = np.asarray(v, dtype=np.float32)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(v: np.ndarray) -> np.ndarray:
    """Encode linear light in [0, 1] to sRGB values in [0, 1], float32."""
    v = np.clip(np.asarray(v, dtype=np.float32), 0.0, 1.0)
    return np.where(v <= 0.0031308, v * 12.92, 1.055 * v ** (1 / 2.4) - 0.055).astype(np.float32)


def to_uint8_srgb(v: np.ndarray) -> np.ndarray:
    """Linear [0, 1] → 8-bit sRGB (rounded)."""
    return srgb_to_uint8(linear_to_srgb(v))


def srgb_to_uint8(s: np.ndarray) -> np.ndarray:
    """sRGB values in [0, 1] (:func:`linear_to_srgb`) → 8 bits (rounded)."""
    return np.round(s * 255.0).astype(np.uint8)
