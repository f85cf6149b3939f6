"""The optimisation pipeline behind ``layered3d optimize`` and ``demo``: solve, simulate, write."""

from __future__ import annotations

import datetime as _dt
import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from fab.printed_projector import PrintedProjector
from fab.profile import PrinterProfile
from fab.psf import InkBlur
from layered3d import images
from layered3d.report import write_report
from optimize.atomic import write_json, write_text
from optimize.display import Display
from optimize.lightfield import LightField
from optimize.metrics import error_map, per_view_metrics, psnr_from_mse
from optimize.plan import PARAXIAL_SAMPLE, Plan, choose_refraction, make_plan
from optimize.problem import Problem, prepare_problem
from optimize.projector import REFRACTION_MODELS, Projector, make_projector
from optimize.rays import Interpolation
from optimize.refraction import paraxial_error
from optimize.resultdir import LAYERS_FILE, RESULT_FILE, write_layers, write_result_json
from optimize.solver_models import PixelHistory, check_ray_samples, pixel_mean, supersample
from optimize.solvers.base import HistoryEntry, SolveResult, Step, StopRules
from optimize.solvers.registry import SOLVER_NAMES, check_options, get_solver, run_solver
from optimize.tiling import solve_tiled
from optimize.windows import ArrayWindow

SOLVERS = SOLVER_NAMES


@dataclass(frozen=True)
class SolveSettings:
    """How to solve: solver, stopping rules, interpolation and projector implementation.

    ``relaxation`` ``None`` means the solver's default; ``options`` are solver-specific
    keyword options (see :data:`optimize.solvers.registry.SOLVERS`). ``refraction`` is the ray
    model asked for with a refracting stack: ``"exact"``, ``"paraxial"``, or ``None``/``"auto"``
    (the plan chooses, :func:`optimize.plan.choose_refraction`). ``ray_samples`` ``K`` solves
    with ``K × K`` rays per view pixel against the replicated light field
    (:mod:`optimize.solver_models`; untiled solves only).
    """

    solver: str = "sart"
    iterations: int = 50
    relaxation: float | None = None
    interpolation: Interpolation = "bilinear"
    projector: str = "matrix-free"
    time_budget: float | None = None
    target_psnr: float | None = None
    tolerance: float | None = None
    options: dict = field(default_factory=dict)
    refraction: str | None = None
    ray_samples: int = 1

    def __post_init__(self) -> None:
        check_ray_samples(self.ray_samples)
        if self.refraction not in (None, "auto", *REFRACTION_MODELS):
            raise ValueError(f"refraction must be auto, {' or '.join(REFRACTION_MODELS)}, "
                             f"got {self.refraction!r}")
        get_solver(self.solver).check_relaxation(self.relaxation)
        check_options(self.solver, self.options)
        self.rules()

    def rules(self) -> StopRules:
        """The stopping rules."""
        return StopRules(self.iterations, self.time_budget, self.target_psnr, self.tolerance)

    def solver_function(self) -> Callable[..., SolveResult]:
        """The solver as a function of ``(problem, *, rules, relaxation, initial, callback)``
        (picklable, so tiles can run it in worker processes)."""
        return functools.partial(run_solver, self.solver, options=self.options)


def build_projector(lf: LightField, display: Display, settings: SolveSettings,
                    printer: PrinterProfile | None = None,
                    refraction: str | None = None) -> Projector:
    """The projector of ``lf`` on ``display``; with a ``printer`` profile ``P K``, the ink
    spread folded in. ``refraction`` (the plan's model) overrides ``settings.refraction``;
    ``None`` and ``"auto"`` give :func:`optimize.projector.make_projector`'s default."""
    model = refraction or settings.refraction
    model = None if model == "auto" else model
    interp = settings.interpolation
    if interp == "box" and model == "exact":  # the exact kernels have no box weights
        interp = "bilinear"  # equal to the box weights for a footprint of one layer px
    proj: Projector = make_projector(lf.geometry, display, lf.views, lf.resolution,
                                     interp, settings.projector, refraction=model,
                                     ray_samples=settings.ray_samples)
    if printer is not None:
        blur = InkBlur.from_profile(printer, (display.height_mm, display.width_mm),
                                    (display.rows, display.cols))
        proj = PrintedProjector(proj, blur)
    return proj


def ray_model(lf: LightField, display: Display, settings: SolveSettings) -> tuple[str | None, str]:
    """The ray model a solve of ``lf`` on ``display`` uses and why: ``None`` in air, else
    ``settings.refraction`` when explicit, and for ``auto`` the plan's rule
    (:func:`optimize.plan.choose_refraction` on the paraxial error of these rays)."""
    if not display.refracting:
        return None, "air: no refraction"
    requested = None if settings.refraction in (None, "auto") else settings.refraction
    err = paraxial_error(lf.geometry, display, lf.views, lf.resolution, sample=PARAXIAL_SAMPLE)
    return choose_refraction(requested, err, lf.geometry.kind, settings.interpolation)


def setup_problem(lf: LightField, display: Display, settings: SolveSettings,
                  printer: PrinterProfile | None = None, *,
                  model: str | None = None) -> tuple[Projector, Problem]:
    """Build the projector and the problem of ``lf`` on ``display`` (see :func:`build_projector`)
    with the ray ``model`` (default: :func:`ray_model`'s, which settles ``auto`` as the plan
    does); with ``settings.ray_samples`` ``K`` the target is the light field replicated
    ``K × K`` and the history is per ray."""
    if model is None:
        model, _why = ray_model(lf, display, settings)
    proj = build_projector(lf, display, settings, printer, refraction=model)
    return proj, prepare_problem(proj, supersample(lf.data, settings.ray_samples))


def report_views(views: tuple[int, int]) -> list[tuple[int, int]]:
    """Views shown in the report: the four corners and the centre (fewer for small grids)."""
    u, v = views
    picks = [(0, 0), (0, v - 1), (u // 2, v // 2), (u - 1, 0), (u - 1, v - 1)]
    seen: list[tuple[int, int]] = []
    for p in picks:
        if p not in seen:
            seen.append(p)
    return seen


def plan_for(lf: LightField, display: Display, settings: SolveSettings, *,
             memory_budget: int | None = None, workers: int = 1, tile_px: int | None = None,
             overlap: float = 0.5, printer: PrinterProfile | None = None,
             baseline_scale: float = 1.0, baseline_reason: str = "baseline as given") -> Plan:
    """The plan of solving ``lf`` on ``display`` (see :func:`optimize.plan.make_plan`)."""
    return make_plan(lf.geometry, display, lf.views, lf.resolution, lf.channels, ArrayWindow(lf.data),
                     interpolation=settings.interpolation, iterations=settings.iterations,
                     memory_budget=memory_budget, resident_bytes=lf.nbytes, workers=workers,
                     overlap=overlap, tile_px=tile_px, allow_tiling=printer is None,
                     baseline_scale=baseline_scale, baseline_reason=baseline_reason,
                     refraction_model=settings.refraction, projector=settings.projector)


def _solve_planned(lf_data: np.ndarray, settings: SolveSettings, plan: Plan,
                   proj, rules: StopRules, on_step, on_tile, executor, workers: int
                   ) -> tuple[np.ndarray, list[HistoryEntry], str, dict, list[dict]]:
    """Solve as planned; returns absorbance with the solved channels, history, stop rule, solver, tiles."""
    data = lf_data[..., :1] if plan.channels_solved == 1 and lf_data.shape[4] > 1 else lf_data
    solver = settings.solver_function()
    k = settings.ray_samples
    if plan.grid is None:
        problem = prepare_problem(proj, supersample(data, k))
        pixels = PixelHistory(proj, data, k, on_step) if k > 1 else None
        result = solver(problem, rules=rules, relaxation=settings.relaxation, initial=None,
                        callback=pixels or on_step)
        history = pixels.history() if pixels is not None else result.history
        info = {**result.solver, "ray_samples": k} if k > 1 else result.solver
        return result.absorbance, history, result.stopped_by, info, []
    if k > 1:
        raise ValueError("ray_samples > 1 needs an untiled solve (the tiles solve one ray per "
                         "view pixel)")
    tiled = solve_tiled(proj.layout, ArrayWindow(data), data.shape[4], plan.grid, solver, rules=rules,
                        relaxation=settings.relaxation, projector=settings.projector,
                        executor=executor, max_pending=2 * workers, on_tile=on_tile)
    iters = max((t["iterations"] for t in tiled.tiles), default=0)
    return tiled.absorbance, [HistoryEntry(iters, tiled.seconds, 0.0, 0.0)], "iterations", \
        {"name": settings.solver, "relaxation": settings.relaxation, "tiled": True}, tiled.tiles


def write_views(proj: Projector, alpha: np.ndarray, light_field: np.ndarray,
                views_dir: Path, ray_samples: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Simulate every view, write it with its error map (and the input for the report's views),
    and return per-view RMSE and PSNR ``(U, V)``.

    One view row at a time (a projector restricted to it), so the simulated light field never
    exists whole: peak memory stays that of the solve. ``alpha`` may hold one channel for a
    grey light field; it is repeated to the light field's channels. With ``ray_samples`` ``K``
    the projector holds ``K × K`` rays per view pixel and a pixel shows their mean.
    """
    u_count, v_count = light_field.shape[:2]
    rmse = np.empty((u_count, v_count))
    psnr = np.empty((u_count, v_count))
    shown_views = set(report_views((u_count, v_count)))
    for i in range(u_count):
        row = proj.restrict_views(np.array([i]), None).forward(alpha)[0]
        np.negative(row, out=row)
        np.exp(row, out=row)
        row = pixel_mean(row, ray_samples)
        if row.shape[3] != light_field.shape[4]:
            row = np.repeat(row, light_field.shape[4], axis=3)
        rmse[i], psnr[i] = (a[0] for a in per_view_metrics(row[None], light_field[i][None]))
        jobs: list[tuple] = []
        for j in range(v_count):
            name = images.view_name(i, j)
            jobs.append((images.write_srgb_png, views_dir / f"sim_{name}.png", row[j]))
            jobs.append((images.write_error_png, views_dir / f"error_{name}.png",
                         error_map(row[j], light_field[i, j])))
            if (i, j) in shown_views:
                jobs.append((images.write_srgb_png, views_dir / f"input_{name}.png", light_field[i, j]))
        images.write_many(jobs)
    return rmse, psnr


def run_optimize(lf: LightField, display: Display, settings: SolveSettings, out_dir: str | Path,
                 *, scene: str, input_desc: str, input_options: dict | None = None,
                 on_step: Callable[[Step], object] | None = None,
                 on_stage: Callable[[str], None] | None = None,
                 printer: PrinterProfile | None = None, plan: Plan | None = None,
                 executor=None, workers: int = 1,
                 on_tile: Callable[[int, int, object], object] | None = None) -> dict:
    """Solve for the layers of ``lf`` on ``display`` and write every output to ``out_dir``.

    Returns the metrics written to ``metrics.json``. ``on_step`` receives every solver step
    (progress bars, early stop); ``on_stage`` a short text when a new stage begins. With a
    ``printer`` profile the model includes its ink spread (``P K``): the layers written are
    what to print, and the simulated views show the printed (blurred) masks.

    ``plan`` (default: :func:`plan_for` with its defaults) says what is solved: views dropped,
    one channel for a grey scene, 1-D row bands, tiles (run on ``executor`` if given, e.g. a
    process pool or a dask client's executor, with ``workers`` tiles in flight), the geometry
    (baseline scaled or not). It is written to ``plan.json``. ``input_options`` (format,
    grid, selection; see :func:`layered3d.options.input_options`) are stored in
    ``result.json`` so that ``simulate`` can load the same input again.
    """
    stage = on_stage or (lambda _text: None)
    t_start = time.perf_counter()
    out = images.ensure_dir(out_dir)
    plan = plan or plan_for(lf, display, settings, printer=printer)
    write_json(out / "plan.json", plan.to_dict())
    if (len(plan.keep_view_rows), len(plan.keep_view_cols)) != lf.views:
        lf = LightField(lf.data[np.ix_(plan.keep_view_rows, plan.keep_view_cols)], plan.geometry,
                        name=lf.name)
    elif plan.geometry != lf.geometry:
        lf = LightField(lf.data, plan.geometry, name=lf.name)
    stage("setting up the projector")
    # tiles build their own projectors, and the output stage only needs forward projections of
    # view rows: the explicit matrix is built whole only for an untiled explicit solve
    proj = build_projector(lf, display, settings if plan.grid is None else
                           replace(settings, projector="matrix-free"), printer,
                           plan.refraction_model)
    setup_seconds = time.perf_counter() - t_start
    stage("solving" if plan.grid is None else f"solving {len(plan.grid.tiles())} tiles")
    rules = settings.rules()
    alpha, history, stopped_by, solver_info, tiles = _solve_planned(
        lf.data, settings, plan, proj, rules, on_step, on_tile, executor, workers)
    if alpha.shape[3] != lf.channels:
        alpha = np.repeat(alpha, lf.channels, axis=3)
    amax = display.max_absorbance
    transmittance = np.clip(np.exp(-alpha.astype(np.float64)), math.exp(-amax), 1.0).astype(np.float32)
    stage("simulating and writing outputs")
    write_layers(out / LAYERS_FILE, transmittance)
    images.write_many([(images.write_layer_png, out / f"layer_{n:02d}.png", transmittance[n])
                       for n in range(display.layers)])
    # the simulated views show what the stack shows (the exact trace through refracting slabs),
    # one view row at a time by matrix-free kernels (an explicit matrix would be rebuilt per row)
    exact_views = display.refracting and proj.model != "exact"
    if exact_views or (settings.projector == "explicit" and plan.grid is None):
        out_proj = build_projector(lf, display, replace(settings, projector="matrix-free"), printer,
                                   "exact" if display.refracting else None)
    else:
        out_proj = proj
    view_rmse, view_psnr = write_views(out_proj, alpha[..., :plan.channels_solved], lf.data,
                                       images.ensure_dir(out / "views"), settings.ray_samples)
    mse_total = float(np.mean(view_rmse**2))
    if tiles:  # the tiled solve has no global iterations: record start and end
        clear = float(np.mean([np.mean((1.0 - lf.data[i].astype(np.float64)) ** 2)
                               for i in range(lf.views[0])]))
        h = history[-1]
        history = [HistoryEntry(0, 0.0, math.sqrt(clear), psnr_from_mse(clear)),
                   HistoryEntry(h.iteration, h.seconds, math.sqrt(mse_total), psnr_from_mse(mse_total))]
    missed = proj.missed_rays()
    write_text(out / "history.csv", SolveResult(transmittance, alpha, history, stopped_by,
                                                solver_info).history_csv())
    total_seconds = time.perf_counter() - t_start
    final = history[-1]
    metrics = {
        "psnr_db": psnr_from_mse(mse_total),
        "rmse": float(np.sqrt(mse_total)),
        "seconds": final.seconds,
        "setup_seconds": setup_seconds,
        "total_seconds": total_seconds,
        "iterations": final.iteration,
        "stopped_by": stopped_by,
        "layers": display.layers,
        "ray_model": proj.model,
        "resolution": [display.rows, display.cols],
        "views": list(lf.views),
        "light_field_resolution": list(lf.resolution),
        "channels": lf.channels,
        "solver": solver_info,
        "interpolation": settings.interpolation,
        "ray_samples": settings.ray_samples,
        "projector": settings.projector,
        "unreached_pixels": plan.unreached_pixels,
        "missed_rays": missed,
        "channels_solved": plan.channels_solved,
        "tiles": tiles,
        "per_view_psnr_db": np.round(view_psnr, 3).tolist(),
        "per_view_rmse": np.round(view_rmse, 6).tolist(),
    }
    write_json(out / "metrics.json", metrics)
    meta = {
        "display": display.to_dict(),
        "geometry": lf.geometry.to_dict(),
        "views": list(lf.views),
        "resolution": list(lf.resolution),
        "channels": lf.channels,
        "interpolation": settings.interpolation,
        "input": input_desc,
        "scene": scene,
        "solver": solver_info,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "printer": None if printer is None else {
            "name": printer.name, "source": printer.source, "dpi": printer.dpi,
            "calibrated": printer.calibrated, "psf": printer.psf.model,
            "layer_min_transmission": printer.layer_min_transmission},
        "metrics": {k: metrics[k] for k in ("psnr_db", "rmse", "seconds", "iterations")},
        **({"input_options": input_options} if input_options else {}),
    }
    write_result_json(out / RESULT_FILE, meta)
    write_report(out, meta=meta, metrics=metrics, history=history,
                 views=report_views(lf.views), transmittance=transmittance)
    return metrics
