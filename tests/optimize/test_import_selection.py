"""Selection (views From/Step/To, crop, area downsampling), its geometry, and lazy windows."""

from __future__ import annotations

import numpy as np
import pytest

from optimize.formats import AxisRange, open_light_field
from optimize.formats.selection import area_downsample, scale_geometry
from optimize.lightfield import ObliqueGeometry, PerspectiveGeometry
from optimize.rays import crossings
from tests.import_support import scene_data
from tests.support import small_display


def _npy(tmp_path, data):
    np.save(tmp_path / "a.npy", data)
    return open_light_field(tmp_path / "a.npy")


def test_axis_range_is_inclusive_like_the_gui():
    assert AxisRange.parse("1:2:7").indices(9).tolist() == [1, 3, 5, 7]
    assert AxisRange.parse(":3:").indices(9).tolist() == [0, 3, 6]
    assert AxisRange.parse("2:4").indices(9).tolist() == [2, 3, 4]
    with pytest.raises(ValueError, match="outside"):
        AxisRange.parse("0:1:9").indices(9)
    with pytest.raises(ValueError, match="FROM:STEP:TO"):
        AxisRange.parse("1:2:3:4")


def test_views_crop_and_downsample_match_numpy(tmp_path):
    data = scene_data(views=(5, 6), res=(24, 32))
    lazy = _npy(tmp_path, data).select(AxisRange(1, 2, 4), AxisRange(None, 1, 2), (3, 20, 4, 30), 2)
    assert lazy.views == (2, 3) and lazy.resolution == (8, 13)  # crop 17×26 trimmed to 16×26
    block = data[1:4:2, 0:3, 3:19, 4:30]
    expected = block.reshape(2, 3, 8, 2, 13, 2, 3).mean(axis=(3, 5))
    np.testing.assert_allclose(lazy.read_window(), expected, atol=1e-6)
    np.testing.assert_allclose(lazy.read_window((2, 5), (1, 9)), expected[:, :, 2:5, 1:9],
                               atol=1e-6)
    # selections compose: select again on the selection
    again = lazy.select(AxisRange(1, 1, 1), None, (0, 8, 2, 12), 2)
    np.testing.assert_allclose(again.read_window(),
                               area_downsample(expected[1:2, :, 0:8, 2:12], 2), atol=1e-6)


def test_area_downsampling_suppresses_aliasing():
    # a stripe pattern at 0.75 cycles/px aliases to 0.25 cycles/px if decimated by 2 without a
    # prefilter; area averaging attenuates it strongly
    x = np.arange(64)
    img = (0.5 + 0.5 * np.cos(2 * np.pi * 0.375 * x))[None, :, None] * np.ones((4, 1, 1))
    naive = img[:, ::2]
    averaged = area_downsample(img.astype(np.float32), 2)
    assert np.ptp(naive) > 0.9
    assert np.ptp(averaged) < 0.8 * np.ptp(naive)


def test_downsampling_averages_linear_light(tmp_path):
    data = np.zeros((1, 1, 2, 2, 1), np.float32)
    data[..., 0, 0, 0] = 1.0
    lazy = _npy(tmp_path, data).select(downsample=2)
    assert lazy.read_window()[0, 0, 0, 0, 0] == pytest.approx(0.25)


def test_geometry_follows_view_selection_and_crop(tmp_path):
    data = scene_data(views=(3, 5), res=(20, 40))
    geo = PerspectiveGeometry(20.0, 40.0, 300.0, (40.0, 80.0))  # 2 mm pixels
    lazy = _npy(tmp_path, data).select(AxisRange(0, 1, 1), AxisRange(1, 2, 3), (10, 20, 0, 10))
    g = lazy.geometry(geo)
    # full cameras: y -10, 0, 10; x -20, -10, 0, 10, 20. Crop centre: row 15, col 5 → 5 rows
    # below and 15 columns left of the centre (10 mm down, 30 mm left): cameras move by −offset
    np.testing.assert_allclose(g.camera_y_mm, [-10 - 10, 0 - 10])
    np.testing.assert_allclose(g.camera_x_mm, [-10 + 30, 10 + 30])
    assert g.image_size_mm == (20.0, 20.0)
    assert (g.baseline_y_mm, g.baseline_x_mm) == (10.0, 20.0)
    # the rays of the cropped light field are the rays of those pixels of the full one
    disp = small_display(layers=2)
    y_full, x_full = crossings(geo, disp, (3, 5), (20, 40))
    y_sel, x_sel = crossings(g, disp, (2, 2), (10, 10))
    np.testing.assert_allclose(y_sel + 10, y_full[0:2, :, 10:20], atol=1e-9)  # shifted frame
    np.testing.assert_allclose(x_sel - 30, x_full[1:4:2, :, 0:10], atol=1e-9)
    obl = lazy.geometry(ObliqueGeometry(10.0, 20.0, (40.0, 80.0)))
    np.testing.assert_allclose(obl.angle_x_deg, [-5, 5])
    assert obl.image_size_mm == (20.0, 20.0)


def test_scaling_geometry_keeps_ray_directions():
    g = PerspectiveGeometry(100.0, 400.0, 3500.0, (918.75, 1225.0))
    s = scale_geometry(g, 0.1)
    assert s.camera_distance_mm == pytest.approx(350)
    assert s.image_size_mm == pytest.approx((91.875, 122.5))
    assert s.baseline_x_mm / s.camera_distance_mm == pytest.approx(
        g.baseline_x_mm / g.camera_distance_mm)


def test_folder_window_reads_only_the_window(tmp_path):
    from tests.import_support import write_folder

    data = scene_data(views=(2, 2), res=(12, 16))
    lazy = open_light_field(write_folder(tmp_path / "v", data), grid=(2, 2))
    full = lazy.read_window()
    np.testing.assert_array_equal(lazy.read_window((3, 9), (5, 12)), full[:, :, 3:9, 5:12])
    views = list(lazy.iter_views())
    assert len(views) == 4 and views[3][2].shape == (12, 16, 3)
