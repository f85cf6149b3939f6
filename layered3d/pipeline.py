"""The optimisation pipeline behind ``layered3d optimize`` and ``demo``: solve, simulate, write."""

from __future__ import annotations

import contextlib
import datetime as _dt
import functools
import math
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fab.print_model import print_model as printer_print_model
from fab.printed_projector import PrintedProjector
from fab.profile import PrinterProfile
from fab.psf import InkBlur
from layered3d import images
from layered3d.errors import UserError
from layered3d.jobfile import job_toml
from layered3d.report import write_report
from optimize.as_printed import (
    DEFAULT_VIEW_SAMPLES,
    VIEW_BLOCK_BYTES,
    PrintModel,
    as_printed_columns,
    printed_layers,
)
from optimize.atomic import write_json, write_text
from optimize.colour import linear_to_srgb, srgb_to_uint8
from optimize.display import Display
from optimize.lightfield import LightField
from optimize.memory import resident_memory, return_freed_memory
from optimize.metrics import error_map, per_view_metrics, psnr_from_mse
from optimize.plan import PRINT_MODEL_CHOICES, Plan, make_plan
from optimize.problem import Problem, prepare_problem
from optimize.projectors import REFRACTION_MODELS, Projector
from optimize.rays import Interpolation
from optimize.resultdir import (
    LAYERS_FILE,
    RESULT_FILE,
    ResultRecord,
    write_layers,
    write_result_json,
)
from optimize.solvers.base import Cancel, HistoryEntry, ProgressCallback, SolveResult, Step, StopRules
from optimize.solvers.registry import SOLVER_NAMES, check_options, get_solver, run_solver
from optimize.streamed import AnyLightField, StreamedLightField, iter_views, rebind, window_reader
from optimize.supersample import pixel_average_projector
from optimize.tiling import solve_tiled
from optimize.validation import require_int_at_least

if TYPE_CHECKING:  # (layered3d.closedloop imports the spec, which imports this module)
    from layered3d.closedloop import FixedLayers

SOLVERS = SOLVER_NAMES


@dataclass(frozen=True)
class SolveSettings:
    """How to solve: solver, stopping rules, interpolation and projector implementation.

    ``relaxation`` ``None`` means the solver's default; ``options`` are solver-specific
    keyword options (see :data:`optimize.solvers.registry.SOLVERS`). ``refraction`` is the ray
    model asked for with a refracting stack: ``"exact"``, ``"paraxial"``, or ``None``/``"auto"``
    (the plan chooses, :func:`optimize.plan.choose_refraction`). ``ray_samples`` ``K > 1`` solves
    with ``K × K`` rays per view pixel whose transmittances are averaged
    (:mod:`optimize.supersample`); with ``nearest`` weights and the exact ray model that is
    the as-printed model itself. ``print_model`` ``"on"`` solves with the as-printed model
    itself (nearest weights, the print model's rays per view pixel, exact refraction), ``"off"``
    with the model above, ``"auto"`` lets the plan's probe decide
    (:func:`optimize.model_choice.choose_print_model`).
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
    print_model: str = "auto"

    def __post_init__(self) -> None:
        require_int_at_least("ray_samples", self.ray_samples, 1)
        if self.interpolation == "box" and self.ray_samples > 1:
            raise ValueError("box weights model the whole view pixel's footprint on one ray; "
                             "with several rays per view pixel (ray_samples > 1) use nearest or "
                             "bilinear")
        if self.interpolation == "box" and self.refraction == "exact":
            raise ValueError("box weights have no exact-refraction kernels: use refraction "
                             "paraxial (or auto) with box, or another interpolation")
        if self.print_model not in PRINT_MODEL_CHOICES:
            raise ValueError(f"print_model must be one of {', '.join(PRINT_MODEL_CHOICES)}, "
                             f"got {self.print_model!r}")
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


def build_projector(lf: AnyLightField, display: Display, settings: SolveSettings,
                    printer: PrinterProfile | None = None,
                    refraction: str | None = None) -> Projector:
    """The projector of ``lf`` on ``display``; with a ``printer`` profile ``P K``, the ink
    spread folded in. ``refraction`` (the plan's model) overrides ``settings.refraction``;
    ``None`` and ``"auto"`` give :func:`optimize.projectors.make_projector`'s default."""
    model = refraction or settings.refraction
    proj: Projector = pixel_average_projector(lf.geometry, display, lf.views, lf.resolution,
                                              settings.ray_samples, settings.interpolation,
                                              settings.projector,
                                              refraction=None if model == "auto" else model)
    if printer is not None:
        blur = InkBlur.from_profile(printer, (display.height_mm, display.width_mm),
                                    (display.rows, display.cols))
        proj = PrintedProjector(proj, blur)
    return proj


def settled(settings: SolveSettings, plan: Plan) -> SolveSettings:
    """``settings`` with the plan's model choices applied: the print model's weights and rays
    (:attr:`Plan.print_model`) and the refraction model it settled."""
    sm = plan.solver_model
    return replace(settings, interpolation=sm.get("interpolation", settings.interpolation),
                   ray_samples=sm.get("ray_samples", settings.ray_samples),
                   refraction=plan.refraction_model or settings.refraction,
                   print_model="on" if plan.print_model else "off")


def setup_problem(lf: LightField, display: Display, settings: SolveSettings,
                  printer: PrinterProfile | None = None) -> tuple[Projector, Problem]:
    """Build the projector and the problem of ``lf`` on ``display`` with ``settings`` as given
    (see :func:`build_projector`; :func:`settled` applies a plan's choices first)."""
    proj = build_projector(lf, display, settings, printer)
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


def plan_for(lf: AnyLightField, display: Display, settings: SolveSettings, *,
             memory_budget: int | None = None, workers: int = 1, tile_px: int | None = None,
             overlap: float = 0.5, printer: PrinterProfile | None = None,
             baseline_scale: float = 1.0, baseline_reason: str = "baseline as given",
             view_samples: int = DEFAULT_VIEW_SAMPLES) -> Plan:
    """The plan of solving ``lf`` on ``display`` (see :func:`optimize.plan.make_plan`); with a
    ``printer`` the unreached layer pixels are those of its model ``P K``. A light field
    streamed from disk (:class:`optimize.streamed.StreamedLightField`) is planned with what the
    process holds now as its resident part."""
    spread = None
    if printer is not None:
        blur = InkBlur.from_profile(printer, (display.height_mm, display.width_mm),
                                    (display.rows, display.cols))

        def spread(sums: np.ndarray) -> np.ndarray:
            return blur.adjoint(sums[..., None].astype(np.float32))[..., 0]

    streamed = isinstance(lf, StreamedLightField)
    return make_plan(lf.geometry, display, lf.views, lf.resolution, lf.channels, window_reader(lf),
                     interpolation=settings.interpolation, iterations=settings.iterations,
                     memory_budget=memory_budget,
                     resident_bytes=resident_memory() if streamed else lf.nbytes, workers=workers,
                     overlap=overlap, tile_px=tile_px,
                     allow_tiling=printer is None and settings.ray_samples == 1,
                     baseline_scale=baseline_scale, baseline_reason=baseline_reason,
                     refraction_model=settings.refraction, projector=settings.projector,
                     ray_samples=settings.ray_samples, print_model=settings.print_model,
                     view_samples=view_samples, time_budget=settings.time_budget,
                     column_spread=spread, streamed=streamed)


def _solve_planned(lf: AnyLightField, settings: SolveSettings, plan: Plan,
                   proj, rules: StopRules, on_step, on_tile, executor, workers: int,
                   cancel: Cancel | None = None, on_progress: ProgressCallback | None = None,
                   fixed: FixedLayers | None = None
                   ) -> tuple[np.ndarray, list[HistoryEntry], str, dict, list[dict]]:
    """Solve as planned; returns absorbance with the solved channels, history, stop rule, solver, tiles.

    A streamed light field is read whole only for an untiled solve (the plan found that it
    fits); tiles read their windows, in the worker itself where tiles run on ``executor``."""
    solved = plan.channels_solved
    solver = settings.solver_function()
    if plan.grid is None:
        if isinstance(lf, LightField):
            data = lf.data[..., :solved] if solved < lf.channels else lf.data
        else:
            data = window_reader(lf, solved)(slice(0, lf.resolution[0]), slice(0, lf.resolution[1]))
        held = None if fixed is None else (fixed.layers, fixed.absorbance(data.shape[4]))
        try:
            problem = prepare_problem(proj, data, held)
        except ValueError as exc:
            raise UserError(f"--fixed: {exc}") from None
        del data
        result = solver(problem, rules=rules, relaxation=settings.relaxation, initial=None,
                        callback=on_step, cancel=cancel, progress=on_progress)
        return result.absorbance, result.history, result.stopped_by, result.solver, []
    held = None if fixed is None else (fixed.layers, fixed.absorbance(solved))
    tiled = solve_tiled(proj.layout, window_reader(lf, solved), solved, plan.grid, solver,
                        fixed=held,
                        rules=rules, relaxation=settings.relaxation, projector=settings.projector,
                        executor=executor, max_pending=2 * workers, on_tile=on_tile,
                        send_reader=executor is not None and isinstance(lf, StreamedLightField))
    iters = max((t["iterations"] for t in tiled.tiles), default=0)
    return tiled.absorbance, [HistoryEntry(iters, tiled.seconds, 0.0, 0.0)], "iterations", \
        {"name": settings.solver, "relaxation": settings.relaxation, "tiled": True}, tiled.tiles


@dataclass(frozen=True)
class ViewErrors:
    """Per-view errors ``(U, V)`` of the simulated views against the input, two models.

    ``model_*``: the solver's own model (what it optimised); ``printed_*``: the as-printed
    model (:mod:`optimize.as_printed`), what the printed, assembled display shows.
    """

    model_rmse: np.ndarray
    model_psnr: np.ndarray
    printed_rmse: np.ndarray
    printed_psnr: np.ndarray
    printed_srgb_rmse: np.ndarray
    printed_srgb_psnr: np.ndarray

    @staticmethod
    def _total(rmse: np.ndarray) -> tuple[float, float]:
        mse = float(np.mean(rmse**2))
        return math.sqrt(mse), psnr_from_mse(mse)

    @property
    def model(self) -> tuple[float, float]:
        """RMSE and PSNR (dB) of all views, solver model."""
        return self._total(self.model_rmse)

    @property
    def printed(self) -> tuple[float, float]:
        """RMSE and PSNR (dB) of all views, as printed."""
        return self._total(self.printed_rmse)

    @property
    def printed_srgb(self) -> tuple[float, float]:
        """RMSE and PSNR (dB) of all views as printed, in sRGB values (perceptual)."""
        return self._total(self.printed_srgb_rmse)


@dataclass(frozen=True)
class WrittenViews:
    """What :func:`write_views` wrote and measured: the per-view errors and the 8-bit sRGB
    frames of the report's parallax animations (:func:`layered3d.images.parallax_frame`),
    keyed by view ``(i, j)``, of the views as printed and of the input."""

    errors: ViewErrors
    printed_frames: dict[tuple[int, int], np.ndarray]
    input_frames: dict[tuple[int, int], np.ndarray]


def _write_view(views_dir: Path, name: str, sim: np.ndarray, error: np.ndarray,
                source: np.ndarray | None, framed: bool
                ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Write one view as printed (``sim``, 8-bit sRGB), its error map (``error``, 8-bit
    colours) and the input (``source``, 8-bit sRGB, where the report shows it); returns the
    parallax frames of both where the view is on the animation's path (``framed``)."""
    images.write_png(views_dir / f"sim_{name}.png", sim, images.PREVIEW_COMPRESSION)
    images.write_png(views_dir / f"error_{name}.png", error, images.PREVIEW_COMPRESSION)
    if source is not None:
        images.write_png(views_dir / f"input_{name}.png", source, images.PREVIEW_COMPRESSION)
    if not framed:
        return None, None
    return images.parallax_frame(sim), None if source is None else images.parallax_frame(source)


class ViewWrites:
    """The PNG writes of blocks of views (:func:`_write_view` on a pool's threads) with at
    most two blocks in flight, and the parallax frames they return (:func:`view_writes`)."""

    def __init__(self, pool: Executor) -> None:
        self.pool = pool
        self.block: list[tuple[tuple[int, int], Future]] = []
        self.pending: list[list[tuple[tuple[int, int], Future]]] = []
        self.written: list[tuple[tuple[int, int], Future]] = []

    def write(self, ij: tuple[int, int], views_dir: Path, sim: np.ndarray, error: np.ndarray,
              source: np.ndarray | None, framed: bool) -> None:
        """Queue view ``ij``'s pictures (8-bit: see :func:`_write_view`) in the current block."""
        self.block.append((ij, self.pool.submit(_write_view, views_dir, images.view_name(*ij),
                                                sim, error, source, framed)))

    def end_block(self) -> None:
        """Close the current block; the block before it is written before this returns (so
        the next block renders while this one's PNGs encode)."""
        self.pending.append(self.block)
        self.block = []
        if len(self.pending) > 1:
            older = self.pending.pop(0)
            for _ij, f in older:
                f.result()
            self.written += older

    def finish(self, errors: list[np.ndarray]) -> WrittenViews:
        """Wait for every write; the per-view ``errors`` (six ``(U, V)`` arrays, in
        :class:`ViewErrors`' order) and the frames."""
        self.written += [job for jobs in [*self.pending, self.block] for job in jobs]
        results = [(ij, f.result()) for ij, f in self.written]
        printed_frames = {ij: sim for ij, (sim, _source) in results if sim is not None}
        input_frames = {ij: source for ij, (_sim, source) in results if source is not None}
        return WrittenViews(ViewErrors(*errors), printed_frames, input_frames)


@contextlib.contextmanager
def view_writes(pool: Executor | None) -> Iterator[ViewWrites]:
    """:class:`ViewWrites` on ``pool`` (``None``: a pool of its own, shut down after)."""
    own_pool = pool is None
    workers = pool or ThreadPoolExecutor(max_workers=images.WRITE_THREADS)
    try:
        yield ViewWrites(workers)
    finally:
        if own_pool:
            workers.shutdown(wait=True, cancel_futures=True)


def write_views(proj: Projector, alpha: np.ndarray, light_field: np.ndarray, views_dir: Path, *,
                display: Display, geometry, transmittance: np.ndarray,
                print_model: PrintModel, pool: ThreadPoolExecutor | None = None,
                block_bytes: int = VIEW_BLOCK_BYTES) -> WrittenViews:
    """Simulate every view as printed, write it with its error map (and the input for the
    report's views), and return the per-view errors in the solver model and as printed, with
    the parallax animations' frames.

    A block of whole view columns at a time (at most ``block_bytes`` of float32 views,
    :func:`optimize.as_printed.as_printed_columns`; projectors restricted to it): a kernel call
    resamples the layers once for each view column it renders, so each column is resampled
    once per sub-pixel point, and the simulated light field need not exist whole (the float32
    sum of the views as printed, one sample in flight and the solver model's views take about
    three times ``block_bytes``). The PNGs are encoded on ``pool``'s threads (zlib and OpenCV
    release the GIL) from 8-bit pictures while the next block renders; at most two blocks are
    in flight. ``alpha`` (the solver model's absorbance) and ``transmittance`` (the masks to
    print) may hold one channel for a grey light field; the views are repeated to the light
    field's channels.
    """
    u_count, v_count = light_field.shape[:2]
    errors = [np.empty((u_count, v_count)) for _ in range(6)]
    # the input views the report shows, and those of the parallax animations
    path = set(images.parallax_path((u_count, v_count)))
    shown_views = set(report_views((u_count, v_count))) | path
    printed = printed_layers(display, transmittance, print_model)
    channels = light_field.shape[4]

    def full(view: np.ndarray) -> np.ndarray:
        return np.repeat(view, channels, axis=-1) if view.shape[-1] != channels else view

    with view_writes(pool) as writes:
        for cols, block in as_printed_columns(printed, geometry, light_field.shape[:2],
                                              light_field.shape[2:4], print_model.view_samples,
                                              block_bytes):
            model = (proj if cols.stop - cols.start == v_count else
                     proj.restrict_views(None, np.arange(cols.start, cols.stop))).emitted(alpha)
            for i in range(u_count):
                for b, j in enumerate(range(cols.start, cols.stop)):
                    model_view, view, given = full(model[i, b]), full(block[i, b]), light_field[i, j]
                    for k, (sim, ref) in ((0, (model_view, given)), (2, (view, given))):
                        rmse, psnr_db = per_view_metrics(sim[None, None], ref[None, None])
                        errors[k][i, j], errors[k + 1][i, j] = rmse[0, 0], psnr_db[0, 0]
                    # sRGB once per view, for the perceptual error and the pictures; the
                    # pictures as 8-bit arrays, so a block waiting for its PNGs holds little
                    encoded, encoded_given = linear_to_srgb(view), linear_to_srgb(given)
                    rmse, psnr_db = per_view_metrics(encoded[None, None], encoded_given[None, None])
                    errors[4][i, j], errors[5][i, j] = rmse[0, 0], psnr_db[0, 0]
                    source = (srgb_to_uint8(encoded_given) if (i, j) in shown_views else None)
                    writes.write((i, j), views_dir, srgb_to_uint8(encoded),
                                 images.error_colours(error_map(view, given)), source,
                                 (i, j) in path)
            del model, block
            writes.end_block()
        return writes.finish(errors)


def clear_mse(lf: AnyLightField) -> float:
    """Mean squared error of showing nothing (clear layers, every ray 1) against ``lf``,
    one view row at a time (streamed: one view at a time)."""
    if isinstance(lf, LightField):
        return float(np.mean([np.mean((1.0 - lf.data[i].astype(np.float64)) ** 2)
                              for i in range(lf.views[0])]))
    return float(np.mean([np.mean((1.0 - view.astype(np.float64)) ** 2)
                          for view in iter_views(lf)]))


def transmittance_of(alpha: np.ndarray, max_absorbance: float) -> np.ndarray:
    """The masks of the absorbance ``alpha`` ``(N, H, W, C)``: ``exp(−alpha)`` clipped to
    ``[exp(−max_absorbance), 1]``, float32, computed in float64 one layer at a time (no
    whole-stack float64 temporaries)."""
    out = np.empty(alpha.shape, np.float32)
    lo = math.exp(-max_absorbance)
    for n in range(alpha.shape[0]):
        out[n] = np.clip(np.exp(-alpha[n].astype(np.float64)), lo, 1.0)
    return out


def left_clear(proj: Projector | None, transmittance: np.ndarray, plan: Plan) -> int:
    """Layer pixels that no ray of the solve's model reaches (directly or, with a printer,
    through the ink spread: the zeros of ``(P K)ᵀ 1``) and that the masks leave clear in every
    channel: what the unreached-pixels note counts. ``proj``: the untiled solve's projector
    (``None`` for a tiled solve, whose tiles counted what the plan counts)."""
    if proj is None:
        return plan.unreached_pixels
    unreached = np.asarray(proj.column_sums()) <= 0  # (N, H, W)
    clear = np.all(transmittance >= 1.0, axis=-1)
    return int(np.count_nonzero(unreached & clear))


def unreached_note(metrics: dict, printer: PrinterProfile | None) -> str | None:
    """The note on layer pixels no ray reaches (``None`` when every one is reached), counted
    in layer pixels of all layers, as :func:`left_clear` counts them."""
    n = int(metrics["unreached_pixels"])
    if not n:
        return None
    total = int(metrics["layer_pixels"])
    through = (" (directly or through the ink spread)"
               if printer is not None and printer.psf.model != "none" else "")
    return (f"{n:,} of the {total:,} layer pixels ({100 * n / total:.2g} % of the layers' area) "
            f"are reached by no ray{through}: not optimised, printed clear")


def model_description(settings: SolveSettings, model: str, printer: PrinterProfile | None) -> str:
    """The solver's model in words (``metrics.json`` → ``solver_model``)."""
    rays = (f"{settings.ray_samples}×{settings.ray_samples} rays per view pixel (averaged)"
            if settings.ray_samples > 1 else "one ray per view pixel")
    refraction = {"air": "no refraction (air)", "paraxial": "paraxial refraction (d/n)",
                  "exact": "exact refraction (Snell)"}[model]
    ink = ", ink spread P K" if printer is not None else ""
    return f"{settings.interpolation} weights, {rays}, {refraction}{ink}"


def run_optimize(lf: AnyLightField, display: Display, settings: SolveSettings, out_dir: str | Path,
                 *, scene: str, input_desc: str, input_options: dict | None = None,
                 on_step: Callable[[Step], object] | None = None,
                 on_stage: Callable[[str], None] | None = None,
                 printer: PrinterProfile | None = None, plan: Plan | None = None,
                 executor=None, workers: int = 1,
                 on_tile: Callable[[int, int, object], object] | None = None,
                 print_model: PrintModel | None = None, job: dict | None = None,
                 cancel: Cancel | None = None,
                 on_progress: ProgressCallback | None = None,
                 fixed: FixedLayers | None = None, closed_loop: dict | None = None) -> dict:
    """Solve for the layers of ``lf`` on ``display`` and write every output to ``out_dir``.

    ``fixed`` layers (:class:`layered3d.closedloop.FixedLayers`) are kept as printed and the
    others solved around them (every solver but ``lsq``; untiled); ``closed_loop`` is recorded
    in ``metrics.json``. A display with poses (:attr:`optimize.display.Display.poses`) is
    solved, simulated and reported at its poses.

    Returns the metrics written to ``metrics.json``. ``on_step`` receives every solver step
    (progress bars, early stop), ``on_progress`` the heartbeats of an untiled solve within
    long iterations (:class:`~optimize.solvers.base.Progress`, ``lsq``); ``on_stage`` a short
    text when a new stage begins. With a
    ``printer`` profile the model includes its ink spread (``P K``): the layers written are
    what to print. The views written, their error maps and ``psnr_as_printed_db`` show the
    masks as printed (:mod:`optimize.as_printed`); ``psnr_model_db`` is the solver model's.

    ``plan`` (default: :func:`plan_for` with its defaults) says what is solved: views dropped,
    one channel for a grey scene, 1-D row bands, tiles (run on ``executor`` if given, e.g. a
    process pool or a dask client's executor, with ``workers`` tiles in flight), the geometry
    (baseline scaled or not). It is written to ``plan.json``. ``input_options`` (format,
    grid, selection; see :func:`layered3d.options.input_options`) are stored in
    ``result.json`` so that ``simulate`` can load the same input again. ``print_model`` is the
    as-printed model of the views written and of ``psnr_as_printed_db`` (default: the
    printer's, :func:`fab.print_model.print_model`, with the default view samples). ``job``
    (:meth:`layered3d.jobfile.Job.to_dict`) is recorded in ``result.json`` for ``rerun``.
    ``cancel`` (a :class:`threading.Event` or a process's event), once set, stops an untiled
    solve after the iteration in progress (``lsq``: within it; ``stopped_by ==
    "cancelled"``); the layers reached are written as usual.

    A light field streamed from disk (:class:`optimize.streamed.StreamedLightField`) is never
    read whole: tiles read their windows, the views are written a few at a time
    (:mod:`layered3d.streamed_views`), and freed arrays go back to the system
    (:func:`optimize.memory.return_freed_memory`), so the process stays within the plan's
    memory budget.
    """
    stage = on_stage or (lambda _text: None)
    t_start = time.perf_counter()
    if isinstance(lf, StreamedLightField):  # the budget holds the whole process: freed arrays
        return_freed_memory()  # must leave it, not stay in malloc's heap
    out = images.ensure_dir(out_dir)
    plan = plan or plan_for(lf, display, settings, printer=printer,
                            view_samples=(print_model.view_samples if print_model else
                                          DEFAULT_VIEW_SAMPLES))
    settings = settled(settings, plan)
    write_json(out / "plan.json", plan.to_dict())
    if (len(plan.keep_view_rows), len(plan.keep_view_cols)) != lf.views:
        lf = rebind(lf, plan.geometry, (plan.keep_view_rows, plan.keep_view_cols))
    elif plan.geometry != lf.geometry:
        lf = rebind(lf, plan.geometry)
    stage("setting up the projector")
    # tiles build their own projectors, and the output stage only needs forward projections of
    # view rows: the explicit matrix is built whole only for an untiled explicit solve
    proj = build_projector(lf, display, settings if plan.grid is None else
                           replace(settings, projector="matrix-free"), printer,
                           plan.refraction_model)
    setup_seconds = time.perf_counter() - t_start
    stage("solving" if plan.grid is None else f"solving {len(plan.grid.tiles())} tiles")
    rules = settings.rules()
    if plan.grid is not None and display.rotated:
        raise UserError(f"this solve is planned in {len(plan.grid.tiles())} tiles, and tiled "
                        "solves do not support a rotated layer (--poses) yet: raise "
                        "--memory-budget (or reduce the problem) so that it runs untiled")
    alpha, history, stopped_by, solver_info, tiles = _solve_planned(
        lf, settings, plan, proj, rules, on_step, on_tile, executor, workers, cancel,
        on_progress, fixed)
    if alpha.shape[3] != lf.channels:
        alpha = np.repeat(alpha, lf.channels, axis=3)
    transmittance = transmittance_of(alpha, display.max_absorbance)
    if fixed is not None:  # exactly the masks printed (no round trip through the log)
        kept = list(fixed.layers)
        transmittance[kept] = np.broadcast_to(fixed.transmittance[kept],
                                              transmittance[kept].shape)
    stage("simulating and writing outputs")
    # one pool encodes every PNG and the layers' archive (zlib releases the GIL) while the
    # views render
    with ThreadPoolExecutor(max_workers=images.WRITE_THREADS) as pool:
        files = [pool.submit(write_layers, out / LAYERS_FILE, transmittance)]
        files += [pool.submit(images.write_layer_png, out / f"layer_{n:02d}.png", transmittance[n])
                  for n in range(display.layers)]
        # the solver-model views come from the solve's own model, a block of view rows at a
        # time by matrix-free kernels (an explicit matrix would be rebuilt per block; tiles have
        # no projector of the whole); the views written and the as-printed numbers come from
        # the print model
        if settings.projector == "explicit" and plan.grid is None:
            out_proj = build_projector(lf, display, replace(settings, projector="matrix-free"),
                                       printer, plan.refraction_model)
        else:
            out_proj = proj
        pm = print_model or printer_print_model(printer, display, DEFAULT_VIEW_SAMPLES)
        clear_streamed = None
        if isinstance(lf, StreamedLightField):  # the input stays on disk, views a few at a time
            from layered3d.streamed_views import write_views_streamed

            # once the masks are written only the absorbance and the printed layers are held
            # while the views render; the masks are computed again after (identical values)
            for f in files:
                f.result()
            files = []
            del transmittance
            written, clear_streamed = write_views_streamed(
                out_proj, alpha[..., :plan.channels_solved], lf, images.ensure_dir(out / "views"),
                display=display, geometry=lf.geometry,
                transmittance=transmittance_of(alpha[..., :plan.channels_solved],
                                               display.max_absorbance),
                print_model=pm, pool=pool, block=plan.output_views or 1)
            transmittance = transmittance_of(alpha, display.max_absorbance)
        else:
            written = write_views(out_proj, alpha[..., :plan.channels_solved], lf.data,
                                  images.ensure_dir(out / "views"), display=display,
                                  geometry=lf.geometry,
                                  transmittance=transmittance[..., :plan.channels_solved],
                                  print_model=pm, pool=pool, block_bytes=VIEW_BLOCK_BYTES)
        errors = written.errors
        model_rmse, model_psnr = errors.model
        printed_rmse, printed_psnr = errors.printed
        srgb_rmse, srgb_psnr = errors.printed_srgb
        if tiles:  # the tiled solve has no global iterations: record start and end
            clear = clear_streamed if clear_streamed is not None else clear_mse(lf)
            h = history[-1]
            history = [HistoryEntry(0, 0.0, math.sqrt(clear), psnr_from_mse(clear)),
                       HistoryEntry(h.iteration, h.seconds, model_rmse, model_psnr)]
        missed = proj.missed_rays()
        unreached = left_clear(proj if plan.grid is None else None, transmittance, plan)
        write_text(out / "history.csv", SolveResult(transmittance, alpha, history, stopped_by,
                                                    solver_info).history_csv())
        del alpha  # not needed by the report: one layer stack less held while it is written
        total_seconds = time.perf_counter() - t_start
        final = history[-1]
        metrics = {
            "psnr_as_printed_db": printed_psnr,
            "rmse_as_printed": printed_rmse,
            "psnr_model_db": model_psnr,
            "rmse_model": model_rmse,
            "psnr_as_printed_srgb_db": srgb_psnr,
            "rmse_as_printed_srgb": srgb_rmse,
            "as_printed": pm.summary(display),
            "solver_model": model_description(settings, proj.model, printer),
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
            "unreached_pixels": unreached,
            "layer_pixels": display.layers * display.rows * display.cols,
            "missed_rays": missed,
            "channels_solved": plan.channels_solved,
            "tiles": tiles,
            "per_view_psnr_as_printed_db": np.round(errors.printed_psnr, 3).tolist(),
            "per_view_rmse_as_printed": np.round(errors.printed_rmse, 6).tolist(),
            "per_view_psnr_as_printed_srgb_db": np.round(errors.printed_srgb_psnr, 3).tolist(),
            "per_view_psnr_model_db": np.round(errors.model_psnr, 3).tolist(),
            "per_view_rmse_model": np.round(errors.model_rmse, 6).tolist(),
        }
        if closed_loop:  # the stack as built: poses and the layers kept as printed
            metrics["closed_loop"] = dict(closed_loop)
        if fixed is not None and not isinstance(lf, StreamedLightField):
            stage("simulating the design as designed and as assembled")
            metrics["closed_loop"] = {**metrics.get("closed_loop", {}), **fixed.compared(
                display, lf, pm, printed_psnr)}
        write_json(out / "metrics.json", metrics)
        record = ResultRecord(
            display=display, geometry=lf.geometry.to_dict(), views=lf.views,
            resolution=lf.resolution, channels=lf.channels, interpolation=settings.interpolation,
            input=input_desc, scene=scene, solver=solver_info,
            created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            printer=None if printer is None else {
                "name": printer.name, "source": printer.source, "dpi": printer.dpi,
                "calibrated": printer.calibrated, "psf": printer.psf.model,
                "layer_min_transmission": printer.layer_min_transmission},
            metrics={k: metrics[k] for k in ("psnr_as_printed_db", "rmse_as_printed",
                                             "psnr_as_printed_srgb_db", "psnr_model_db",
                                             "rmse_model", "seconds", "iterations")},
            ray_samples=settings.ray_samples, view_samples=pm.view_samples,
            input_options=input_options or None, job=job or None)
        meta = record.to_dict()
        write_result_json(out / RESULT_FILE, record)
        if job:  # the same job as a file to edit and run with --config
            write_text(out / "job.toml", job_toml(job))
        write_report(out, meta=meta, metrics=metrics, history=history,
                     views=report_views(lf.views), transmittance=transmittance,
                     printed_frames=written.printed_frames, input_frames=written.input_frames,
                     pool=pool)
        for f in files:
            f.result()
    return metrics
