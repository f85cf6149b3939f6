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

Layers coarser than the printer's pixels are printed as squares of printer pixels (the PDF
upsamples them, :meth:`fab.profile.PrinterProfile.printed_pixels`), and the ink spreads on
that grid: there ``K`` is modelled at the resolution it is printed at, ``K = D G U`` per axis —
``U`` upsamples to the printer's pixels (nearest, as the PDF), ``G`` is the PSF there (the
sampled Gaussian at σ printer pixels, or the measured kernel as measured; a measured kernel is
split into separable terms by its SVD), ``D`` averages back over each layer pixel. A square
then loses to its neighbours what its blurred edges carry across, which a Gaussian sampled on
the coarse grid (σ ≪ 1 layer pixel) would round to nothing. Each axis is a small banded
``H × H`` (``W × W``) matrix, so the cost stays that of the layers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from fab.errors import FabricationError
from fab.profile import PrinterProfile, PSFSpec, printed_grid
from optimize.as_printed import nearest_index

if TYPE_CHECKING:  # scipy is imported where it is used: optimize without a printer needs none
    from scipy import sparse
    from scipy.sparse.linalg import LinearOperator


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


def printed_axis_blur(kernel: np.ndarray, n_layer: int, n_printed: int) -> sparse.csr_matrix:
    """``D G U`` on one axis: ``n_layer`` layer pixels upsampled (nearest) to ``n_printed``
    printer pixels over the same extent, correlated there with the odd-length ``kernel``
    (zero boundary), averaged back over each layer pixel; ``(n_layer, n_layer)``, float64."""
    from scipy import sparse

    k = np.asarray(kernel, dtype=np.float64)
    r = len(k) // 2
    g = sparse.diags([np.full(n_printed - abs(o), w) for o, w in zip(range(-r, r + 1), k)
                      if abs(o) < n_printed],
                     [o for o in range(-r, r + 1) if abs(o) < n_printed],
                     shape=(n_printed, n_printed), format="csr")
    idx = nearest_index(n_layer, n_printed)
    u = sparse.csr_matrix((np.ones(n_printed), (np.arange(n_printed), idx)),
                          shape=(n_printed, n_layer))
    counts = np.bincount(idx, minlength=n_layer).astype(np.float64)
    d = sparse.diags(1.0 / counts) @ u.T
    return sparse.csr_matrix(d @ g @ u)


def _layer_axis_blur(kernel: np.ndarray, n: int) -> sparse.csr_matrix:
    """The correlation with ``kernel`` on ``n`` pixels (zero boundary) as a matrix."""
    return printed_axis_blur(kernel, n, n)


class InkBlur:
    """Per-layer PSF blur ``K`` on ``(N, H, W, C)`` arrays, zero boundary, exact adjoint.

    Parameters
    ----------
    kernel
        2-D kernel with odd side lengths (centre at the middle), or ``None``.
    kernel_y, kernel_x
        A separable kernel instead: two odd-length 1-D kernels (rows, columns).
    terms
        Or ``K`` as a sum of separable terms, each a pair of square matrices ``(A, B)``
        (rows ``H × H``, columns ``W × W``): ``K x = Σ A x Bᵀ`` per layer and channel (the
        print-resolution model of :meth:`from_profile`, see the module docstring).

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
        terms: Sequence[tuple[sparse.spmatrix | np.ndarray, sparse.spmatrix | np.ndarray]]
        | None = None,
    ) -> None:
        kinds = (kernel is not None) + (kernel_y is not None or kernel_x is not None) \
            + (terms is not None)
        if kinds > 1:
            raise FabricationError("give one of a 2-D kernel, kernel_y and kernel_x, or terms")
        self.terms: list[tuple[sparse.csr_matrix, sparse.csr_matrix]] | None = None
        if terms is not None:
            from scipy import sparse

            self.terms = [(sparse.csr_matrix(a, dtype=np.float64),
                           sparse.csr_matrix(b, dtype=np.float64)) for a, b in terms]
            shapes = sorted({(a.shape, b.shape) for a, b in self.terms})
            if len(shapes) != 1 or any(sh[0] != sh[1] for sh in shapes[0]):
                raise FabricationError("terms must be (rows, cols) pairs of square matrices, "
                                       f"all of one shape, got {shapes}")
            self.kernel2d = self.kernel_y = self.kernel_x = None
            return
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
        native = (max(1, round(h_mm / p)), max(1, round(w_mm / p)))
        printed = (printed_grid(native[0], h_px), printed_grid(native[1], w_px))
        if spec.model != "none" and (printed[0] > h_px or printed[1] > w_px):
            return cls._printed(spec, (h_px, w_px), printed, (dy, dx), p)
        if spec.model == "gaussian":
            return cls(kernel_y=gaussian_kernel_1d(spec.sigma_px * p / dy),
                       kernel_x=gaussian_kernel_1d(spec.sigma_px * p / dx))
        if spec.model == "kernel":
            k = spec.kernel_array()
            assert k is not None
            return cls(resample_kernel(k, p, (dy, dx)))
        return cls(kernel_y=np.ones(1), kernel_x=np.ones(1))

    @classmethod
    def _printed(cls, spec: PSFSpec, layer_px: tuple[int, int], native: tuple[int, int],
                 layer_mm: tuple[float, float], printer_mm: float) -> InkBlur:
        """``D G U`` (module docstring): the PSF on the printed grid ``native``
        (:meth:`~fab.profile.PrinterProfile.printed_pixels`) of layers coarser than it; an axis
        where the layers are as fine keeps the kernel on the layer grid."""
        def axis(k: np.ndarray, a: int) -> sparse.csr_matrix:
            if native[a] > layer_px[a]:
                return printed_axis_blur(k, layer_px[a], native[a])
            if spec.model == "gaussian":  # this axis at (or finer than) the printer's pitch
                return _layer_axis_blur(gaussian_kernel_1d(spec.sigma_px * printer_mm
                                                           / layer_mm[a]), layer_px[a])
            m = _overlap_matrix(len(k) // 2, printer_mm, layer_mm[a])
            return _layer_axis_blur(m @ k, layer_px[a])

        if spec.model == "gaussian":
            k = gaussian_kernel_1d(spec.sigma_px)
            return cls(terms=[(axis(k, 0), axis(k, 1))])
        k2 = spec.kernel_array()
        assert k2 is not None
        u, sv, vt = np.linalg.svd(np.asarray(k2, dtype=np.float64))
        keep = sv > 1e-12 * max(float(sv[0]), 1e-300)
        return cls(terms=[(axis(u[:, i] * sv[i], 0), axis(vt[i], 1))
                          for i in np.flatnonzero(keep)])

    # -- operator -------------------------------------------------------------------------
    def _check(self, layers: np.ndarray) -> np.ndarray:
        a = np.asarray(layers)
        if a.ndim != 4:
            raise FabricationError(f"layers must be (N, H, W, C), got shape {a.shape}")
        if not np.issubdtype(a.dtype, np.floating):
            a = a.astype(np.float32)
        if self.terms is not None:
            rows, cols = self.terms[0][0].shape[0], self.terms[0][1].shape[0]
            if a.shape[1:3] != (rows, cols):
                raise FabricationError(f"layers of {a.shape[1]}×{a.shape[2]} px given to an ink "
                                       f"spread built for {rows}×{cols} px layers")
        return a

    @staticmethod
    def _along(m: sparse.csr_matrix, a: np.ndarray, axis: int) -> np.ndarray:
        """``m`` applied along ``axis`` of ``a``."""
        moved = np.moveaxis(a, axis, 0)
        out = m @ moved.reshape(moved.shape[0], -1)
        return np.moveaxis(np.asarray(out).reshape(moved.shape), 0, axis)

    def _run(self, a: np.ndarray, flip: bool) -> np.ndarray:
        if self.terms is not None:
            total = np.zeros(a.shape, dtype=np.float64)
            for my, mx in self.terms:
                if flip:
                    my, mx = my.T.tocsr(), mx.T.tocsr()
                total += self._along(mx, self._along(my, a, 1), 2)
            return total
        from scipy import ndimage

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
        """The 2-D kernel on the layer grid (outer product when separable; with ``terms``,
        the spread of the centre pixel, cropped to where it reaches)."""
        if self.terms is not None:
            rows, cols = self.terms[0][0].shape[0], self.terms[0][1].shape[0]
            delta = np.zeros((1, rows, cols, 1))
            delta[0, rows // 2, cols // 2, 0] = 1.0
            out = self._run(delta, flip=False)[0, :, :, 0]
            ys, xs = np.nonzero(np.abs(out) > 0)
            ry = int(max(rows // 2 - ys.min(), ys.max() - rows // 2))
            rx = int(max(cols // 2 - xs.min(), xs.max() - cols // 2))
            pad = np.pad(out, ((ry, ry), (rx, rx)))
            return pad[rows // 2:rows // 2 + 2 * ry + 1, cols // 2:cols // 2 + 2 * rx + 1]
        if self.kernel2d is not None:
            return self.kernel2d.copy()
        assert self.kernel_y is not None and self.kernel_x is not None
        return np.outer(self.kernel_y, self.kernel_x)

    def as_linear_operator(self, shape: Sequence[int], dtype: type | np.dtype = np.float32) -> LinearOperator:
        """A ``scipy.sparse.linalg.LinearOperator`` on flattened ``shape`` = (N, H, W, C)."""
        from scipy.sparse.linalg import LinearOperator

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
