"""Plots of the scene analysis: depth-of-field bounds, spectral support, refocus contact sheet."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np

from optimize.atomic import atomic_path
from optimize.display import Display
from optimize.dof import expected_bound, upper_bound

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _save(fig: Figure, path: str | os.PathLike) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")


def plot_dof(path: str | os.PathLike, display: Display, *, frequency: float,
             scene_range_mm: tuple[float, float] | None = None,
             scaled_range_mm: tuple[float, float] | None = None) -> None:
    """``dof.png``: eqs. 4.7 and 4.8 against depth, the target frequency, the scene's range."""
    z = display.optical_layer_z  # where the layers appear (their physical depth in air)
    lo = min(z[0], *(scene_range_mm or (z[0],))) - 5
    hi = max(z[-1], *(scene_range_mm or (z[-1],))) + 5
    zz = np.linspace(lo, hi, 400)
    from matplotlib.figure import Figure  # here: the CLI starts without matplotlib

    fig = Figure(figsize=(6.4, 3.8), dpi=110)
    ax = fig.subplots()
    ax.plot(zz, upper_bound(display, zz), label="upper bound (eq. 4.7)")
    ax.plot(zz, expected_bound(display, zz), "--", label="expected bound (eq. 4.8)")
    ax.axhline(frequency, color="grey", lw=0.8, label=f"target {frequency:.3g} cycles/mm")
    for n, zn in enumerate(z):
        ax.axvline(zn, color="k", lw=0.5, alpha=0.4,
                   label=("layers (apparent depth)" if display.refracting else "layers")
                   if n == 0 else None)
    if scene_range_mm is not None:
        ax.axvspan(*scene_range_mm, color="tab:red", alpha=0.15, label="scene depth (estimated)")
    if scaled_range_mm is not None:
        ax.axvspan(*sorted(scaled_range_mm), color="tab:green", alpha=0.2, label="after baseline scale")
    ax.axvline(display.resolved_image_plane_mm, color="tab:blue", lw=0.8, ls=":", label="image plane")
    ax.set_xlabel("depth z (mm, air coordinates, toward the viewer)")
    ax.set_ylabel("spatial frequency (cycles/mm)")
    glass = (f" (glass: apparent {z[-1] - z[0]:.3g} mm)" if display.refracting else "")
    ax.set_title(f"Depth of field: {display.layers} layers over {display.thickness_mm:g} mm{glass}")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, path)


def plot_spectral_support(path: str | os.PathLike, spectra: dict[int, np.ndarray]) -> None:
    """Log magnitude of the emitted EPI's 2-D FFT per layer count (thesis fig. 4.3)."""
    from matplotlib.figure import Figure  # here: the CLI starts without matplotlib

    fig = Figure(figsize=(3.2 * len(spectra), 3.2), dpi=110)
    axes = fig.subplots(1, len(spectra))
    for ax, (n, spec) in zip(np.atleast_1d(axes), spectra.items()):
        ax.imshow(np.log10(spec + 1e-6), cmap="jet", aspect="auto")
        ax.set_title(f"{n} layers")
        ax.set_xlabel("spatial frequency")
        ax.set_ylabel("angular frequency")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    _save(fig, path)


def contact_sheet(path: str | os.PathLike, images: np.ndarray, labels: list[str]) -> None:
    """All refocused layers side by side, labelled (sRGB display of linear images)."""
    from optimize.colour import to_uint8_srgb

    n = images.shape[0]
    from matplotlib.figure import Figure  # here: the CLI starts without matplotlib

    fig = Figure(figsize=(2.6 * n, 2.9), dpi=110)
    axes = fig.subplots(1, n, squeeze=False)[0]
    for ax, img, label in zip(axes, images, labels):
        pix = to_uint8_srgb(img)
        ax.imshow(pix[..., 0] if pix.shape[-1] == 1 else pix, cmap="gray", vmin=0, vmax=255)
        ax.set_title(label, fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    _save(fig, path)
