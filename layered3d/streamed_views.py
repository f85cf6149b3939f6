"""The output stage of a light field streamed from disk: views, error maps and errors a few
views at a time, each compared image band by image band.

:func:`layered3d.pipeline.write_views` renders blocks of whole view rows against the input in
memory; here the input stays on disk (:class:`optimize.streamed.StreamedLightField`) and a
view row may be larger than the memory budget. The plan says how many views of a row fit
(:attr:`optimize.plan.Plan.output_views`): those are rendered as printed and by the solver's
model, their input views are read from the file, and everything derived from them (squared
errors in linear light and in sRGB, the error map, the 8-bit PNG images) is computed one band
of image rows at a time, so no float64 or colour-mapped temporary the size of a view exists.
The files written and the numbers returned are those of ``write_views`` (the same per-view
renderings, the same elementwise image conversions; sums of squares added band by band).
"""

from __future__ import annotations

import math
from concurrent.futures import Executor
from pathlib import Path

import numpy as np

from layered3d import images
from layered3d.pipeline import WrittenViews, report_views, view_writes
from optimize.as_printed import PrintModel, as_printed_blocks, printed_layers
from optimize.colour import linear_to_srgb, srgb_to_uint8
from optimize.display import Display
from optimize.metrics import error_map, psnr_from_mse
from optimize.projectors import Projector
from optimize.streamed import StreamedLightField

#: Light field values per image band compared at a time (float32: 4 MB).
BAND_VALUES = 2**20


def _squared_error(a: np.ndarray, b: np.ndarray) -> float:
    """Sum of squared differences, float32 differences summed in float64 (as
    :func:`optimize.metrics.per_view_metrics` takes its means)."""
    d = np.subtract(a, b, dtype=np.float32)
    return float(np.sum(np.square(d, out=d), dtype=np.float64))


def _band_rows(width: int, channels: int) -> int:
    return max(1, BAND_VALUES // max(1, width * channels))


class _ViewImages:
    """A view's 8-bit images (simulated sRGB, error map colours, input sRGB), filled band by band."""

    def __init__(self, shape: tuple[int, int], channels: int, with_input: bool) -> None:
        self.sim = np.empty((*shape, channels), np.uint8)
        self.error = np.empty((*shape, 3), np.uint8)
        self.input = np.empty((*shape, channels), np.uint8) if with_input else None


def write_views_streamed(proj: Projector, alpha: np.ndarray, light_field: StreamedLightField,
                         views_dir: Path, *, display: Display, geometry,
                         transmittance: np.ndarray, print_model: PrintModel,
                         pool: Executor | None = None, block: int = 1,
                         ) -> tuple[WrittenViews, float]:
    """Simulate every view as printed, write it with its error map (and the input for the
    report's views), and return what :func:`layered3d.pipeline.write_views` returns (per-view
    errors, parallax frames) and the mean squared error of clear layers (every ray 1).

    ``block`` views of a view row are rendered at a time and their input views read from
    ``light_field``'s file; the PNGs are encoded on ``pool``'s threads while the next block
    renders (at most two blocks in flight). ``transmittance`` is only made into the printed
    layers (pass a copy the caller does not keep, so it is freed); ``alpha`` and
    ``transmittance`` may hold one channel for a grey light field (the views are repeated to
    the light field's channels).
    """
    u_count, v_count, s_count, t_count, channels = light_field.shape
    errors = [np.empty((u_count, v_count)) for _ in range(6)]
    path = set(images.parallax_path((u_count, v_count)))
    shown_views = set(report_views((u_count, v_count))) | path
    printed = printed_layers(display, transmittance, print_model)
    del transmittance
    band = _band_rows(t_count, channels)
    pixels = s_count * t_count * channels
    clear = 0.0

    def full(a: np.ndarray) -> np.ndarray:
        return np.repeat(a, channels, axis=-1) if a.shape[-1] != channels else a

    with view_writes(pool) as writes:
        for i, cols, rendered in as_printed_blocks(printed, geometry, (u_count, v_count),
                                                   (s_count, t_count), print_model.view_samples,
                                                   block=block):
            model = proj.restrict_views(np.array([i]), np.array(cols)).emitted(alpha)[0]
            inputs = light_field.views_block(i, cols)
            for k, j in enumerate(cols):
                out = _ViewImages((s_count, t_count), channels, (i, j) in shown_views)
                sums = np.zeros(4)
                for r0 in range(0, s_count, band):
                    rows = slice(r0, min(s_count, r0 + band))
                    sim, ref, mod = full(rendered[k, rows]), inputs[k, rows], full(model[k, rows])
                    sim_srgb, ref_srgb = linear_to_srgb(sim), linear_to_srgb(ref)
                    sums += (_squared_error(mod, ref), _squared_error(sim, ref),
                             _squared_error(sim_srgb, ref_srgb),
                             float(np.sum((1.0 - ref.astype(np.float64)) ** 2)))
                    out.sim[rows] = srgb_to_uint8(sim_srgb)
                    out.error[rows] = images.error_colours(error_map(sim, ref))
                    if out.input is not None:
                        out.input[rows] = srgb_to_uint8(ref_srgb)
                mse = sums / pixels
                for n, value in enumerate(mse[:3]):
                    errors[2 * n][i, j] = math.sqrt(value)
                    errors[2 * n + 1][i, j] = psnr_from_mse(float(value))
                clear += float(mse[3])
                writes.write((i, j), views_dir, out.sim, out.error, out.input, (i, j) in path)
            del model, inputs, rendered
            writes.end_block()
        return writes.finish(errors), clear / (u_count * v_count)
