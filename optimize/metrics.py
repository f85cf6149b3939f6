"""Error measures in the displayed domain: linear light, and sRGB-encoded (perceptual)."""

from __future__ import annotations

import math

import numpy as np

from optimize.colour import linear_to_srgb

#: PSNR reported for an exact reconstruction (MSE below 1e-20), so no Inf leaves a function.
PSNR_CAP_DB = 200.0


def psnr_from_mse(mse: float, peak: float = 1.0) -> float:
    """PSNR in dB of a mean squared error, ``10 log10(peak² / mse)``, capped at 200 dB."""
    if not math.isfinite(mse) or mse < 0:
        raise ValueError(f"mse must be a finite number >= 0, got {mse!r}")
    if mse <= 1e-20:
        return PSNR_CAP_DB
    return min(PSNR_CAP_DB, 10.0 * math.log10(peak * peak / mse))


def mse(a: np.ndarray, b: np.ndarray) -> float:
    """Mean squared error over all elements (computed in float64)."""
    if a.shape != b.shape:
        raise ValueError(f"shapes differ: {a.shape} vs {b.shape}")
    d = a.astype(np.float64) - b.astype(np.float64)
    return float(np.mean(d * d))


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB of ``a`` against ``b`` (values in [0, 1])."""
    return psnr_from_mse(mse(a, b))


def per_view_metrics(simulated: np.ndarray, reference: np.ndarray, *,
                     srgb: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """RMSE and PSNR of every view: two ``(U, V)`` arrays for ``(U, V, S, T, C)`` inputs.

    One view at a time (float32 differences, float64 sums), so no temporary the size of the
    light field is made. ``srgb``: both are sRGB-encoded first (the perceptual measure: an
    error in the shadows counts as much as one in the highlights; linear-light PSNR flatters
    dark scenes, whose errors are small numbers).
    """
    if simulated.shape != reference.shape or simulated.ndim != 5:
        raise ValueError(f"need two equal (U, V, S, T, C) arrays, got {simulated.shape}, {reference.shape}")
    u_count, v_count = simulated.shape[:2]
    view_mse = np.empty((u_count, v_count))
    for i in range(u_count):
        for j in range(v_count):
            a, b = simulated[i, j], reference[i, j]
            if srgb:
                a, b = linear_to_srgb(a), linear_to_srgb(b)
            d = np.subtract(a, b, dtype=np.float32)
            view_mse[i, j] = float(np.mean(np.square(d, out=d), dtype=np.float64))
    view_psnr = np.vectorize(psnr_from_mse)(view_mse)
    return np.sqrt(view_mse), view_psnr


def error_map(simulated: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per-pixel RMSE over the colour channels: ``(..., C)`` → ``(...)`` float32."""
    if simulated.shape != reference.shape:
        raise ValueError(f"shapes differ: {simulated.shape} vs {reference.shape}")
    d = simulated.astype(np.float32) - reference.astype(np.float32)
    np.multiply(d, d, out=d)
    # the mean over the channels channel by channel, in the order and the roundings of
    # ``np.mean(d, axis=-1)`` (a reduction over a short last axis is 4× slower)
    total = np.array(d[..., 0])
    for c in range(1, d.shape[-1]):
        np.add(total, d[..., c], out=total)
    np.true_divide(total, np.intp(d.shape[-1]), out=total, casting="unsafe")
    return np.sqrt(total, out=total)
