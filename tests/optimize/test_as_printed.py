"""The as-printed model: printed squares, a bundle of rays per view pixel averaged in
transmittance, the ink spread on a print raster, the printed values of the tone curve."""

from __future__ import annotations

import numpy as np
import pytest

from fab.print_model import print_model, realised_transmittance
from fab.profile import load_profile
from optimize.as_printed import PrintModel, printed_layers, simulate_as_printed
from optimize.display import Display
from optimize.lightfield import ObliqueGeometry, PerspectiveGeometry
from optimize.metrics import psnr
from optimize.simulate import simulate
from optimize.stack import Slab, Stack


def _one_layer(z: float = 0.0, cols: int = 8) -> Display:
    return Display(layers=1, rows=1, cols=cols, height_mm=1.0, width_mm=float(cols),
                   thickness_mm=1.0, depths_mm=(z,))


def _stripes(cols: int = 8) -> np.ndarray:
    t = np.where(np.arange(cols) % 2 == 0, 0.1, 0.9).astype(np.float32)
    return t[None, None, :, None]


def test_one_ray_per_pixel_in_air_is_the_nearest_model():
    d = Display(layers=3, rows=12, cols=16, height_mm=24.0, width_mm=32.0, thickness_mm=6.0)
    t = np.random.default_rng(0).uniform(0.2, 1.0, (3, 12, 16, 3)).astype(np.float32)
    for geo in (PerspectiveGeometry(20.0, 30.0, 150.0), ObliqueGeometry(12.0, 16.0)):
        a = simulate(d, t, geo, (3, 3), (12, 16), "nearest").data
        b = simulate_as_printed(d, t, geo, (3, 3), (12, 16), PrintModel(1)).data
        np.testing.assert_array_equal(a, b)


def test_a_pixel_on_its_square_sees_that_square():
    # straight on, image pitch = layer pitch, layer on the image plane: every footprint is
    # exactly one printed square, whatever the number of rays
    d, t = _one_layer(), _stripes()
    for k in (1, 2, 5):
        v = simulate_as_printed(d, t, ObliqueGeometry(0.0, 0.0), (1, 1), (1, 8), PrintModel(k))
        np.testing.assert_allclose(v.data[0, 0, 0, :, 0], t[0, 0, :, 0], atol=1e-6)


def test_a_pixel_across_two_squares_averages_their_transmittance():
    # the layer half a pixel behind the image plane at tan θ = 1 / 2: every footprint covers
    # half of two neighbouring squares. Printed squares show the mean transmittance, 0.5 —
    # not the mean absorbance (sqrt(0.1 · 0.9) = 0.3), which the bilinear model shows
    d, t = _one_layer(z=-1.0, cols=8), _stripes(8)
    geo = ObliqueGeometry(0.0, 0.0, angle_y_deg=(0.0,), angle_x_deg=(float(np.degrees(np.arctan(0.5))),))
    printed = simulate_as_printed(d, t, geo, (1, 1), (1, 8), PrintModel(4)).data[0, 0, 0, 1:-1, 0]
    np.testing.assert_allclose(printed, 0.5, atol=1e-6)
    bilinear = simulate(d, t, geo, (1, 1), (1, 8), "bilinear").data[0, 0, 0, 1:-1, 0]
    np.testing.assert_allclose(bilinear, np.sqrt(0.09), atol=1e-6)


def test_the_bundle_averages_products_not_products_of_averages():
    # two layers of the same stripes, a pixel across two squares on both: the rays see
    # 0.1·0.1 or 0.9·0.9 (aligned), never 0.1·0.9; the mean is 0.41, not 0.5² = 0.25
    d = Display(layers=2, rows=1, cols=8, height_mm=1.0, width_mm=8.0, thickness_mm=1e-6,
                depths_mm=(-1.0, -1.0 + 1e-6))
    t = np.repeat(_stripes(8), 2, axis=0)
    geo = ObliqueGeometry(0.0, 0.0, angle_y_deg=(0.0,), angle_x_deg=(float(np.degrees(np.arctan(0.5))),))
    v = simulate_as_printed(d, t, geo, (1, 1), (1, 8), PrintModel(4)).data[0, 0, 0, 1:-1, 0]
    np.testing.assert_allclose(v, 0.5 * (0.01 + 0.81), atol=1e-5)


def test_more_rays_converge_to_the_pixel_integral():
    st = Stack.uniform(4, 3.0, "glass", cover=Slab(1.0, "glass"))
    d = Display(layers=4, rows=24, cols=24, height_mm=24.0, width_mm=24.0, thickness_mm=9.0, stack=st)
    t = np.random.default_rng(3).uniform(0.1, 1.0, (4, 24, 24, 1)).astype(np.float32)
    geo = PerspectiveGeometry(40.0, 40.0, 120.0)
    ref = simulate_as_printed(d, t, geo, (2, 2), (24, 24), PrintModel(12)).data
    errs = [psnr(simulate_as_printed(d, t, geo, (2, 2), (24, 24), PrintModel(k)).data, ref)
            for k in (1, 2, 3, 6)]
    assert errs[0] < errs[1] < errs[2] < errs[3]
    assert errs[3] - errs[0] > 10.0


def test_ink_spread_on_the_print_raster():
    d = Display(layers=1, rows=8, cols=8, height_mm=8.0, width_mm=8.0, thickness_mm=1.0)
    flat = np.full((1, 8, 8, 1), 0.4, np.float32)

    def box3(a):  # spreads absorbance over 3 raster pixels per axis (zero boundary: clear film)
        from scipy.ndimage import uniform_filter
        return uniform_filter(a, size=(1, 3, 3, 1), mode="constant")

    m = PrintModel(2, spread=box3, oversample=4)
    p = printed_layers(d, flat, m)
    assert p.absorbance.shape == (1, 32, 32, 1) and p.interpolation == "bilinear"
    # inside, a flat mask stays flat; at the sheet's edge the ink spreads onto clear film
    np.testing.assert_allclose(p.absorbance[0, 4:-4, 4:-4, 0], -np.log(0.4), rtol=1e-5)
    assert p.absorbance[0, 0, 16, 0] < -np.log(0.4) * 0.7
    v = simulate_as_printed(d, flat, ObliqueGeometry(0.0, 0.0), (1, 1), (8, 8), m).data
    np.testing.assert_allclose(v[0, 0, 2:-2, 2:-2, 0], 0.4, rtol=1e-4)
    with pytest.raises(ValueError, match="oversample > 1 needs an ink spread"):
        PrintModel(2, oversample=2)
    with pytest.raises(ValueError, match="view_samples must be at most"):
        PrintModel(17)
    with pytest.raises(ValueError, match="view_samples"):
        PrintModel(0)
    with pytest.raises(ValueError, match="transmittance must have shape"):
        printed_layers(d, flat[:, :4], m)


def test_printer_profile_prints_8_bit_values_through_its_tone_curve():
    prof = load_profile("generic-inkjet")
    t = np.linspace(prof.min_transmission, 1.0, 997, dtype=np.float32)[:, None]
    real = realised_transmittance(prof, t)
    # every printed value is one of the 256 the PDF can hold, and close to the request
    curve = prof.curves_for(1)[0]
    levels = curve.transmittance_for(np.arange(256) / 255.0)
    assert np.all(np.min(np.abs(real[:, 0, None] - levels[None, :]), axis=1) < 1e-6)
    assert np.max(np.abs(real - t)) < 0.02 and np.unique(real).size < 256
    d = Display(layers=2, rows=16, cols=16, height_mm=8.0, width_mm=8.0, thickness_mm=2.0)
    m = print_model(prof, d, 2)
    assert m.spread is not None and m.oversample > 1 and m.realised is not None
    assert "tone curve" in m.summary()["description"]


def test_masks_printed_on_a_finer_printer_grid_are_squares_of_its_pixels():
    """With ``printed_px`` the layers are printed on the printer's grid: 7 layer pixels on 17
    printer pixels (squares of 2 or 3) show exactly what those 17 pixels, given as layers of
    their own, show; the edges fall on printer pixel edges, not on the layer grid's."""
    coarse = Display(layers=2, rows=5, cols=7, height_mm=10.0, width_mm=14.0, thickness_mm=4.0)
    rng = np.random.default_rng(5)
    t = rng.uniform(0.1, 1.0, (2, 5, 7, 1)).astype(np.float32)
    iy = np.floor((np.arange(11) + 0.5) * 5 / 11).astype(int)
    ix = np.floor((np.arange(17) + 0.5) * 7 / 17).astype(int)
    fine_t = t[:, iy][:, :, ix]
    fine = Display(layers=2, rows=11, cols=17, height_mm=10.0, width_mm=14.0, thickness_mm=4.0)
    geo = ObliqueGeometry(8.0, 8.0)
    on_printer = simulate_as_printed(coarse, t, geo, (3, 3), (12, 16),
                                     PrintModel(2, printed_px=(11, 17))).data
    direct = simulate_as_printed(fine, fine_t, geo, (3, 3), (12, 16), PrintModel(2)).data
    np.testing.assert_array_equal(on_printer, direct)
    on_layers = simulate_as_printed(coarse, t, geo, (3, 3), (12, 16), PrintModel(2)).data
    assert not np.array_equal(on_layers, direct)  # 17/7 is no whole number: edges move
    p = printed_layers(coarse, t, PrintModel(2, printed_px=(11, 17)))
    assert p.absorbance.shape == (2, 11, 17, 1) and (p.display.rows, p.display.cols) == (11, 17)
    assert PrintModel(2, printed_px=(11, 17)).summary(coarse)["printed_px"] == [11, 17]
    with pytest.raises(ValueError, match="must not be coarser than the layers"):
        printed_layers(coarse, t, PrintModel(2, printed_px=(4, 17)))


def test_views_are_the_same_whatever_the_blocks_of_views():
    # several views per kernel call share the layers' resampling; every ray is the same
    # (column by column, in blocks, all at once, single view rows; air and glass,
    # perspective and oblique)
    from optimize.as_printed import as_printed_columns, render_views, row_blocks
    from optimize.scenes import sample_scene

    assert row_blocks(range(5), 10, 25) == [[0, 1], [2, 3], [4]]
    assert row_blocks(range(3), 100, 1) == [[0], [1], [2]]  # at least one row a block
    rng = np.random.default_rng(3)
    for name in ("perspective-grey", "oblique-rgb", "glass", "glass-oblique"):
        scene = sample_scene(name, (5, 3), (12, 10))
        lf, d = scene.light_field, scene.display
        t = rng.uniform(0.05, 1.0, (d.layers, d.rows, d.cols, lf.channels)).astype(np.float32)
        printed = printed_layers(d, t, PrintModel(2))
        column_bytes = 5 * 12 * 10 * lf.channels * 4
        runs = []
        for k in (1, 2, 3):
            whole = np.empty((5, 3, 12, 10, lf.channels), np.float32)
            blocks = list(as_printed_columns(printed, lf.geometry, lf.views, lf.resolution, 2,
                                             block_bytes=k * column_bytes))
            assert [c for c, _ in blocks] == [slice(j, min(3, j + k)) for j in range(0, 3, k)]
            for cols, block in blocks:
                whole[:, cols] = block
            runs.append(whole)
        for other in runs[1:]:
            for i in range(5):
                np.testing.assert_array_equal(runs[0][i], other[i], err_msg=f"{name} row {i}")
        for i in (3, 1):  # a single view row (the row kernels' layout) renders the same views
            row = render_views(printed, lf.geometry, lf.views, lf.resolution, [i], range(3), 2)
            np.testing.assert_array_equal(row[0], runs[0][i], err_msg=f"{name} row {i} alone")
