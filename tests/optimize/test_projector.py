"""Both projectors: adjointness, agreement, row/column sums, misses."""

from __future__ import annotations

import numpy as np
import pytest

from optimize.display import Display
from optimize.lightfield import PerspectiveGeometry
from optimize.problem import prepare_problem
from optimize.projectors import make_projector
from tests.support import GEOMETRIES, small_display

CASES = [(g, i) for g in GEOMETRIES for i in ("nearest", "bilinear")]


def _pair(geo_name, interp, chans=3, dtype=np.float32):
    d = small_display()
    geo = GEOMETRIES[geo_name]
    mf = make_projector(geo, d, (3, 4), (18, 22), interp, dtype=dtype)
    ex = make_projector(geo, d, (3, 4), (18, 22), interp, kind="explicit", dtype=dtype)
    return d, mf, ex


@pytest.mark.parametrize(("geo_name", "interp"), CASES)
@pytest.mark.parametrize("kind", ["matrix-free", "explicit"])
def test_adjoint_identity(geo_name, interp, kind, rng):
    d = small_display()
    proj = make_projector(GEOMETRIES[geo_name], d, (3, 4), (18, 22), interp, kind=kind)
    x = rng.random((3, 20, 24, 3)).astype(np.float32)
    y = rng.random((3, 4, 18, 22, 3)).astype(np.float32)
    lhs = np.vdot(proj.forward(x).astype(np.float64), y)
    rhs = np.vdot(x.astype(np.float64), proj.adjoint(y))
    assert abs(lhs - rhs) <= 1e-5 * abs(lhs)


@pytest.mark.parametrize(("geo_name", "interp"), CASES)
@pytest.mark.parametrize("chans", [1, 3])
def test_explicit_and_matrix_free_agree(geo_name, interp, chans, rng):
    _d, mf, ex = _pair(geo_name, interp)
    x = rng.random((3, 20, 24, chans)).astype(np.float32)
    y = rng.random((3, 4, 18, 22, chans)).astype(np.float32)
    fe, fm = ex.forward(x), mf.forward(x)
    ae, am = ex.adjoint(y), mf.adjoint(y)
    assert np.abs(fe - fm).max() <= 1e-5 * np.abs(fe).max()
    assert np.abs(ae - am).max() <= 1e-5 * np.abs(ae).max()
    np.testing.assert_allclose(mf.row_sums(), ex.matrix.sum(axis=1).A1.reshape(3, 4, 18, 22), atol=1e-5)
    np.testing.assert_allclose(mf.column_sums(), ex.matrix.sum(axis=0).A1.reshape(3, 20, 24), rtol=1e-5)
    target = rng.random(y.shape).astype(np.float32) * 2
    lin = rng.random(y.shape).astype(np.float32)
    pm, pe = mf.residual_backprojection(x, target, lin), ex.residual_backprojection(x, target, lin)
    assert np.abs(pm.backprojection - pe.backprojection).max() <= 1e-5 * np.abs(pe.backprojection).max()
    assert pm.squared_error == pytest.approx(pe.squared_error, rel=1e-5)
    assert pm.weighted_residual == pytest.approx(pe.weighted_residual, rel=1e-5)


def test_float64_projector_matches_float32(rng):
    _d, mf32, _ = _pair("perspective", "bilinear")
    _d, mf64, _ = _pair("perspective", "bilinear", dtype=np.float64)
    x = rng.random((3, 20, 24, 3))
    assert mf64.forward(x).dtype == np.float64
    np.testing.assert_allclose(mf64.forward(x), mf32.forward(x), rtol=1e-5)


def test_linear_operator_runs_scipy_lsqr(rng):
    from scipy.sparse.linalg import lsqr

    _d, mf, ex = _pair("oblique", "bilinear")
    op = mf.as_linear_operator()
    assert op.shape == ex.matrix.shape
    b = ex.matrix @ rng.random(op.shape[1]).astype(np.float32)
    x = lsqr(op, b, atol=1e-8, btol=1e-8, iter_lim=300)[0]
    assert np.linalg.norm(op @ x - b) <= 1e-2 * np.linalg.norm(b)


def test_row_sums_count_layers_hit_and_misses_are_reported():
    d = small_display()
    far = PerspectiveGeometry(baseline_y_mm=600.0, baseline_x_mm=600.0, camera_distance_mm=100.0,
                              image_size_mm=(60.0, 72.0))
    proj = make_projector(far, d, (3, 3), (18, 22))
    rs = proj.row_sums()
    assert set(np.unique(rs)) <= {0.0, 1.0, 2.0, 3.0}
    lf = np.full((3, 3, 18, 22, 1), 0.5, np.float32)
    problem = prepare_problem(proj, lf)
    assert problem.missed_rays == int((rs == 0).sum()) > 0
    assert np.isfinite(problem.target).all()


def test_unreached_layer_pixels_are_counted_not_divided_by_zero():
    # one view, nearest, short camera distance: layer pixels between rays are never hit
    d = Display(layers=3, rows=40, cols=40, height_mm=40, width_mm=40, thickness_mm=30)
    proj = make_projector(PerspectiveGeometry(0.0, 0.0, 40.0), d, (1, 1), (20, 20), "nearest")
    problem = prepare_problem(proj, np.full((1, 1, 20, 20, 1), 0.3, np.float32))
    assert problem.unreached_pixels > 0
    assert np.isfinite(problem.inverse_column_sums).all()
    assert (problem.inverse_column_sums[proj.column_sums() == 0] == 0).all()


def test_shape_errors_name_the_input():
    _d, mf, _ex = _pair("perspective", "nearest")
    with pytest.raises(ValueError, match="layer array"):
        mf.forward(np.zeros((2, 20, 24, 1), np.float32))
    with pytest.raises(ValueError, match="ray array"):
        mf.adjoint(np.zeros((3, 4, 18, 21, 1), np.float32))
    with pytest.raises(ValueError, match="projector kind"):
        make_projector(GEOMETRIES["oblique"], small_display(), (1, 1), (4, 4), kind="dense")


@pytest.mark.parametrize("kind", ["matrix-free", "explicit"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_target_derived_on_the_fly_equals_the_stored_target(kind, dtype, rng):
    """``target=None`` derives ``min(−log L, r·amax)`` ray by ray: same pass as the array."""
    from optimize.projectors import log_target

    d = small_display(t_min=0.02)
    far = PerspectiveGeometry(60.0, 80.0, 150.0, image_size_mm=(40.0, 48.0))  # some rays miss
    proj = make_projector(far, d, (3, 4), (18, 22), "bilinear", kind=kind, dtype=dtype)
    lf = rng.random((3, 4, 18, 22, 3)).astype(dtype)
    lf[0, 0, :4] = 0.0  # exact zeros: the bound r·amax applies
    alpha = rng.uniform(0, 1, (3, 20, 24, 3)).astype(dtype)
    target = log_target(lf, proj.row_sums(), d.max_absorbance)
    assert np.isfinite(target).all()
    a = proj.residual_backprojection(alpha, None, lf)
    b = proj.residual_backprojection(alpha, target, lf)
    tol = 2e-6  # the weights are float32 in both dtypes: row sums differ in the last float32 bit
    assert np.abs(a.backprojection - b.backprojection).max() <= tol * np.abs(b.backprojection).max()
    assert a.weighted_residual == pytest.approx(b.weighted_residual, rel=tol)
    assert a.squared_error == pytest.approx(b.squared_error, rel=tol)


# ---------------------------------------------------------------- emitted light in the kernel

@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_emitted_light_in_the_kernel_is_exp_of_minus_the_forward_projection(dtype):
    from optimize.lightfield import ObliqueGeometry
    from optimize.projectors.base import Projector

    d = Display(layers=3, rows=20, cols=24, height_mm=20.0, width_mm=24.0, thickness_mm=6.0)
    rng = np.random.default_rng(5)
    for geo in (PerspectiveGeometry(20.0, 30.0, 150.0), ObliqueGeometry(12.0, 16.0)):
        for interp in ("nearest", "bilinear"):
            proj = make_projector(geo, d, (3, 4), (18, 22), interp, kind="matrix-free-2d",
                                  dtype=dtype)
            assert "emit" in proj._kernels.dispatchers
            for chans in (1, 3):
                alpha = rng.uniform(0.0, 2.0, (3, 20, 24, chans)).astype(dtype)
                expected = Projector.emitted(proj, alpha)  # numpy: exp(−forward)
                got = proj.emitted(alpha)
                assert got.dtype == dtype and got.shape == expected.shape
                np.testing.assert_allclose(got, expected, rtol=4 * np.finfo(dtype).eps, atol=0)
                acc = np.full_like(got, 0.25)
                proj.add_emitted(alpha, acc)
                np.testing.assert_allclose(acc, expected + 0.25,
                                           rtol=8 * np.finfo(dtype).eps, atol=0)
    with pytest.raises(ValueError, match="contiguous"):
        proj.add_emitted(alpha, np.zeros((3, 4, 18, 22, 3), dtype=np.float64 if dtype ==
                                         np.float32 else np.float32))
