"""The optimisation pipeline behind ``layered3d optimize`` and ``demo``: solve, simulate, write."""

from __future__ import annotations

import datetime as _dt
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fab.printed_projector import PrintedProjector
from fab.profile import PrinterProfile
from fab.psf import InkBlur
from layered3d import images
from layered3d.report import write_report
from optimize.atomic import write_text
from optimize.display import Display
from optimize.lightfield import LightField
from optimize.metrics import error_map, per_view_metrics, psnr_from_mse
from optimize.problem import Problem, prepare_problem
from optimize.projector import Projector, make_projector
from optimize.rays import Interpolation
from optimize.resultdir import LAYERS_FILE, RESULT_FILE, write_layers, write_result_json
from optimize.solvers.base import Step, StopRules
from optimize.solvers.registry import SOLVER_NAMES, check_options, get_solver, run_solver

SOLVERS = SOLVER_NAMES


@dataclass(frozen=True)
class SolveSettings:
    """How to solve: solver, stopping rules, interpolation and projector implementation.

    ``relaxation`` ``None`` means the solver's default; ``options`` are solver-specific
    keyword options (see :data:`optimize.solvers.registry.SOLVERS`).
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

    def __post_init__(self) -> None:
        get_solver(self.solver).check_relaxation(self.relaxation)
        check_options(self.solver, self.options)
        self.rules()

    def rules(self) -> StopRules:
        """The stopping rules."""
        return StopRules(self.iterations, self.time_budget, self.target_psnr, self.tolerance)


def setup_problem(lf: LightField, display: Display, settings: SolveSettings,
                  printer: PrinterProfile | None = None) -> tuple[Projector, Problem]:
    """Build the projector and the problem of ``lf`` on ``display``.

    With a ``printer`` profile the projector is ``P K``, the ink spread folded in.
    """
    proj: Projector = make_projector(lf.geometry, display, lf.views, lf.resolution,
                                     settings.interpolation, settings.projector)
    if printer is not None:
        blur = InkBlur.from_profile(printer, (display.height_mm, display.width_mm),
                                    (display.rows, display.cols))
        proj = PrintedProjector(proj, blur)
    return proj, prepare_problem(proj, lf.data)


def report_views(views: tuple[int, int]) -> list[tuple[int, int]]:
    """Views shown in the report: the four corners and the centre (fewer for small grids)."""
    u, v = views
    picks = [(0, 0), (0, v - 1), (u // 2, v // 2), (u - 1, 0), (u - 1, v - 1)]
    seen: list[tuple[int, int]] = []
    for p in picks:
        if p not in seen:
            seen.append(p)
    return seen


def plan_summary(lf: LightField, display: Display, settings: SolveSettings) -> dict:
    """Sizes and a memory estimate of the solve, printed before it starts."""
    u, v = lf.views
    s, t = lf.resolution
    rays = u * v * s * t
    unknowns = display.unknowns
    lf_bytes = lf.nbytes
    layer_bytes = unknowns * lf.channels * 4
    # light field + log target + displayed light field (after the solve, target freed), plus
    # absorbance, step, accumulators and the previous iterate.
    peak = 2 * lf_bytes + 8 * layer_bytes
    return {
        "rays": rays, "channels": lf.channels, "unknowns": unknowns * lf.channels,
        "light_field_mb": lf_bytes / 2**20, "estimated_peak_mb": peak / 2**20,
        "solver": settings.solver, "iterations": settings.iterations,
        "interpolation": settings.interpolation, "projector": settings.projector,
    }


def run_optimize(lf: LightField, display: Display, settings: SolveSettings, out_dir: str | Path,
                 *, scene: str, input_desc: str, input_options: dict | None = None,
                 on_step: Callable[[Step], object] | None = None,
                 on_stage: Callable[[str], None] | None = None,
                 printer: PrinterProfile | None = None) -> dict:
    """Solve for the layers of ``lf`` on ``display`` and write every output to ``out_dir``.

    Returns the metrics written to ``metrics.json``. ``on_step`` receives every solver step
    (progress bars, early stop); ``on_stage`` a short text when a new stage begins. With a
    ``printer`` profile the model includes its ink spread (``P K``): the layers written are
    what to print, and the simulated views show the printed (blurred) masks.
    ``input_options`` (format, grid, selection; see :func:`layered3d.options.input_options`)
    are stored in ``result.json`` so that ``simulate`` can load the same input again.
    """
    stage = on_stage or (lambda _text: None)
    t_start = time.perf_counter()
    out = images.ensure_dir(out_dir)
    stage("setting up the projector")
    proj, problem = setup_problem(lf, display, settings, printer)
    setup_seconds = time.perf_counter() - t_start
    stage("solving")
    result = run_solver(settings.solver, problem, rules=settings.rules(),
                        relaxation=settings.relaxation, callback=on_step,
                        options=settings.options)
    del problem  # frees the log-domain target before the simulation allocates its light field
    stage("simulating and writing outputs")
    alpha = result.absorbance
    shown = proj.forward(alpha)
    np.negative(shown, out=shown)
    np.exp(shown, out=shown)
    view_rmse, view_psnr = per_view_metrics(shown, lf.data)
    mse_total = float(np.mean(view_rmse**2))
    write_layers(out / LAYERS_FILE, result.transmittance)
    jobs: list[tuple] = []
    for n in range(display.layers):
        jobs.append((images.write_layer_png, out / f"layer_{n:02d}.png", result.transmittance[n]))
    views_dir = images.ensure_dir(out / "views")
    u_count, v_count = lf.views
    for i in range(u_count):
        for j in range(v_count):
            name = images.view_name(i, j)
            jobs.append((images.write_srgb_png, views_dir / f"sim_{name}.png", shown[i, j]))
            jobs.append((images.write_error_png, views_dir / f"error_{name}.png",
                         error_map(shown[i, j], lf.data[i, j])))
    for i, j in report_views(lf.views):
        jobs.append((images.write_srgb_png, views_dir / f"input_{images.view_name(i, j)}.png",
                     lf.data[i, j]))
    images.write_many(jobs)
    write_text(out / "history.csv", result.history_csv())
    total_seconds = time.perf_counter() - t_start
    final = result.final
    metrics = {
        "psnr_db": psnr_from_mse(mse_total),
        "rmse": float(np.sqrt(mse_total)),
        "seconds": final.seconds,
        "setup_seconds": setup_seconds,
        "total_seconds": total_seconds,
        "iterations": final.iteration,
        "stopped_by": result.stopped_by,
        "layers": display.layers,
        "resolution": [display.rows, display.cols],
        "views": list(lf.views),
        "light_field_resolution": list(lf.resolution),
        "channels": lf.channels,
        "solver": result.solver,
        "interpolation": settings.interpolation,
        "projector": settings.projector,
        "unreached_pixels": result.info["unreached_pixels"],
        "missed_rays": result.info["missed_rays"],
        "per_view_psnr_db": np.round(view_psnr, 3).tolist(),
        "per_view_rmse": np.round(view_rmse, 6).tolist(),
    }
    write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    meta = {
        "display": display.to_dict(),
        "geometry": lf.geometry.to_dict(),
        "views": list(lf.views),
        "resolution": list(lf.resolution),
        "channels": lf.channels,
        "interpolation": settings.interpolation,
        "input": input_desc,
        **({"input_options": input_options} if input_options else {}),
        "scene": scene,
        "solver": result.solver,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "printer": None if printer is None else {
            "name": printer.name, "source": printer.source, "dpi": printer.dpi,
            "calibrated": printer.calibrated, "psf": printer.psf.model,
            "layer_min_transmission": printer.layer_min_transmission},
        "metrics": {k: metrics[k] for k in ("psnr_db", "rmse", "seconds", "iterations")},
    }
    write_result_json(out / RESULT_FILE, meta)
    write_report(out, meta=meta, metrics=metrics, history=result.history,
                 views=report_views(lf.views))
    return metrics
