"""Bundles of rays per view pixel in the solve (optimize.supersample): the model is the print,
the transmittance pass is its exact gradient with a majorizing curvature, and the solve of a
light field the display can show exactly reaches it as printed."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from optimize.as_printed import DEFAULT_VIEW_SAMPLES, PrintModel, simulate_as_printed
from optimize.display import Display
from optimize.lightfield import ObliqueGeometry, PerspectiveGeometry
from optimize.metrics import psnr
from optimize.problem import prepare_problem
from optimize.scenes import displayable_scene
from optimize.solvers.base import StopRules
from optimize.solvers.registry import run_solver
from optimize.stack import Slab, Stack
from optimize.supersample import PixelAverageProjector, pixel_average_projector


def _glass() -> Display:
    st = Stack.uniform(3, 3.0, "glass", cover=Slab(1.5, "glass"))
    return Display(layers=3, rows=14, cols=16, height_mm=21.0, width_mm=24.0, thickness_mm=6.0,
                   min_transmission=0.05, stack=st)


GEOS = [PerspectiveGeometry(30.0, 40.0, 120.0), ObliqueGeometry(16.0, 20.0)]


@pytest.mark.parametrize("geo", GEOS, ids=["perspective", "oblique"])
def test_nearest_exact_bundle_is_the_as_printed_model(geo):
    d = _glass()
    t = np.random.default_rng(1).uniform(0.1, 1.0, (3, 14, 16, 1)).astype(np.float32)
    proj = pixel_average_projector(geo, d, (3, 2), (14, 16), 3, "nearest", refraction="exact")
    assert isinstance(proj, PixelAverageProjector) and proj.ray_shape == (3, 2, 14, 16)
    shown = proj.emitted(-np.log(t))
    ref = simulate_as_printed(d, t, geo, (3, 2), (14, 16), PrintModel(3)).data
    np.testing.assert_allclose(shown, ref, atol=2e-6)
    assert pixel_average_projector(geo, d, (3, 2), (14, 16), 1, "nearest").ray_shape == (3, 2, 14, 16)


def test_the_linear_part_is_adjoint_and_the_mean_of_the_bundle():
    d, geo = _glass(), GEOS[0]
    proj = pixel_average_projector(geo, d, (2, 2), (7, 8), 2, "bilinear", dtype=np.float64,
                                   refraction="exact")
    rng = np.random.default_rng(2)
    x = rng.random((3, 14, 16, 2))
    y = rng.random((2, 2, 7, 8, 2))
    lhs = np.vdot(proj.forward(x), y)
    rhs = np.vdot(x, proj.adjoint(y))
    assert abs(lhs - rhs) <= 1e-10 * abs(lhs)
    assert proj.rays_per_pixel == 4
    np.testing.assert_allclose(proj.forward(x), np.mean([p.forward(x) for p in proj.samples], axis=0),
                               rtol=1e-12)
    np.testing.assert_allclose(proj.row_sums(), proj.forward(np.ones((3, 14, 16, 1)))[..., 0],
                               rtol=1e-12)
    np.testing.assert_allclose(proj.column_sums(), proj.adjoint(np.ones((2, 2, 7, 8, 1)))[..., 0],
                               rtol=1e-12)
    sub = proj.restrict_views(np.array([1]), None)
    np.testing.assert_allclose(sub.forward(x), proj.forward(x)[1:2], rtol=1e-7)  # exact tables: 1e-7 px


@pytest.mark.parametrize("weighted", [False, True])
def test_transmittance_pass_is_the_gradient_and_its_curvature_majorizes(weighted):
    d, geo = _glass(), GEOS[1]
    proj = pixel_average_projector(geo, d, (2, 2), (7, 8), 2, "nearest", dtype=np.float64,
                                   refraction="exact")
    rng = np.random.default_rng(3)
    alpha = rng.uniform(0.0, 1.5, (3, 14, 16, 1))
    lin = rng.uniform(0.05, 0.9, (2, 2, 7, 8, 1))
    rs = proj.row_sums()[..., None]
    w = np.where(rs > 0, 1.0 / np.where(rs > 0, rs, 1.0), 0.0) if weighted else 1.0

    def objective(a):
        return 0.5 * float(np.sum(w * (proj.emitted(a) - lin) ** 2))

    tp = proj.transmittance_backprojection(alpha, lin, weighted=weighted, curvature=True)
    assert tp.squared_error == pytest.approx(float(np.sum((proj.emitted(alpha) - lin) ** 2)))
    for _ in range(3):
        v = rng.standard_normal(alpha.shape)
        h = 1e-6
        fd = (objective(alpha + h * v) - objective(alpha - h * v)) / (2 * h)
        assert -np.vdot(tp.backprojection, v) == pytest.approx(fd, rel=1e-5)
        # Gauss–Newton: Σ w (J v)² <= vᵀ D v, J v the derivative of the pixel averages along v
        jv = (proj.emitted(alpha + h * v) - proj.emitted(alpha - h * v)) / (2 * h)
        assert float(np.sum(w * jv * jv)) <= float(np.sum(tp.curvature * v * v)) * (1 + 1e-9)


@pytest.mark.slow
def test_solving_the_print_model_reaches_a_displayable_glass_scene():
    """Acceptance (issue 13): a light field of known masks seen through the typical glass build
    (2 mm cover, 4 × 4 mm gaps, n = 1.52, cameras 300 mm away over a 160 mm baseline), image
    plane at the physical mid-plane: solved with the exact model it shows >= 50 dB as
    printed through the real stack; solved with the air model, >= 20 dB less."""
    sc = displayable_scene((5, 5), (64, 64), image_plane_mm=0.0)
    lf, d = sc.light_field, sc.display
    assert d.image_plane_mm == 0.0 and d.refracting
    rules = StopRules(iterations=40)
    exact = pixel_average_projector(lf.geometry, d, lf.views, lf.resolution, DEFAULT_VIEW_SAMPLES,
                                    "nearest", refraction="exact")
    r = run_solver("transmittance", prepare_problem(exact, lf.data), rules=rules)
    shown = simulate_as_printed(d, r.transmittance, lf.geometry, lf.views, lf.resolution).data
    exact_db = psnr(shown, lf.data)
    assert r.final.psnr_db == pytest.approx(exact_db, abs=1e-3)  # the model is the print
    air = replace(d, stack=None)  # the same layers, as if in air
    proj = pixel_average_projector(lf.geometry, air, lf.views, lf.resolution, 1, "bilinear")
    r_air = run_solver("transmittance", prepare_problem(proj, lf.data), rules=rules)
    shown = simulate_as_printed(d, r_air.transmittance, lf.geometry, lf.views, lf.resolution).data
    air_db = psnr(shown, lf.data)
    print(f"\n[displayable glass scene, as printed] exact model {exact_db:.2f} dB, "
          f"air model {air_db:.2f} dB")
    assert exact_db >= 50.0
    assert air_db <= exact_db - 20.0
