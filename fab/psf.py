"""Ink point-spread blur ``K`` as a linear operator on layer stacks, with its exact adjoint.

The optimizer folds ``K`` into its forward model (``P K``) so it solves for what to *print*.
``K`` blurs every layer (and channel) of an ``(N, H, W, C)`` array with the profile's PSF on
the layer pixel grid. It is meant for *absorbance* (``-log t``): beyond the mask edge the film
is clear, absorbance 0, which is exactly the zero boundary used here, and zero boundaries make
the adjoint (correlation with the flipped kernel, same boundary) exact.

PSF on the layer grid:

* ``gaussian``: σ is given in printer pixels; on a layer grid of pitch ``q`` (mm) printed at
  pitch ``p = 25.4 / dpi`` it is ``σ p / q`` layer pixels per axis; the kernel is the sampled
  Gaussian, truncated at 4σ and normalised (as ``scipy.ndimage.gaussian_filter``).
* ``kernel``: a measured kernel sampled at printer pixels, read as a piecewise-constant density
  over printer pixel cells and integrated over layer pixel cells (area resampling), so its sum
  is kept; at equal pitch it is used as is.
* ``none``: identity.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import ndimage
from scipy.sparse.linalg import LinearOperator

from fab.errors import FabricationError
from fab.profile import PrinterProfile, PSFSpec


def gaussian_kernel_1d(sigma: float, truncate: float = 4.0) -> np.ndarray:
    """Normalised sampled Gaussian of std ``sigma`` (pixels), odd length; ``[1]`` for σ ≈ 0."""
    if sigma < 0 or not math.isfinite(sigma):
        raise FabricationError(f"sigma must be finite and >= 0, got {sigma}")
    radius = int(truncate * sigma + 0.5)
    if radius == 0:
        return np.ones(1)
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    w = np.exp(-0.5 * (x / sigma) ** 2)
    return w / w.sum()


def _overlap_matrix(r_src: int, pitch_src: float, pitch_dst: float) -> np.ndarray:
    """``A[j, i]``: fraction of source cell ``i - r_src`` lying in destination cell ``j - R``."""
    big_r = max(0, math.ceil((r_src + 0.5) * pitch_src / pitch_dst - 0.5 - 1e-9))
    src = np.arange(-r_src, r_src + 1) * pitch_src
    dst = np.arange(-big_r, big_r + 1) * pitch_dst
    lo = np.maximum(dst[:, None] - pitch_dst / 2, src[None, :] - pitch_src / 2)
    hi = np.minimum(dst[:, None] + pitch_dst / 2, src[None, :] + pitch_src / 2)
    return np.clip(hi - lo, 0.0, None) / pitch_src


def resample_kernel(kernel: np.ndarray, printer_mm: float, layer_mm: Sequence[float]) -> np.ndarray:
    """Area-resample a kernel sampled at ``printer_mm`` onto a grid of ``(dy, dx)`` mm."""
    k = np.asarray(kernel, dtype=np.float64)
    ry, rx = k.shape[0] // 2, k.shape[1] // 2
    dy, dx = layer_mm
    if math.isclose(dy, printer_mm, rel_tol=1e-9) and math.isclose(dx, printer_mm, rel_tol=1e-9):
        return k.copy()
    ay = _overlap_matrix(ry, printer_mm, dy)
    ax = _overlap_matrix(rx, printer_mm, dx)
    return ay @ k @ ax.T


class InkBlur:
    """Per-layer PSF blur ``K`` on ``(N, H, W, C)`` arrays, zero boundary, exact adjoint.

    Parameters
    ----------
    kernel
        2-D kernel with odd side lengths (centre at the middle), or ``None``.
    kernel_y, kernel_x
        A separable kernel instead: two odd-length 1-D kernels (rows, columns).

    Notes
    -----
    ``apply`` is ``y[n, i, j, c] = sum_{a, b} k[a, b] x[n, i + a - ry, j + b - rx, c]`` with
    ``x = 0`` outside the layer; ``adjoint`` is the same with the kernel flipped, so
    ``<K x, y> = <x, K^T y>`` holds to rounding.
    """

    def __init__(
        self,
        kernel: np.ndarray | None = None,
        *,
        kernel_y: np.ndarray | None = None,
        kernel_x: np.ndarray | None = None,
    ) -> None:
        if kernel is not None and (kernel_y is not None or kernel_x is not None):
            raise FabricationError("give either a 2-D kernel or kernel_y and kernel_x, not both")
        if kernel is None and (kernel_y is None) != (kernel_x is None):
            raise FabricationError("kernel_y and kernel_x come together")
        self.kernel2d = None if kernel is None else np.asarray(kernel, dtype=np.float64)
        self.kernel_y = None if kernel_y is None else np.asarray(kernel_y, dtype=np.float64)
        self.kernel_x = None if kernel_x is None else np.asarray(kernel_x, dtype=np.float64)
        for name, k, nd in (("kernel", self.kernel2d, 2), ("kernel_y", self.kernel_y, 1),
                            ("kernel_x", self.kernel_x, 1)):
            if k is None:
                continue
            if k.ndim != nd or any(s % 2 == 0 for s in k.shape):
                raise FabricationError(f"{name} must be {nd}-D with odd lengths, got {k.shape}")
            if not np.all(np.isfinite(k)):
                raise FabricationError(f"{name} must be finite")

    @classmethod
    def from_profile(
        cls,
        profile: PrinterProfile | PSFSpec,
        layer_size_mm: Sequence[float],
        resolution_px: Sequence[int],
        dpi: float | None = None,
    ) -> InkBlur:
        """The blur of ``profile``'s PSF on layers of ``layer_size_mm`` (h, w) at
        ``resolution_px`` (H, W).

        ``dpi`` is needed when ``profile`` is a bare :class:`PSFSpec`.
        """
        if isinstance(profile, PrinterProfile):
            spec, dpi = profile.psf, profile.dpi
        else:
            spec = profile
            if dpi is None:
                raise FabricationError("dpi is required with a bare PSFSpec")
        if dpi <= 0:
            raise FabricationError(f"dpi must be > 0, got {dpi}")
        h_mm, w_mm = (float(x) for x in layer_size_mm)
        h_px, w_px = (int(x) for x in resolution_px)
        if min(h_mm, w_mm) <= 0 or min(h_px, w_px) <= 0:
            raise FabricationError("layer size and resolution must be positive")
        p = 25.4 / dpi
        dy, dx = h_mm / h_px, w_mm / w_px
        if spec.model == "gaussian":
            return cls(kernel_y=gaussian_kernel_1d(spec.sigma_px * p / dy),
                       kernel_x=gaussian_kernel_1d(spec.sigma_px * p / dx))
        if spec.model == "kernel":
            k = spec.kernel_array()
            assert k is not None
            return cls(resample_kernel(k, p, (dy, dx)))
        return cls(kernel_y=np.ones(1), kernel_x=np.ones(1))

    # -- operator -------------------------------------------------------------------------
    def _check(self, layers: np.ndarray) -> np.ndarray:
        a = np.asarray(layers)
        if a.ndim != 4:
            raise FabricationError(f"layers must be (N, H, W, C), got shape {a.shape}")
        if not np.issubdtype(a.dtype, np.floating):
            a = a.astype(np.float32)
        return a

    def _run(self, a: np.ndarray, flip: bool) -> np.ndarray:
        out = a
        if self.kernel2d is not None:
            k2d = self.kernel2d[::-1, ::-1] if flip else self.kernel2d
            return ndimage.correlate(a, k2d[None, :, :, None], mode="constant", cval=0.0)
        for axis, k in ((1, self.kernel_y), (2, self.kernel_x)):
            assert k is not None
            if len(k) == 1:
                out = out * k[0]
                continue
            kk = k[::-1] if flip else k
            out = ndimage.correlate1d(out, kk, axis=axis, mode="constant", cval=0.0)
        return out

    def apply(self, layers: np.ndarray) -> np.ndarray:
        """``K x``: blur every layer and channel of ``(N, H, W, C)`` (dtype kept)."""
        a = self._check(layers)
        return self._run(a, flip=False).astype(a.dtype, copy=False)

    def adjoint(self, layers: np.ndarray) -> np.ndarray:
        """``K^T y``: correlation with the flipped kernel, same zero boundary."""
        a = self._check(layers)
        return self._run(a, flip=True).astype(a.dtype, copy=False)

    __call__ = apply

    def kernel(self) -> np.ndarray:
        """The 2-D kernel on the layer grid (outer product when separable)."""
        if self.kernel2d is not None:
            return self.kernel2d.copy()
        assert self.kernel_y is not None and self.kernel_x is not None
        return np.outer(self.kernel_y, self.kernel_x)

    def as_linear_operator(self, shape: Sequence[int], dtype: type | np.dtype = np.float32) -> LinearOperator:
        """A ``scipy.sparse.linalg.LinearOperator`` on flattened ``shape`` = (N, H, W, C)."""
        shp = tuple(int(s) for s in shape)
        n = int(np.prod(shp))

        def mv(v: np.ndarray) -> np.ndarray:
            return self.apply(np.asarray(v, dtype=dtype).reshape(shp)).ravel()

        def rmv(v: np.ndarray) -> np.ndarray:
            return self.adjoint(np.asarray(v, dtype=dtype).reshape(shp)).ravel()

        return LinearOperator((n, n), matvec=mv, rmatvec=rmv, dtype=dtype)

    def simulate_print(self, transmittance: np.ndarray) -> np.ndarray:
        """Transmittance after ink spread: ``exp(-K(-log t))`` (blur in absorbance)."""
        t = self._check(transmittance)
        tiny = np.finfo(t.dtype).tiny
        return np.exp(-self.apply(-np.log(np.maximum(t, tiny)))).astype(t.dtype, copy=False)
