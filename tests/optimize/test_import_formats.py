"""Each format loads from a fixture the test writes: values, view order, colour, geometry."""

from __future__ import annotations

import numpy as np
import pytest

from optimize.formats import detect_format, open_light_field, write_npz
from optimize.formats.hci import geometry_values
from optimize.formats.imagefile import read_image
from optimize.formats.quilt import assemble_quilt
from optimize.io import load_light_field
from optimize.lightfield import LightField, ObliqueGeometry, PerspectiveGeometry
from tests.import_support import (
    encode,
    scene_data,
    stanford_name,
    write_folder,
    write_hci,
    write_image,
    write_pfm,
)

GEO = ObliqueGeometry(10.0, 12.0)
Q8 = 1.5 / 255  # worst sRGB 8-bit quantisation step in linear units is below this


def test_mid_grey_128_is_linear_0_2158_and_export_inverts_it(tmp_path):
    from optimize.colour import to_uint8_srgb

    write_image(tmp_path / "g.png", np.full((4, 4, 3), 128, np.uint8))
    v = read_image(tmp_path / "g.png")
    assert v.mean() == pytest.approx(0.2158, abs=1e-4)
    assert np.all(to_uint8_srgb(v) == 128)
    assert read_image(tmp_path / "g.png", linear=True).mean() == pytest.approx(128 / 255, abs=1e-6)


@pytest.mark.parametrize(("suffix", "bits", "tol"), [
    (".png", 8, Q8), (".png", 16, 2e-5), (".tif", 16, 2e-5), (".tif", 8, Q8)])
def test_folder_pixel_formats_round_trip(tmp_path, suffix, bits, tol):
    data = scene_data()
    folder = write_folder(tmp_path / "v", data, name=lambda i, j, n: f"v{n:02d}{suffix}", bits=bits)
    lazy = open_light_field(folder, grid=(3, 4))
    assert lazy.format == "folder" and lazy.source.stored_format == f"{bits}-bit"
    lf = lazy.materialise(GEO)
    assert lf.data.shape == data.shape
    np.testing.assert_allclose(lf.data, data, atol=tol)


def test_16_bit_is_not_truncated_to_8(tmp_path):
    data = scene_data()
    folder = write_folder(tmp_path / "v", data, bits=16)
    lf = load_light_field(folder, GEO, grid=(3, 4))
    lf8 = load_light_field(write_folder(tmp_path / "w", data), GEO, (3, 4))
    err8 = np.abs(lf8.data - data).max()
    assert np.abs(lf.data - data).max() < err8 / 20


def test_pfm_float_views_are_linear_and_upright(tmp_path):
    data = scene_data("oblique-grey")
    folder = write_folder(tmp_path / "p", data, name=lambda i, j, n: f"v{n:02d}.pfm")
    lf = load_light_field(folder, GEO, grid=(3, 4))
    np.testing.assert_array_equal(lf.data, data)  # bit-exact, not flipped, not sRGB-decoded
    write_pfm(tmp_path / "rgb.pfm", scene_data()[0, 0])
    np.testing.assert_array_equal(read_image(tmp_path / "rgb.pfm"), scene_data()[0, 0])


def test_exr_reports_clearly_when_opencv_lacks_openexr(tmp_path):
    import cv2

    if "OpenEXR:                     YES" in cv2.getBuildInformation():
        pytest.skip("this OpenCV reads EXR; the missing-codec message does not apply")
    (tmp_path / "v.exr").write_bytes(b"v/1\x01" + bytes(60))
    with pytest.raises(ValueError, match=r"v\.exr: cannot read image \(this OpenCV build has "
                                         r"no OpenEXR"):
        read_image(tmp_path / "v.exr")


def test_alpha_is_composited_over_white_and_grey_promoted(tmp_path):
    rgba = np.zeros((4, 4, 4), np.uint8)
    rgba[..., 3] = 0  # fully transparent black → white backlight
    rgba[:2, :, 3] = 255  # top half opaque black
    write_image(tmp_path / "a.png", rgba)
    v = read_image(tmp_path / "a.png")
    assert v.shape == (4, 4, 3)
    np.testing.assert_allclose(v[2:], 1.0)
    np.testing.assert_allclose(v[:2], 0.0)
    folder = tmp_path / "mix"
    folder.mkdir()
    write_image(folder / "a.png", np.full((4, 4, 1), 128, np.uint8))
    write_image(folder / "b.png", np.full((4, 4, 3), 255, np.uint8))
    lazy = open_light_field(folder, grid=(1, 2))
    assert lazy.channels == 3
    w = lazy.read_window()
    np.testing.assert_allclose(w[0, 0], 0.2158, atol=1e-4)
    assert np.all(w[0, 1] == 1.0)


def test_folder_invert_and_transpose(tmp_path):
    data = scene_data(views=(2, 3))
    folder = write_folder(tmp_path / "v", data)
    base = open_light_field(folder, grid=(2, 3)).read_window()
    inv = open_light_field(folder, grid=(2, 3), invert_u=True, invert_v=True).read_window()
    np.testing.assert_array_equal(inv, base[::-1, ::-1])
    tr = open_light_field(folder, grid=(3, 2), transpose=True).read_window()
    flat = base.reshape(6, *base.shape[2:])  # files in name order
    for n in range(6):  # column-major: file n is view (n % 3, n // 3)
        np.testing.assert_array_equal(tr[n % 3, n // 3], flat[n])


def test_stanford_rows_and_columns_from_names_and_camera_positions(tmp_path):
    data = scene_data(views=(3, 4))
    folder = write_folder(tmp_path / "s", data, name=stanford_name)
    # a name that sorts out of grid order must still land at its row/column
    (folder / stanford_name(1, 2, 0)).rename(folder / "out_01_02_90.000000_224.000000.png")
    assert detect_format(folder) == "stanford"
    lazy = open_light_field(folder)
    assert lazy.views == (3, 4)
    np.testing.assert_allclose(lazy.read_window(), data, atol=Q8)
    assert lazy.hint is not None and lazy.hint.complete() is None  # no camera distance
    v = lazy.hint.values
    np.testing.assert_allclose(v["camera_y_mm"], [10, 0, -10])  # 100 - 10 i, centred
    np.testing.assert_allclose(v["camera_x_mm"], [-18, -6, 6, 18])  # 200 + 12 j, centred
    assert v["baseline_mm"] == [20.0, 36.0]
    assert not lazy.warnings
    (folder / "out_01_02_90.000000_224.000000.png").rename(folder / "out_01_02_80_224.png")
    assert "deviate" in open_light_field(folder).warnings[0]


def test_hci_geometry_from_parameters_cfg_by_hand():
    # f = 100 mm, sensor 35 mm, D = 3.5 m, 9×9 cameras 50 mm apart, 512×384 px (sensor spans the
    # longer side): camera distance 3500 mm, baseline 8 × 50 = 400 mm, image plane
    # 35 × 3500 / 100 = 1225 mm wide and 1225 × 384 / 512 = 918.75 mm high.
    g = geometry_values({"focal_length_mm": 100, "sensor_size_mm": 35, "focus_distance_m": 3.5,
                         "image_resolution_x_px": 512, "image_resolution_y_px": 384,
                         "num_cams_x": 9, "num_cams_y": 9, "baseline_mm": 50})
    assert g["camera_distance_mm"] == pytest.approx(3500)
    assert g["baseline_mm"] == pytest.approx([400, 400])
    assert g["image_size_mm"] == pytest.approx([918.75, 1225])


def test_hci_disparity_matches_the_benchmark_formula():
    # A point at distance Z from the cameras: its image moves between neighbouring views by
    # b f W / w_s (1/D - 1/Z) px (HCI). Check with the geometry's own ray model.
    from optimize.display import Display
    from optimize.rays import crossings

    g = PerspectiveGeometry(baseline_y_mm=0.0, baseline_x_mm=400.0, camera_distance_mm=3500.0,
                            image_size_mm=(1225.0, 1225.0))
    z_point = 2500.0  # mm from the camera plane → z = 3500 - 2500 = 1000 mm in front of the plane
    disp = Display(layers=1, rows=4, cols=512, height_mm=1225, width_mm=1225, thickness_mm=1,
                   depths_mm=(3500.0 - z_point,))
    _, x = crossings(g, disp, (1, 9), (4, 512))  # (V, P, T): where each pixel's ray meets z
    pitch = 1225 / 512
    # the pixel whose ray hits x = 0 on the point's plane, per view, in pixels
    hit = [np.interp(0.0, x[j, 0], np.arange(512)) for j in range(9)]
    expected = 50 * 100 * 512 / 35 * (1 / 3500 - 1 / z_point)
    # a point nearer than D moves left on the image plane as the camera moves right:
    # b (1 - D/Z) mm per camera step = -20 mm, i.e. the (negative) HCI disparity in pixels
    assert np.diff(hit) == pytest.approx(np.full(8, expected), rel=1e-3)
    assert expected * pitch == pytest.approx(50 * (1 - 3500 / z_point))


def test_hci_folder_loads_with_geometry_and_no_options(tmp_path):
    data = scene_data(views=(3, 3))
    folder = write_hci(tmp_path / "hci", data)
    assert detect_format(folder) == "hci"
    lf = load_light_field(folder)
    np.testing.assert_allclose(lf.data, data, atol=Q8)
    g = lf.geometry
    assert isinstance(g, PerspectiveGeometry)
    assert (g.baseline_y_mm, g.baseline_x_mm, g.camera_distance_mm) == (100, 100, 3500)
    assert g.image_size_mm == pytest.approx((1225 * 12 / 16, 1225))


def test_quilt_import_order_bottom_left_first(tmp_path):
    data = scene_data(views=(1, 6))
    views = encode(data[0])
    quilt = assemble_quilt(views, 3, 2)
    # view 0 is bottom left, view 3 top left
    np.testing.assert_array_equal(quilt[12:, :16], views[0])
    np.testing.assert_array_equal(quilt[:12, :16], views[3])
    write_image(tmp_path / "scene_qs3x2a1.3333.png", quilt)
    lazy = open_light_field(tmp_path / "scene_qs3x2a1.3333.png")
    assert lazy.format == "quilt" and lazy.views == (1, 6) and lazy.resolution == (12, 16)
    assert not lazy.warnings
    np.testing.assert_allclose(lazy.read_window(), data, atol=Q8)


def test_npz_round_trip_is_bit_exact_with_geometry(tmp_path):
    data = scene_data()
    geo = PerspectiveGeometry(30.0, 40.0, 250.0, (45.0, 60.0), camera_x_mm=(-20, -5, 5, 20))
    lf = LightField(data, geo, name="x")
    side = write_npz(tmp_path / "lf.npz", lf)
    assert side.name == "lf.json"
    back = load_light_field(tmp_path / "lf.npz")
    assert back.data.tobytes() == lf.data.tobytes()
    assert back.geometry == geo


def test_npy_is_memory_mapped_and_windows_match(tmp_path):
    data = scene_data()
    np.save(tmp_path / "a.npy", data)
    lazy = open_light_field(tmp_path / "a.npy")
    assert lazy.details["memory_mapped"]
    np.testing.assert_array_equal(lazy.read_window((2, 7), (3, 11)), data[:, :, 2:7, 3:11])
    np.testing.assert_array_equal(lazy.read_window((2, 7), (0, 16)), data[:, :, 2:7])
