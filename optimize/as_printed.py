"""What the printed, assembled display shows: the as-printed model.

The solvers use convenient models of the display (bilinear or nearest weights, one ray per
view pixel, paraxial or exact refraction). The print is different, and this module models the
print itself:

* a printed mask is a grid of **constant squares** (the PDF is written without interpolation):
  a ray reads the square it crosses, at the layer resolution, never a blend of neighbours;
* with a printer profile the squares are **spread by the ink** (the profile's PSF blurs the
  absorbance of the printed field, see :mod:`fab.psf`), and the values printed are what the
  tone curve and the 8-bit PDF can print (``realised``);
* rays are **straight in air and refract exactly** at every slab face (Snell's law,
  :mod:`optimize.refraction`), whatever model the solver used;
* a **view pixel averages a bundle of rays** over its footprint: ``K²`` rays per view pixel
  (``view_samples = K``) through points of the pixel's square on the image plane, from the
  view's camera point (perspective) or along its direction (oblique); their transmittances
  (the product of the layers' along each ray) are averaged.

The ``K²`` points (:func:`sample_offsets`) are stratified *and* N-rooks: one in each cell of a
``K × K`` split of the pixel, and no two at the same row or column height —
``((i·K + j + ½) / K², (j·K + i + ½) / K²)`` of the pixel for ``i, j < K``. Layer pixel edges
are lines of constant row or column, so an edge crossing the footprint is resolved to
``1/K²`` of the pixel, where a plain ``K × K`` grid (``K`` distinct heights) resolves it to
``1/K`` and aliases with the printed grid.

Without a printer profile the squares are exact: a ray reads its square directly (nearest,
exact for constant squares). A printer prints on its own pixel grid (``printed_px``, the
raster of the PDF): layers coarser than it are upsampled to it (:func:`upsample_nearest`, each
printer pixel takes the layer pixel its centre lies in, so the squares' edges fall on printer
pixel edges, as printed). With an ink spread the printed absorbance is built on a raster
``oversample`` times finer than that grid (squares repeated, then blurred) and read with
bilinear interpolation, which is accurate because the spread field is smooth.

Every sub-pixel point is rendered as a light field of the same rays shifted by that point's
offset (``Geometry.image_shift_mm``), one view at a time. :data:`DEFAULT_VIEW_SAMPLES` is chosen
from the measured convergence (``bench/bench_as_printed.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace

import numpy as np

from optimize.choices import DEFAULT_VIEW_SAMPLES
from optimize.display import Display
from optimize.lightfield import Geometry, LightField, image_plane_size, select_views
from optimize.projectors import make_projector
from optimize.validation import require_finite_array, require_int_at_least

#: Largest ``view_samples`` accepted (``K² `` rays per view pixel).
MAX_VIEW_SAMPLES = 16
#: Most bytes of float32 views rendered at once (:func:`row_blocks`, :func:`as_printed_columns`):
#: two view columns at the thesis reference size (9×9 × 512² RGB, 28 MiB a column), the whole
#: light field of the thesis' smaller scenes. A kernel call resamples the layers once for each
#: view column it renders and then traces every view of that column, so a block of whole view
#: columns resamples each column once per sub-pixel point, the least work there is: at the
#: reference size one sample's pass over all views took 0.14–0.15 s in blocks of two columns
#: against 0.38–0.65 s in blocks of two view rows (2-core AMD EPYC, quiet). The output stage
#: holds about three times this, plus a few views, besides the light field.
VIEW_BLOCK_BYTES = 64 * 2**20


def _refraction(display: Display | None, words: bool = False) -> str:
    """How the model bends the rays of ``display``: exactly through its glass, or not at all
    (straight air rays) where it has none (``None``: a display not named, with glass)."""
    if display is not None and not display.refracting:
        return "straight rays (no glass)" if words else "none (no glass)"
    return "exact refraction" if words else "exact (Snell)"


def nearest_index(n_from: int, n_to: int) -> np.ndarray:
    """For each of ``n_to`` pixels of a finer grid over the same extent, the pixel of the
    ``n_from``-pixel grid its centre lies in (``floor((j + ½) · n_from / n_to)``)."""
    require_int_at_least("n_from", n_from, 1)
    require_int_at_least("n_to", n_to, 1)
    j = np.arange(n_to, dtype=np.int64)
    return np.minimum((2 * j + 1) * n_from // (2 * n_to), n_from - 1)


def upsample_nearest(layers: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Layers ``(N, H, W, ...)`` on a finer grid ``shape = (H', W')`` over the same extent,
    each fine pixel the value of the layer pixel its centre lies in (printed squares on a
    printer's grid; the same arrays back when the grid is the layers' own).

    Raises
    ------
    ValueError
        If ``shape`` is coarser than the layers on either axis.
    """
    a = np.asarray(layers)
    rows, cols = (int(v) for v in shape)
    if rows < a.shape[1] or cols < a.shape[2]:
        raise ValueError(f"upsampling {a.shape[1]}×{a.shape[2]} px layers to {rows}×{cols} px: "
                         "the printed grid must not be coarser than the layers")
    if (rows, cols) == a.shape[1:3]:
        return a
    return a[:, nearest_index(a.shape[1], rows)][:, :, nearest_index(a.shape[2], cols)]


@dataclass(frozen=True)
class PrintModel:
    """How the print is modelled (see the module docstring).

    Attributes
    ----------
    view_samples
        ``K``: rays per view pixel along each axis (``K²`` per pixel), ≥ 1.
    spread
        The ink spread on the print raster: a function of an absorbance array
        ``(N, H·m, W·m, C)`` returning the spread absorbance of the same shape (e.g.
        :meth:`fab.psf.InkBlur.apply`); ``None``: no spread (exact squares).
    oversample
        ``m``: print raster pixels per printed pixel (``printed_px``, else layer pixel) and
        axis (1 without ``spread``).
    realised
        Maps the requested transmittance ``(N, H, W, C)`` to the transmittance actually
        printed (tone curve and 8-bit quantisation of the PDF); ``None``: printed as requested.
    description
        One line naming the parts of the model, for reports.
    printed_px
        The printer's pixel grid ``(rows, cols)`` the masks are printed on (the PDF's raster,
        :meth:`fab.profile.PrinterProfile.printed_pixels`): layers coarser than it are
        upsampled to it (:func:`upsample_nearest`) before the ink spread; ``None``: the
        layers' own grid.
    """

    view_samples: int = DEFAULT_VIEW_SAMPLES
    spread: Callable[[np.ndarray], np.ndarray] | None = None
    oversample: int = 1
    realised: Callable[[np.ndarray], np.ndarray] | None = None
    description: str = ""
    printed_px: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        require_int_at_least("view_samples", self.view_samples, 1)
        if self.view_samples > MAX_VIEW_SAMPLES:
            raise ValueError(f"view_samples must be at most {MAX_VIEW_SAMPLES} "
                             f"({MAX_VIEW_SAMPLES}² rays per view pixel), got {self.view_samples}")
        require_int_at_least("oversample", self.oversample, 1)
        if self.spread is None and self.oversample != 1:
            raise ValueError("oversample > 1 needs an ink spread (spread); without one the "
                             "squares are read exactly at the layer resolution")
        if self.printed_px is not None:
            if len(self.printed_px) != 2:
                raise ValueError(f"printed_px must be (rows, cols), got {self.printed_px!r}")
            for v in self.printed_px:
                require_int_at_least("printed_px", v, 1)

    def printed_grid(self, display: Display) -> tuple[int, int]:
        """The grid ``display``'s masks are printed on (``printed_px``, else the layers')."""
        if self.printed_px is None:
            return display.rows, display.cols
        return int(self.printed_px[0]), int(self.printed_px[1])

    def summary(self, display: Display | None = None) -> dict:
        """JSON-ready description (``metrics.json`` → ``as_printed``) of the model of
        ``display``'s print (its stack decides the refraction entry)."""
        k = self.view_samples
        printed = None if display is None else list(self.printed_grid(display))
        return {"view_samples": k, "rays_per_view_pixel": k * k, "sampling": "stratified N-rooks",
                "printed_pixels": "constant squares", "printed_px": printed,
                "refraction": _refraction(display),
                "ink_spread": self.spread is not None, "print_raster_oversample": self.oversample,
                "tone_curve_quantised": self.realised is not None,
                "description": self.description or self.default_description(display)}

    def default_description(self, display: Display | None = None) -> str:
        """The model of ``display``'s print in words."""
        k = self.view_samples
        parts = [f"{k * k} rays per view pixel (stratified N-rooks)", "printed squares",
                 _refraction(display, words=True)]
        if self.printed_px is not None:
            parts.append(f"printed on {self.printed_px[0]}×{self.printed_px[1]} printer px")
        if self.spread is not None:
            parts.append(f"ink spread (print raster ×{self.oversample})")
        if self.realised is not None:
            parts.append("printed values through the tone curve")
        return ", ".join(parts)


@dataclass(frozen=True)
class PrintedLayers:
    """The printed masks as rays read them: absorbance on the print raster.

    Attributes
    ----------
    display
        The display of the print raster (the layers' display with the printed grid's rows and
        columns, ``m``× each).
    absorbance
        ``(N, H'·m, W'·m, C)`` float32, ``-log`` of the printed transmittance, on the printed
        grid ``(H', W')`` (:attr:`PrintModel.printed_px`, else the layers').
    interpolation
        ``"nearest"`` (exact squares) or ``"bilinear"`` (spread, smooth field).
    """

    display: Display
    absorbance: np.ndarray
    interpolation: str


def printed_layers(display: Display, transmittance: np.ndarray,
                   model: PrintModel = PrintModel()) -> PrintedLayers:
    """The printed field of the masks ``transmittance`` ``(N, H, W, C)`` on ``display``.

    Raises
    ------
    ValueError
        If the masks do not fit the display or are not finite values in ``(0, 1]``.
    """
    t = np.asarray(transmittance)
    expected = (display.layers, display.rows, display.cols)
    if t.ndim != 4 or t.shape[:3] != expected:
        raise ValueError(f"transmittance must have shape {(*expected, 'C')}, got {t.shape}")
    require_finite_array("transmittance", t)
    if t.min() <= 0 or t.max() > 1 + 1e-6:
        raise ValueError(f"transmittance must lie in (0, 1], found [{t.min()}, {t.max()}]")
    if model.realised is not None:
        t = np.asarray(model.realised(t))
        require_finite_array("printed transmittance", t)
        if t.shape[:3] != expected or t.min() <= 0:
            raise ValueError("the printed transmittance (realised) must keep the layers' shape "
                             f"and stay > 0, got shape {t.shape}, minimum {t.min()}")
    a = np.empty(t.shape, np.float32)
    for n in range(t.shape[0]):  # layer by layer: no whole-stack temporaries
        np.clip(t[n], 1e-30, 1.0, out=a[n])
        np.log(a[n], out=a[n])
        np.negative(a[n], out=a[n])
    rows, cols = model.printed_grid(display)
    a = upsample_nearest(a, (rows, cols))  # the printer's pixels (a no-op on the layers' grid)
    m = model.oversample
    if m > 1:
        a = np.repeat(np.repeat(a, m, axis=1), m, axis=2)
    if model.spread is not None:
        a = np.asarray(model.spread(a), dtype=np.float32)
        require_finite_array("spread absorbance", a)
        a = np.maximum(a, 0.0)
    shape = (rows * m, cols * m)
    fine = display if shape == (display.rows, display.cols) else replace(
        display, rows=shape[0], cols=shape[1])
    return PrintedLayers(fine, np.ascontiguousarray(a, dtype=np.float32),
                         "nearest" if model.spread is None else "bilinear")


def sample_offsets(view_samples: int) -> np.ndarray:
    """The ``K²`` sub-pixel points of a view pixel, ``(K², 2)`` as ``(dy, dx)`` fractions of
    the pixel pitch from its centre, in ``(-½, ½)``: stratified N-rooks (module docstring)."""
    require_int_at_least("view_samples", view_samples, 1)
    k = int(view_samples)
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    y = (i * k + j + 0.5) / (k * k) - 0.5
    x = (j * k + i + 0.5) / (k * k) - 0.5
    return np.stack([y.ravel(), x.ravel()], axis=1)


def sample_geometries(geometry: Geometry, display: Display, resolution: tuple[int, int],
                      view_samples: int) -> list[Geometry]:
    """``geometry`` once per sub-pixel point: its pixel grid shifted by the point's offset."""
    img_h, img_w = image_plane_size(geometry, display.height_mm, display.width_mm)
    pitch_y, pitch_x = img_h / resolution[0], img_w / resolution[1]
    base_y, base_x = geometry.image_shift_mm
    return [replace(geometry, image_shift_mm=(base_y + dy * pitch_y, base_x + dx * pitch_x))
            for dy, dx in sample_offsets(view_samples)]


def row_blocks(rows: Iterable[int], row_bytes: int, block_bytes: int = VIEW_BLOCK_BYTES
               ) -> list[list[int]]:
    """``rows`` (view rows, or view columns) in consecutive blocks of at most ``block_bytes``
    (at least one row each), a row taking ``row_bytes``."""
    rows = list(rows)
    step = max(1, int(block_bytes) // max(1, int(row_bytes)))
    return [rows[k:k + step] for k in range(0, len(rows), step)]


def render_views(printed: PrintedLayers, geometry: Geometry, views: tuple[int, int],
                 resolution: tuple[int, int], view_rows: Iterable[int], view_cols: Iterable[int],
                 view_samples: int = DEFAULT_VIEW_SAMPLES) -> np.ndarray:
    """The views ``view_rows × view_cols`` of the printed layers: ``(rows, cols, S, T, C)``
    float32.

    Every view pixel is the mean transmittance of its ``view_samples²`` rays, each traced
    exactly through the stack, one sub-pixel point per kernel call (summed in float32, in the
    first sample's array). A call resamples the layers once for each view column it renders,
    so the views of whole columns (:func:`as_printed_columns`) cost the least per view.
    """
    rows, cols = list(view_rows), list(view_cols)
    subs = sample_geometries(geometry, printed.display, resolution, view_samples)
    # the 2-D kernels whatever the block (a single view row would take the row kernels,
    # whose exponential rounds differently in the last bit): the same views in any blocks
    return _sample_mean((make_projector(select_views(geo, rows, cols, views), printed.display,
                                        (len(rows), len(cols)), resolution,
                                        printed.interpolation,  # type: ignore[arg-type]
                                        kind="matrix-free-2d", refraction="exact")
                         for geo in subs),
                        printed.absorbance)


def as_printed_columns(printed: PrintedLayers, geometry: Geometry, views: tuple[int, int],
                       resolution: tuple[int, int], view_samples: int = DEFAULT_VIEW_SAMPLES,
                       block_bytes: int = VIEW_BLOCK_BYTES
                       ) -> Iterator[tuple[slice, np.ndarray]]:
    """Render the printed layers a block of whole view columns at a time: yields ``(columns,
    (U, len(columns), S, T, C) float32)``, ``columns`` a slice of the view columns, left to
    right; a block holds at most ``block_bytes`` of float32 views (at least one column).

    The least work per view (:func:`render_views`: each column's layers are resampled once per
    sub-pixel point); the views are the same whatever the blocks.
    """
    u_count, v_count = views
    chans = printed.absorbance.shape[3]
    column_bytes = u_count * resolution[0] * resolution[1] * chans * 4
    for block in row_blocks(range(v_count), column_bytes, block_bytes):
        yield (slice(block[0], block[-1] + 1),
               render_views(printed, geometry, views, resolution, range(u_count), block,
                            view_samples))


def as_printed_blocks(printed: PrintedLayers, geometry: Geometry, views: tuple[int, int],
                      resolution: tuple[int, int], view_samples: int = DEFAULT_VIEW_SAMPLES,
                      block: int = 1) -> Iterator[tuple[int, list[int], np.ndarray]]:
    """Render the printed layers ``block`` views of a view row at a time, for views too large
    for :func:`as_printed_columns`' view columns: yields ``(i, columns, (len(columns), S, T, C)
    float32)``, row-major.

    Each view is rendered on its own rays, so the views are those of :func:`as_printed_columns`;
    the generator holds nothing of a block once it is yielded (about 16 bytes per view value
    while it renders one).
    """
    u_count, v_count = views
    step = max(1, min(int(block), v_count))
    for i in range(u_count):
        for j0 in range(0, v_count, step):
            cols = list(range(j0, min(v_count, j0 + step)))
            acc = render_views(printed, geometry, views, resolution, [i], cols, view_samples)[0]
            yield i, cols, acc  # (nothing else of the block is held while the caller works)


def _sample_mean(projectors: Iterable, absorbance: np.ndarray) -> np.ndarray:
    """The mean of ``exp(−P_k absorbance)`` over the sub-pixel projectors ``P_k``, clipped to
    [0, 1], float32: the first sample's array holds the sum (``K² ≤ 256`` values in [0, 1]:
    ~1e-7 relative, far below an 8-bit step), the others added into it
    (:meth:`~optimize.projectors.base.Projector.add_emitted`: in the kernel, for the separable
    projector), each projector built only when its sample is traced (``projectors`` may be a
    generator)."""
    acc: np.ndarray | None = None
    count = 0
    for proj in projectors:
        if acc is None:
            acc = proj.emitted(absorbance)
        else:
            proj.add_emitted(absorbance, acc)
        count += 1
        del proj
    if acc is None:
        raise ValueError("no sub-pixel sample to trace")
    acc *= np.float32(1.0 / count)
    return np.clip(acc, 0.0, 1.0, out=acc)


def simulate_as_printed(display: Display, transmittance: np.ndarray, geometry: Geometry,
                        views: tuple[int, int], resolution: tuple[int, int],
                        model: PrintModel = PrintModel(), name: str = "as printed") -> LightField:
    """The light field the printed, assembled display emits for ``views × resolution``.

    Parameters
    ----------
    display
        The display the masks were solved for (layer size, depths, stack).
    transmittance
        The masks to print, ``(N, H, W, C)`` in ``(0, 1]`` (``layers.npz``).
    geometry
        Which rays to render (the input's geometry, or new camera positions or angles).
    views, resolution
        ``(U, V)`` and ``(S, T)`` of the rendered light field.
    model
        The print model (view samples, ink spread, printed values).
    name
        Name of the returned light field.
    """
    printed = printed_layers(display, transmittance, model)
    chans = printed.absorbance.shape[3]
    out = np.empty((*views, *resolution, chans), dtype=np.float32)
    for cols, block in as_printed_columns(printed, geometry, views, resolution,
                                          model.view_samples):
        out[:, cols] = block
    return LightField(out, geometry, name=name)
