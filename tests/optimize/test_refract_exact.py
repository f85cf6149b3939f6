"""The exact (Snell) ray model in both projectors: the matrix-free kernels against the explicit
exact matrix, adjointness, the fused SART pass, sums, view restriction, and a perspective solve
of a light field rendered through glass."""

from __future__ import annotations

import numpy as np
import pytest

from optimize.display import Display
from optimize.lightfield import ObliqueGeometry, PerspectiveGeometry
from optimize.metrics import psnr
from optimize.problem import prepare_problem
from optimize.projectors import ExactProjector, Projector, make_projector, resolve_refraction
from optimize.rays import crossings, pixel_centres, ray_layout
from optimize.refraction import (
    exact_crossings,
    exact_matrix,
    exact_rays,
    oblique_offsets,
    paraxial_error,
)
from optimize.simulate import simulate
from optimize.solvers.base import StopRules
from optimize.solvers.sart import sart
from optimize.stack import Slab, Stack

GEOS = {"perspective": PerspectiveGeometry(30.0, 40.0, 120.0),
        "oblique": ObliqueGeometry(fov_y_deg=30.0, fov_x_deg=36.0)}
VIEWS, RES = (3, 4), (17, 23)


def _glass(rows: int = 20, cols: int = 24) -> Display:
    st = Stack.uniform(3, 4.0, "glass", cover=Slab(2.0, "pmma"))  # two distinct indices
    return Display(layers=3, rows=rows, cols=cols, height_mm=30.0, width_mm=36.0,
                   thickness_mm=8.0, min_transmission=0.05, stack=st)


def _rand(shape, seed):
    return np.random.default_rng(seed).random(shape).astype(np.float32)


@pytest.mark.parametrize("geo_name", list(GEOS))
@pytest.mark.parametrize("interp", ["nearest", "bilinear"])
def test_exact_matrix_free_matches_exact_matrix(geo_name, interp):
    geo, d = GEOS[geo_name], _glass()
    mf = make_projector(geo, d, VIEWS, RES, interp, refraction="exact")
    ex = make_projector(geo, d, VIEWS, RES, interp, kind="explicit", refraction="exact")
    assert isinstance(mf, ExactProjector) and mf.model == ex.model == "exact"
    ref = exact_matrix(geo, d, VIEWS, RES, np.float64, interp)
    assert abs(ex.matrix - ref).max() < 1e-6
    x, y = _rand((3, 20, 24, 3), 1), _rand((*VIEWS, *RES, 3), 2)
    fe, fm = (ref @ x.reshape(-1, 3)).reshape(fe_shape := (*VIEWS, *RES, 3)), mf.forward(x)
    assert fm.shape == fe_shape
    assert np.abs(fe - fm).max() <= 1e-5 * np.abs(fe).max()
    assert np.abs(ex.forward(x) - fm).max() <= 1e-5 * np.abs(fe).max()
    ae, am = (ref.T @ y.reshape(-1, 3)).reshape(3, 20, 24, 3), mf.adjoint(y)
    assert np.abs(ae - am).max() <= 1e-5 * np.abs(ae).max()
    # the exact model is not the paraxial one, so the checks above can fail (nearest weights
    # coincide for this small geometry's sub-pixel paraxial error)
    par = make_projector(geo, d, VIEWS, RES, interp, kind="explicit", refraction="paraxial")
    assert par.model == "paraxial"
    if interp == "bilinear":
        assert np.abs(par.forward(x) - fm).max() > 1e-2 * np.abs(fe).max()


@pytest.mark.parametrize("geo_name", list(GEOS))
@pytest.mark.parametrize("interp", ["nearest", "bilinear"])
def test_exact_adjoint_identity(geo_name, interp):
    geo, d = GEOS[geo_name], _glass()
    # float64 without the warm-up: only the forward and adjoint kernels are compiled for it
    proj = ExactProjector(ray_layout(geo, d, VIEWS, RES, interp),
                          exact_rays(geo, d, VIEWS, RES, interp), geo, np.float64)
    x, y = _rand((3, 20, 24, 2), 3), _rand((*VIEWS, *RES, 2), 4)
    lhs = np.vdot(proj.forward(x), y)
    rhs = np.vdot(x, proj.adjoint(y))
    assert abs(lhs - rhs) <= 1e-10 * abs(lhs)
    p32 = make_projector(GEOS[geo_name], _glass(), VIEWS, RES, interp, refraction="exact")
    lhs = np.vdot(p32.forward(x).astype(np.float64), y)
    rhs = np.vdot(x.astype(np.float64), p32.adjoint(y))
    assert abs(lhs - rhs) <= 1e-5 * abs(lhs)


@pytest.mark.parametrize("geo_name", list(GEOS))
@pytest.mark.parametrize("with_target", [False, True])
def test_exact_fused_pass_and_sums(geo_name, with_target):
    geo, d = GEOS[geo_name], _glass()
    proj = make_projector(geo, d, VIEWS, RES, refraction="exact")
    ref = exact_matrix(geo, d, VIEWS, RES)
    assert np.abs(proj.row_sums() - np.asarray(ref.sum(axis=1)).reshape(*VIEWS, *RES)).max() < 1e-5
    assert np.abs(proj.column_sums() - np.asarray(ref.sum(axis=0)).reshape(3, 20, 24)).max() < 1e-4
    assert proj.missed_rays() == int(np.count_nonzero(np.asarray(ref.sum(axis=1)) == 0))
    alpha = 0.5 * _rand((3, 20, 24, 3), 5)
    lin = np.clip(_rand((*VIEWS, *RES, 3), 6), 0.05, 1.0)
    target = -np.log(lin) if with_target else None
    got = proj.residual_backprojection(alpha, target, lin)
    want = Projector.residual_backprojection(proj, alpha, target, lin)  # forward, adjoint, numpy
    scale = np.abs(want.backprojection).max()
    assert np.abs(got.backprojection - want.backprojection).max() <= 1e-5 * scale
    assert got.squared_error == pytest.approx(want.squared_error, rel=1e-5)
    assert got.weighted_residual == pytest.approx(want.weighted_residual, rel=1e-5)


@pytest.mark.parametrize("kind", ["matrix-free", "explicit"])
def test_exact_restrict_views_is_the_rows_of_p(kind):
    geo, d = GEOS["perspective"], _glass()
    proj = make_projector(geo, d, VIEWS, RES, kind=kind, refraction="exact")
    sub = proj.restrict_views(np.array([2, 0]), np.array([1, 3]))
    assert sub.model == "exact" and sub.ray_shape == (2, 2, *RES)
    x = _rand((3, 20, 24, 1), 7)
    full = proj.forward(x)
    assert np.abs(sub.forward(x) - full[[2, 0]][:, [1, 3]]).max() < 1e-5


def test_oblique_exact_offsets_depend_on_both_view_indices():
    """Why the separable tables cannot be exact for oblique views through glass: the row offset
    of a view changes with its column (the refracted angle depends on the full angle)."""
    d = _glass()
    ty, tx = GEOS["oblique"].tangents(3, 4)
    oy, ox = oblique_offsets(ty, tx, d)
    assert np.ptp(oy[0, :, 0]) > 1e-3  # view row 0, back layer, across view columns: mm
    assert np.ptp(ox[:, 0, 0]) > 1e-3
    ey, ex = exact_crossings(GEOS["oblique"], d, (3, 4), RES)
    ys = pixel_centres(RES[0], d.height_mm)
    xs = pixel_centres(RES[1], d.width_mm)
    assert np.allclose(ey, ys[None, None, :, None, None] + oy[:, :, None, None, :], atol=1e-12)
    assert np.allclose(ex, xs[None, None, None, :, None] + ox[:, :, None, None, :], atol=1e-12)
    py, _px = crossings(GEOS["oblique"], d, (3, 4), RES)  # paraxial: (U, N, S), per view row
    assert np.abs(np.transpose(py, (0, 2, 1))[:, None] - ey[:, :, :, 0, :]).max() > 1e-3


def _kernel_crossings(geo, d, views, res):
    """The layer-pixel coordinates behind the exact kernels' weights, and the exact trace's."""
    from optimize.projectors.kernels.exact import crossings_kernel
    from optimize.refraction import exact_rays

    rays = exact_rays(geo, d, views, res)
    ky = np.zeros((*views, *res, d.layers))
    kx = np.zeros_like(ky)
    crossings_kernel(rays.args(), ky, kx)
    ey, ex = exact_crossings(geo, d, views, res)  # mm
    ty = (ey + d.height_mm / 2) * (d.rows / d.height_mm) - 0.5
    tx = (ex + d.width_mm / 2) * (d.cols / d.width_mm) - 0.5
    return ky, kx, ty, tx


@pytest.mark.parametrize("case", ["test", "core"])
def test_kernel_crossings_match_the_trace_within_1e_6_px(case):
    """The crossings the matrix-free kernels interpolate at (closed-form slab factors, no table)
    are the exact trace's (``trace_perspective``) to within 1e-6 layer px, at every ray and
    layer; oblique views too (``trace_oblique``)."""
    if case == "test":  # two distinct indices (pmma cover, glass gaps), steep rays
        d, cases = _glass(), [(GEOS["perspective"], VIEWS, RES), (GEOS["oblique"], VIEWS, RES)]
    else:  # the core benchmark's geometry (rays up to ~15°) through the thesis-like stack
        st = Stack.uniform(5, 4.0, "glass", cover=Slab(2.0, "glass"))
        d = Display(layers=5, rows=512, cols=512, height_mm=60.0, width_mm=60.0,
                    thickness_mm=st.thickness_mm, stack=st)
        cases = [(PerspectiveGeometry(50.0, 50.0, 300.0), (9, 9), (64, 64))]
    for geo, views, res in cases:
        ky, kx, ty, tx = _kernel_crossings(geo, d, views, res)
        err = max(np.abs(ky - ty).max(), np.abs(kx - tx).max())
        assert err < 1e-6, (geo, err)
        assert np.ptp(ty) > 10 and np.ptp(tx) > 10  # a real spread of crossings, not one point


def test_refraction_option_resolution():
    d = _glass()
    air = Display(layers=3, rows=20, cols=24, height_mm=30.0, width_mm=36.0, thickness_mm=8.0)
    assert resolve_refraction(air, "exact") == "air"
    assert resolve_refraction(d, "exact") == "exact"
    assert resolve_refraction(d, None) == "paraxial"
    assert make_projector(GEOS["oblique"], air, VIEWS, RES, refraction="exact").model == "air"
    with pytest.raises(ValueError, match="refraction"):
        resolve_refraction(d, "snell")


def perspective_solve_psnrs(iterations: int = 150) -> dict[str, float]:
    """PSNR of solves of a perspective light field rendered exactly through 4 mm glass gaps
    (cameras up to ±15°): with the exact model, the paraxial model and the air model, each
    shown through the real stack (exact trace)."""
    geo = PerspectiveGeometry(54.0, 54.0, 100.0)  # cameras at ±27 mm, 100 mm away: ±15°
    views, res = (5, 5), (24, 24)
    st = Stack.uniform(3, 4.0, "glass", cover=Slab(2.0, "glass"))
    glass = Display(layers=3, rows=24, cols=24, height_mm=24.0, width_mm=24.0, thickness_mm=8.0,
                    min_transmission=0.05, stack=st)
    air = Display(layers=3, rows=24, cols=24, height_mm=24.0, width_mm=24.0, thickness_mm=8.0,
                  min_transmission=0.05)
    rng = np.random.default_rng(4)
    t = rng.uniform(0.3, 1.0, (3, 24, 24, 1))
    t = 0.5 * t + 0.25 * np.roll(t, 1, axis=1) + 0.25 * np.roll(t, 1, axis=2)
    exact = exact_matrix(geo, glass, views, res)  # the renderer: explicit, independent of the kernels
    lf = np.exp(-(exact @ -np.log(t).reshape(-1, 1))).reshape(*views, *res, 1).astype(np.float32)
    out = {"paraxial_error_px": paraxial_error(geo, glass, views, res).max_px}
    for name, disp, model in (("exact", glass, "exact"), ("paraxial", glass, "paraxial"),
                              ("air", air, None)):
        proj = make_projector(geo, disp, views, res, refraction=model)
        result = sart(prepare_problem(proj, lf), rules=StopRules(iterations=iterations))
        shown = simulate(glass, result.transmittance, geo, views, res).data  # exact by default
        alpha = -np.log(result.transmittance.astype(np.float64)).reshape(-1, 1)
        direct = np.exp(-(exact @ alpha)).reshape(lf.shape).astype(np.float32)
        assert np.abs(shown - direct).max() < 1e-4  # the simulation is the exact model
        out[name] = float(psnr(shown, lf))
    return out


def test_perspective_solve_through_glass_exact_beats_air(capsys):
    r = perspective_solve_psnrs()
    with capsys.disabled():
        print(f"\n[perspective solve through glass, shown through the exact stack] exact "
              f"{r['exact']:.2f} dB, paraxial {r['paraxial']:.2f} dB, air {r['air']:.2f} dB, "
              f"paraxial error {r['paraxial_error_px']:.3f} px")
    assert r["exact"] >= 35.0
    assert r["exact"] > r["air"] + 3.0
    assert r["exact"] >= r["paraxial"] - 0.5


def test_cli_refraction_option_reaches_plan_solve_and_simulation(tmp_path, capsys):
    import json

    from layered3d.cli import main

    out = tmp_path / "res"
    code = main(["optimize", "sample:perspective-grey", "--grid", "3", "3", "--resolution", "16",
                 "--spacer-mm", "3", "--spacer-index", "glass", "--iterations", "3",
                 "--refraction", "exact", "--out", str(out)])
    text = capsys.readouterr()
    assert code == 0, text.err
    plan = json.loads((out / "plan.json").read_text())
    assert plan["refraction"]["model"] == "exact" and plan["refraction"]["requested"] == "exact"
    assert "exact Snell trace" in text.out
    for model in ("exact", "paraxial"):
        dest = tmp_path / f"sim_{model}"
        assert main(["simulate", str(out), "--views", "0,0", "--model", "--refraction", model,
                     "--out", str(dest)]) == 0
        summary = json.loads(next(dest.glob("*.json")).read_text())
        assert summary["refraction"] == model
    auto = tmp_path / "plan"
    assert main(["plan", "sample:perspective-grey", "--grid", "3", "3", "--resolution", "16",
                 "--spacer-mm", "3", "--spacer-index", "glass", "--out", str(auto)]) == 0
    plan = json.loads((auto / "plan.json").read_text())
    probe = plan["solver_model"]["probe"]
    assert plan["refraction"]["requested"] == "auto" and not plan["solver_model"]["print_model"]
    assert plan["refraction"]["model"] == ("exact" if probe["exact_needed"] else "paraxial")
    assert probe["exact_needed"] == (probe["paraxial_vs_exact_psnr_db"]
                                     < probe["probe_psnr_db"] + 15.0)
    assert "layer px" in plan["refraction"]["reason"] and "probe" in plan["refraction"]["reason"]


def test_auto_refraction_picks_exact_only_where_the_paraxial_error_shows():
    from optimize.model_choice import EXACT_ABOVE_PX, choose_refraction
    from optimize.refraction import ParaxialError

    small = ParaxialError(0.01, EXACT_ABOVE_PX / 2, (0.01,), 10.0)
    large = ParaxialError(0.2, EXACT_ABOVE_PX * 2, (0.2,), 30.0)
    assert choose_refraction(None, small)[0] == "paraxial"
    model, why = choose_refraction(None, large)
    assert model == "exact" and "above" in why and "not measured" in why
    assert choose_refraction("paraxial", large)[0] == "paraxial"
    assert choose_refraction("exact", small)[0] == "exact"


def test_auto_models_follow_the_measured_effect_on_the_views():
    """The rule of issue 13: a model where the difference it makes is less than 15 dB above
    what a probe solve reaches — whatever the geometric error says."""
    from dataclasses import replace

    from optimize.as_printed import PrintModel
    from optimize.model_choice import (
        ModelEffects,
        choose_print_model,
        choose_refraction,
        measure_model_effects,
    )
    from optimize.refraction import ParaxialError
    from optimize.scenes import displayable_scene, sample_scene

    tiny = ParaxialError(0.005, 0.03, (0.005,), 10.0)
    shows = ModelEffects(38.0, 45.0, 40.0, ((0,), (0,)), 5, 0.1)
    hidden = ModelEffects(21.0, 60.0, 47.0, ((0,), (0,)), 5, 0.1)
    model, why = choose_refraction(None, tiny, "perspective", shows)
    assert model == "exact" and "45.0 dB" in why and "38.0 dB" in why
    assert choose_refraction(None, tiny, "perspective", hidden)[0] == "paraxial"
    assert choose_refraction("paraxial", tiny, "perspective", shows)[0] == "paraxial"
    on, why = choose_print_model("auto", shows, 4, None, 0.5, "bilinear", 1)
    assert on and "40.0 dB" in why
    assert not choose_print_model("auto", hidden, 4, None, 0.5, "bilinear", 1)[0]
    off, why = choose_print_model("auto", shows, 4, 3.0, 0.5, "bilinear", 1)  # 6 iterations
    assert not off and "time budget" in why
    assert choose_print_model("on", hidden, 4, None, 0.5, "bilinear", 1)[0]
    assert not choose_print_model("off", shows, 4, None, 0.5, "bilinear", 1)[0]
    # measured: a scene the display shows exactly needs both the exact model and the print
    # model; the sample scene (depth beyond the depth of field) held in the same glass neither
    glass = displayable_scene((5, 5), (64, 64))
    lf = glass.light_field
    e = measure_model_effects(lf.geometry, glass.display, lf.views, lf.resolution, lf.data,
                              print_model=PrintModel(4))
    assert e.exact_needed and e.print_needed and e.views == ((0, 2, 4), (0, 2, 4))
    sc = sample_scene("perspective-grey", (5, 5), (64, 64))
    held = replace(sc.display, stack=glass.display.stack, depths_mm=None, thickness_mm=16.0,
                   image_plane_mm=None)
    lf = sc.light_field
    e = measure_model_effects(lf.geometry, held, lf.views, lf.resolution, lf.data,
                              print_model=PrintModel(4))
    assert not e.exact_needed and not e.print_needed
    assert e.refraction_psnr_db > e.probe_psnr_db + 15.0 and e.print_psnr_db > e.probe_psnr_db + 15.0


def test_cli_print_model_choice(tmp_path, capsys):
    import json

    from layered3d.cli import main

    for argv, expect in ((["--print-model", "on"], True), ([], True),
                         (["--interp", "bilinear"], False), (["--print-model", "off"], False)):
        out = tmp_path / f"p{len(argv)}{expect}"
        code = main(["plan", "sample:glass", "--grid", "3", "3", "--resolution", "48",
                     "--out", str(out), *argv])
        assert code == 0, capsys.readouterr().err
        sm = json.loads((out / "plan.json").read_text())["solver_model"]
        assert sm["print_model"] is expect, (argv, sm)
        assert sm["requested"] == (argv[1] if argv and argv[0] == "--print-model"
                                   else "off" if argv else "auto")
