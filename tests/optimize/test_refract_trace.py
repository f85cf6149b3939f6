"""Exact Snell trace: one slab against the analytic shift, no TIR from air, image plane kept,
and the paraxial (d/n) model against the exact trace."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optimize.display import Display
from optimize.lightfield import ObliqueGeometry, PerspectiveGeometry
from optimize.rays import crossings
from optimize.refraction import exact_crossings, paraxial_error, refracted_tangent, trace_perspective
from optimize.stack import Slab, Stack

ANGLES = [0.0, 1.0, 10.0, 25.0, 33.3, 40.0]


def _slab_display(d_mm: float, n: float, cover: Slab | None = None) -> Display:
    """Two layers with one slab between them; the image plane on the front layer."""
    st = Stack.uniform(2, d_mm, n, cover=cover)
    return Display(layers=2, rows=8, cols=8, height_mm=200.0, width_mm=200.0,
                   thickness_mm=d_mm, stack=st, image_plane_mm=d_mm / 2.0)


@pytest.mark.parametrize("n", [1.0, 1.49, 1.52, 2.4])
@pytest.mark.parametrize("azimuth_deg", [0.0, 90.0, 30.0])
def test_one_slab_matches_the_analytic_lateral_shift(n, azimuth_deg):
    d_mm = 3.7
    disp = _slab_display(d_mm, n)
    phi = math.radians(azimuth_deg)
    for theta_deg in ANGLES:
        t = math.tan(math.radians(theta_deg))
        ty, tx = t * math.sin(phi), t * math.cos(phi)
        geo = ObliqueGeometry(0, 0, angle_y_deg=(math.degrees(math.atan(ty)),),
                              angle_x_deg=(math.degrees(math.atan(tx)),))
        y, x = exact_crossings(geo, disp, (1, 1), (3, 3))
        shift = np.hypot(y[..., 1] - y[..., 0], x[..., 1] - x[..., 0])
        want = d_mm * math.tan(math.asin(math.sin(math.radians(theta_deg)) / n))
        np.testing.assert_allclose(shift, want, rtol=0, atol=1e-9)
        # the shift keeps the ray's azimuth
        if theta_deg > 0:
            ang = np.arctan2(y[..., 1] - y[..., 0], x[..., 1] - x[..., 0])
            np.testing.assert_allclose(ang, phi, atol=1e-9)


def test_perspective_rays_obey_snell_at_every_interface():
    st = Stack((Slab(4.0, 1.52), Slab(3.0, 1.49)), cover=Slab(2.0, "glass"))
    disp = Display(layers=3, rows=8, cols=8, height_mm=60, width_mm=60, thickness_mm=7.0, stack=st)
    geo = PerspectiveGeometry(80.0, 120.0, 150.0)
    z = np.array([-3.5, 0.5, 3.5, 5.5, 60.0])  # layers, cover front, a plane in air
    y, x = exact_crossings(geo, disp, (3, 3), (5, 5), z=z)
    lat = np.hypot(np.diff(y, axis=-1), np.diff(x, axis=-1))
    tangents = lat / np.diff(z)  # per segment: gap 0, gap 1, cover, air
    sines = np.sin(np.arctan(tangents)) * np.array([1.52, 1.49, 1.52, 1.0])
    np.testing.assert_allclose(sines, sines[..., -1:] * np.ones(4), atol=1e-12)


def test_no_total_internal_reflection_for_rays_from_air():
    # Entering from air, sin θ' = sin θ / n < 1 for every n >= 1: tan θ' is finite and real,
    # even at grazing incidence; it is bounded by 1 / sqrt(n² − 1).
    t = np.array([0.0, 0.5, 1.0, 10.0, 1e3, 1e8])
    for n in (1.0, 1.0001, 1.33, 1.52, 4.0):
        tp = refracted_tangent(t, n)
        assert np.all(np.isfinite(tp))
        sin_in = t / np.sqrt(1 + t * t)
        np.testing.assert_allclose(tp / np.sqrt(1 + tp * tp), sin_in / n, rtol=1e-12)
        assert np.all(sin_in / n <= 1.0)  # TIR would need sin θ' > 1
        if n > 1:
            assert np.all(sin_in / n < 1.0)
            assert np.all(tp <= (1 + 1e-12) / math.sqrt(n * n - 1))


@pytest.mark.parametrize("geo", [PerspectiveGeometry(60.0, 90.0, 120.0),
                                 ObliqueGeometry(30.0, 40.0)])
@pytest.mark.parametrize("image_plane", [0.0, 5.0, 12.0, 20.0])
def test_rays_are_straight_air_lines_through_the_image_plane(geo, image_plane):
    # In front of the stack every ray is the straight air line through its image-plane point
    # s at Z_s (air coordinates): wherever Z_s lies, also inside the glass (0 and 5 mm).
    st = Stack.uniform(4, 4.0, "glass", cover=Slab(2.0, "pmma"))
    disp = Display(layers=4, rows=8, cols=10, height_mm=40, width_mm=50, thickness_mm=12.0,
                   stack=st, image_plane_mm=image_plane)
    assert disp.front_surface_mm == 8.0
    z = np.array([8.0, 9.5, 30.0])  # the front surface and two planes in air
    y, x = exact_crossings(geo, disp, (3, 3), (7, 9), z=z)
    ys = (np.arange(7) + 0.5) * 40 / 7 - 20
    xs = (np.arange(9) + 0.5) * 50 / 9 - 25
    if isinstance(geo, PerspectiveGeometry):
        cy, cx = geo.positions(3, 3)
        z_u = image_plane + geo.camera_distance_mm
        k = (z_u - z) / (z_u - image_plane)  # fraction of the way from the camera to s
        want_y = cy[:, None, None, None, None] + (ys[None, None, :, None, None]
                                                  - cy[:, None, None, None, None]) * k
        want_x = cx[None, :, None, None, None] + (xs[None, None, None, :, None]
                                                  - cx[None, :, None, None, None]) * k
    else:
        ty, tx = geo.tangents(3, 3)
        want_y = ys[None, None, :, None, None] + (z - image_plane) * ty[:, None, None, None, None]
        want_x = xs[None, None, None, :, None] + (z - image_plane) * tx[None, :, None, None, None]
    np.testing.assert_allclose(y, np.broadcast_to(want_y, y.shape), atol=1e-9)
    np.testing.assert_allclose(x, np.broadcast_to(want_x, x.shape), atol=1e-9)


def test_without_glass_rays_cross_the_image_plane_at_their_pixel():
    disp = Display(layers=4, rows=8, cols=10, height_mm=40, width_mm=50, thickness_mm=12.0,
                   image_plane_mm=1.5)
    for geo in (PerspectiveGeometry(60.0, 90.0, 120.0), ObliqueGeometry(30.0, 40.0)):
        y, x = exact_crossings(geo, disp, (3, 3), (7, 9), z=np.array([1.5]))
        ys = (np.arange(7) + 0.5) * 40 / 7 - 20
        xs = (np.arange(9) + 0.5) * 50 / 9 - 25
        np.testing.assert_allclose(y[..., 0], np.broadcast_to(ys[None, None, :, None], y.shape[:4]),
                                   atol=1e-9)
        np.testing.assert_allclose(x[..., 0], np.broadcast_to(xs, x.shape[:4]), atol=1e-9)


def test_worked_example_through_cover_and_gaps():
    """The README's hand-computed ray: 2 mm glass cover, two 4 mm glass gaps, image plane at
    the physical mid-plane, camera 300 mm in front at x = 0, ray through s = 30 mm."""
    st = Stack((Slab(4.0, 1.52), Slab(4.0, 1.52)), cover=Slab(2.0, 1.52))
    disp = Display(layers=3, rows=10, cols=10, height_mm=100, width_mm=100, thickness_mm=8.0,
                   stack=st, image_plane_mm=0.0)
    t = 30.0 / 300.0
    tan_glass = t / math.sqrt(1.52**2 + (1.52**2 - 1.0) * t * t)
    assert tan_glass == pytest.approx(0.0656037, abs=1e-7)
    front = 30.0 * (300.0 - 6.0) / 300.0  # 29.4 mm where the air line meets the cover
    want = [front + 10 * tan_glass, front + 6 * tan_glass, front + 2 * tan_glass]  # back → front
    np.testing.assert_allclose(want, [30.05604, 29.79362, 29.53121], atol=1e-5)
    y, x = trace_perspective(np.array([0.0]), np.array([0.0]), np.array([0.0]), np.array([30.0]),
                             disp, 300.0)
    np.testing.assert_allclose(x.ravel(), want, atol=1e-10)
    np.testing.assert_allclose(y.ravel(), 0.0, atol=1e-12)
    # the same ray in the paraxial model: each slab an air gap of d/n, so the straight air
    # line meets the layers at their apparent depths 6 − (glass in front)/1.52
    apparent = np.array([6.0 - 10 / 1.52, 6.0 - 6 / 1.52, 6.0 - 2 / 1.52])
    np.testing.assert_allclose(disp.optical_layer_z, apparent, atol=1e-12)
    assert disp.apparent_mid_plane_mm == pytest.approx(6.0 - 6 / 1.52)
    paraxial = 30.0 * (300.0 - apparent) / 300.0  # the README's paraxial crossings
    np.testing.assert_allclose(paraxial, [30.05789, 29.79474, 29.53158], atol=1e-5)
    # a one-pixel image has its pixel centre at s = 0: the camera at x = −30 mm makes the ray
    geo = PerspectiveGeometry(0.0, 0.0, 300.0, camera_y_mm=(0.0,), camera_x_mm=(-30.0,))
    _py, px = crossings(geo, disp, (1, 1), (1, 1))
    np.testing.assert_allclose(px[0, :, 0], -30.0 + 30.0 * (300.0 - apparent) / 300.0, atol=1e-12)


def _glass_display(image_plane: float = 0.0) -> Display:
    st = Stack.uniform(5, 4.0, "glass", cover=Slab(2.0, "glass"))
    return Display(layers=5, rows=16, cols=16, height_mm=64, width_mm=64, thickness_mm=16.0,
                   stack=st, image_plane_mm=image_plane)


def test_paraxial_equals_exact_at_normal_incidence():
    disp = _glass_display()
    geo = ObliqueGeometry(0.0, 0.0)
    ey, ex = exact_crossings(geo, disp, (1, 1), (9, 9))
    py, px = crossings(geo, disp, (1, 1), (9, 9))
    np.testing.assert_allclose(ey[0, 0], np.transpose(py[0])[:, None, :] * np.ones((1, 9, 1)),
                               atol=1e-12)
    np.testing.assert_allclose(ex[0, 0], np.transpose(px[0])[None, :, :] * np.ones((9, 1, 1)),
                               atol=1e-12)
    assert paraxial_error(geo, disp, (1, 1), (9, 9)).max_mm < 1e-12
    # perspective: the central ray (camera on the axis, through the image centre) is normal
    pgeo = PerspectiveGeometry(0.0, 0.0, 300.0)
    ey, ex = exact_crossings(pgeo, disp, (1, 1), (9, 9))
    py, px = crossings(pgeo, disp, (1, 1), (9, 9))
    assert np.abs(ey[0, 0, 4, 4]).max() < 1e-12 and np.abs(py[0, :, 4]).max() < 1e-12
    # off axis the perspective rays are oblique: the paraxial model is off, a little
    err = paraxial_error(pgeo, disp, (1, 1), (9, 9))
    assert 1e-6 < err.max_mm < 0.05


def test_paraxial_error_grows_with_angle_as_the_analytic_formula_says():
    # exact and paraxial rays share their air line up to the front surface (z = 10 mm); the
    # error grows with the glass in front of each layer: 2 mm cover + 4 mm per gap
    disp = _glass_display()
    errors = []
    for theta in (2.0, 5.0, 10.0, 15.0, 25.0, 40.0):
        geo = ObliqueGeometry(0.0, 0.0, angle_y_deg=(0.0,), angle_x_deg=(theta,))
        err = paraxial_error(geo, disp, (1, 1), (5, 5))
        t = math.tan(math.radians(theta))
        exact = math.tan(math.asin(math.sin(math.radians(theta)) / 1.52))
        want = [(10.0 - z) * (t / 1.52 - exact) for z in (-8.0, -4.0, 0.0, 4.0, 8.0)]
        np.testing.assert_allclose(err.per_layer_mm, want, rtol=1e-9, atol=1e-12)
        assert err.max_px == pytest.approx(err.max_mm / 4.0, rel=1e-9)
        assert err.max_angle_deg == pytest.approx(theta)
        errors.append(err.max_mm)
    assert np.all(np.diff(errors) > 0)
    # at 15°, 18 mm of glass: 18 · (tan 15°/1.52 − tan asin(sin 15°/1.52)) ≈ 0.063 mm
    assert errors[3] == pytest.approx(0.0628, abs=5e-4)


def test_air_stack_is_exact_and_camera_must_be_in_air():
    disp = Display(layers=3, rows=8, cols=8, height_mm=40, width_mm=40, thickness_mm=8.0,
                   stack=Stack.uniform(3, 4.0, "air"))
    geo = PerspectiveGeometry(60.0, 60.0, 100.0)
    assert paraxial_error(geo, disp, (3, 3), (8, 8)).max_mm < 1e-12
    glass = Display(layers=3, rows=8, cols=8, height_mm=40, width_mm=40, thickness_mm=8.0,
                    stack=Stack.uniform(3, 4.0, "glass", cover=Slab(10.0, "glass")))
    with pytest.raises(ValueError, match="in air in front of the stack"):
        exact_crossings(PerspectiveGeometry(10.0, 10.0, 8.0), glass, (2, 2), (4, 4))
