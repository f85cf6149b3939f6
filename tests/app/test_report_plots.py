"""The report's pictures without matplotlib: the colour maps are matplotlib's to the byte,
the plots (Pillow) show their data, and the output stage writes the same views whatever its
blocks of view rows (issue 17)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image

from layered3d import colormaps, images, rasterplot
from layered3d.pipeline import SolveSettings, run_optimize
from optimize.scenes import sample_scene


@pytest.mark.parametrize("name", ["inferno", "viridis"])
def test_colour_maps_are_matplotlibs(name):
    from matplotlib import colormaps as mpl

    rng = np.random.default_rng(1)
    for dtype in (np.float32, np.float64):
        x = np.concatenate([rng.uniform(0, 1, 5000), np.linspace(0, 1, 1025),
                            [0.0, 1.0, 255 / 256, 1 / 256, np.nextafter(1.0, 0.0)]])
        x = x.astype(dtype)
        want = np.round(mpl[name](x)[..., :3] * 255).astype(np.uint8)
        np.testing.assert_array_equal(colormaps.apply(name, x), want)
    assert colormaps.apply(name, np.array([np.nan])).tolist() == [[0, 0, 0]]
    with pytest.raises(ValueError, match="floats"):
        colormaps.apply(name, np.array([1]))
    with pytest.raises(ValueError, match="unknown colour map"):
        colormaps.table("jet")


def test_error_maps_are_the_colours_matplotlib_gave():
    from matplotlib import colormaps as mpl

    err = np.random.default_rng(2).uniform(0, 0.4, (16, 16)).astype(np.float32)
    want = np.round(mpl["inferno"](np.clip(err / 0.25, 0, 1))[..., :3] * 255).astype(np.uint8)
    np.testing.assert_array_equal(images.error_colours(err), want)


def test_nice_ticks_and_their_labels():
    assert rasterplot.nice_ticks(0.0, 4.0) == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0]
    assert rasterplot.nice_ticks(8.2, 23.6, 8) == [10.0, 12.0, 14.0, 16.0, 18.0, 20.0, 22.0]
    assert rasterplot.nice_ticks(0.0, 0.25, 7) == pytest.approx([0, 0.05, 0.1, 0.15, 0.2, 0.25])
    for lo, hi in ((0.0, 1e-4), (-3.0, 170.0), (21.38, 23.64), (0.0, 1e6)):
        ticks = rasterplot.nice_ticks(lo, hi, 8)
        assert 2 <= len(ticks) <= 8 and lo - 1e-12 <= ticks[0] and ticks[-1] <= hi + 1e-9
    assert rasterplot.nice_ticks(3.0, 3.0) == [3.0]
    assert rasterplot.tick_text([0.0, 0.5, 1.0]) == ["0.0", "0.5", "1.0"]
    assert rasterplot.tick_text([0.0, 0.05, 0.1]) == ["0.00", "0.05", "0.10"]
    assert rasterplot.tick_text([-2.0, 0.0, 2.0]) == ["\u22122", "0", "2"]


def _colour_pixels(path, rgb, tol=40) -> int:
    a = np.asarray(Image.open(path).convert("RGB")).astype(int)
    return int(np.count_nonzero(np.abs(a - np.array(rgb)).sum(axis=2) < tol))


def test_the_psnr_plot_shows_the_curve_the_star_and_the_iterations(tmp_path):
    path = tmp_path / "p.png"
    secs = [0.1 * k for k in range(21)]
    psnr = [10 + 12 * (1 - math.exp(-k / 4)) for k in range(21)]
    rasterplot.plot_history(path, secs, psnr, ([0.0, 1.0, 2.0], ["0", "10", "20"]), 21.5)
    img = Image.open(path)
    assert img.size == (660, 396) and img.mode == "RGB"
    assert _colour_pixels(path, rasterplot.BLUE) > 300  # the line and its dots
    assert _colour_pixels(path, rasterplot.RED) > 60  # the star and its legend entry
    without = tmp_path / "q.png"
    rasterplot.plot_history(without, secs, psnr, ([], []), None)
    assert _colour_pixels(without, rasterplot.RED) == 0
    # the curve rises to the right: its blue pixels' mean height is in the upper half
    a = np.asarray(Image.open(without).convert("RGB")).astype(int)
    ys, _xs = np.nonzero(np.abs(a - np.array(rasterplot.BLUE)).sum(axis=2) < 40)
    assert ys.mean() < 396 / 2
    # degenerate histories draw too: one entry, flat, non-finite values
    for s, p in (([0.0], [12.0]), ([0.0, 1.0], [5.0, 5.0]), ([0.0, 1.0, 2.0], [5.0, math.inf, 7.0])):
        rasterplot.plot_history(tmp_path / "d.png", s, p, ([0.0], ["0"]), float("nan"))
        assert Image.open(tmp_path / "d.png").size == (660, 396)


def test_the_per_view_map_shows_the_best_view_brightest(tmp_path):
    table = np.full((3, 5), 20.0)
    table[1, 4] = 30.0  # one view much better: yellow; the rest dark violet
    path = tmp_path / "v.png"
    rasterplot.plot_view_psnr(path, table.tolist())
    a = np.asarray(Image.open(path).convert("RGB")).astype(int)
    assert a.shape == (396, 462, 3)
    top, low = colormaps.table("viridis")[255], colormaps.table("viridis")[0]
    yellow = np.abs(a - top.astype(int)).sum(axis=2) < 6
    violet = np.abs(a - low.astype(int)).sum(axis=2) < 6
    assert violet.sum() > 8 * yellow.sum() > 0  # 14 cells against 1 (the colour bar has both)
    _ys, xs = np.nonzero(yellow)
    assert xs.max() > 200  # the right-hand cell and the bar's top
    for shape in ((1, 9), (9, 1), (17, 17)):
        rasterplot.plot_view_psnr(path, np.random.default_rng(0).uniform(20, 30, shape).tolist())
    rasterplot.plot_view_psnr(path, [[25.0, 25.0]])  # constant: still a range
    with pytest.raises(ValueError, match="non-empty"):
        rasterplot.plot_view_psnr(path, [])


def test_the_error_scale_shows_inferno_left_to_right(tmp_path):
    path = tmp_path / "s.png"
    images.write_colour_bar(path)
    a = np.asarray(Image.open(path).convert("RGB")).astype(int)
    assert a.shape == (99, 462, 3)
    row = a[32, 30:410]  # across the bar
    lut = colormaps.table("inferno")[:256].astype(int)
    nearest = [int(np.argmin(np.abs(lut - px).sum(axis=1))) for px in row[::20]]
    assert nearest == sorted(nearest) and nearest[0] < 20 and nearest[-1] > 230


def test_the_output_stage_writes_the_same_views_in_any_blocks(tmp_path, monkeypatch):
    scene = sample_scene("perspective-rgb", (5, 3), (12, 12))
    settings = SolveSettings(iterations=3, interpolation="nearest")

    def run(out):
        return run_optimize(scene.light_field, scene.display, settings, out, scene="s",
                            input_desc="sample")

    whole = run(tmp_path / "whole")
    import layered3d.pipeline as pipeline

    monkeypatch.setattr(pipeline, "VIEW_BLOCK_BYTES", 1)  # one view row a block
    rows = run(tmp_path / "rows")
    for key in ("psnr_as_printed_db", "psnr_model_db", "per_view_psnr_as_printed_db",
                "per_view_rmse_model", "psnr_as_printed_srgb_db"):
        assert whole[key] == rows[key], key
    for name in ("views/sim_r02_c01.png", "views/error_r04_c02.png", "views/input_r02_c00.png",
                 "views/parallax.png", "views/parallax_input.png", "layer_00.png"):
        a, b = Image.open(tmp_path / "whole" / name), Image.open(tmp_path / "rows" / name)
        for k in range(getattr(a, "n_frames", 1)):
            a.seek(k)
            b.seek(k)
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
    assert getattr(Image.open(tmp_path / "whole" / "views/parallax.png"), "n_frames", 1) == 4 + 8
    saved = json.loads((tmp_path / "whole" / "metrics.json").read_text())
    assert saved["per_view_psnr_as_printed_db"] == whole["per_view_psnr_as_printed_db"]
