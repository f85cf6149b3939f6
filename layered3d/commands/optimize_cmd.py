"""``layered3d optimize INPUT --out DIR``: light field in, attenuation layers out."""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

from layered3d.commands import command_help
from layered3d.console import progress, say
from layered3d.errors import UsageError
from layered3d.options import (
    add_display_options,
    add_input_options,
    add_solver_options,
    load_printer,
    open_input,
)
from layered3d.outputs import check_output, output_folder
from layered3d.planning import (
    add_plan_options,
    build_plan,
    plan_text,
    stream_threshold,
    tile_executor,
)
from layered3d.progress import solver_progress
from layered3d.spec import JobSpec
from optimize.choices import DEFAULT_VIEW_SAMPLES
from optimize.solvers.base import Cancel, Progress, Step

if TYPE_CHECKING:  # the solve's modules load numba: imported where the command runs, so that
    # `layered3d optimize --help` answers without them (issue 17)
    from layered3d.closedloop import FixedLayers
    from layered3d.pipeline import SolveSettings

#: An event type of a callback (:class:`Step` or :class:`Progress`).
E = TypeVar("E")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``optimize`` subcommand."""
    p = sub.add_parser("optimize", help=command_help("optimize"),
                       description=__doc__ + "\n\n" + (
                           "Two-value options are vertical first (rows, height); one value means both."),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_input_options(p)
    add_display_options(p)
    add_solver_options(p)
    add_plan_options(p)
    g = p.add_argument_group(
        "the stack as built", "re-solve around the layers already printed and mounted "
        "(see README: sequential build)")
    g.add_argument("--poses", metavar="FILE.json",
                   help="every sheet's measured pose: alignment.json of `layered3d "
                        "check-alignment`, or a hand-written file of sheets and misalignment")
    g.add_argument("--fixed", metavar="LAYERS",
                   help="layers kept as printed, e.g. 1,2 or 1-3 (1 = nearest the backlight); "
                        "needs --from")
    g.add_argument("--from", dest="from_result", metavar="RESULT",
                   help="result folder the --fixed layers were printed from")
    p.add_argument("--out", required=True, metavar="DIR", help="result directory")
    p.set_defaults(func=run)


def solve_and_report(lf, display, settings: SolveSettings, out: str | Path, scene: str,
                     input_desc: str,
                     printer=None, plan=None, executor=None, workers: int = 1, *,
                     input_options: dict | None = None, geometry_source: str | None = None,
                     notes: tuple[str, ...] = (), view_samples: int = DEFAULT_VIEW_SAMPLES,
                     job: dict | None = None, shown_out: str | os.PathLike | None = None,
                     observer: Callable[[Step], object] | None = None,
                     cancel: Cancel | None = None,
                     on_stage: Callable[[str], object] | None = None,
                     on_progress: Callable[[Progress], object] | None = None,
                     fixed: FixedLayers | None = None,
                     closed_loop: dict | None = None) -> dict:
    """Print the plan, run the pipeline with progress, print the outcome; returns metrics.

    ``fixed`` layers are kept as printed (:mod:`layered3d.closedloop`); ``closed_loop`` is
    its record for ``metrics.json``.

    ``out`` is where the files are written (a staging folder, see
    :func:`layered3d.outputs.output_folder`); ``shown_out`` the folder named in the messages
    (default ``out``). ``observer`` also receives every solver step (after the progress bar),
    ``on_progress`` every heartbeat within a long iteration (after the bar), ``on_stage``
    every stage's text, and ``cancel`` stops the solve (see
    :func:`layered3d.pipeline.run_optimize`).
    """
    from fab.print_model import print_model as printer_print_model
    from layered3d.pipeline import plan_for, run_optimize, settled, unreached_note

    if geometry_source:
        u, v = lf.views
        s, t = lf.resolution
        say(f"input: {u}×{v} views × {s}×{t} px × {lf.channels} channel(s); "
              f"{lf.geometry.kind} geometry from {geometry_source}")
    for note in notes:
        say(f"note: {note}")
    plan = plan or plan_for(lf, display, settings, printer=printer, view_samples=view_samples)
    say(plan_text(plan))
    settings = settled(settings, plan)
    print_model = printer_print_model(printer, display, view_samples)
    rays = (f", {settings.ray_samples}×{settings.ray_samples} rays per view pixel"
            if settings.ray_samples > 1 else "")
    say(f"solver: {settings.solver}, {settings.iterations} iterations, {settings.interpolation}"
          f"{rays}, {settings.projector} projector")
    if printer is not None:
        say(f"printer: {printer.name} ({printer.dpi:g} dpi, ink spread {printer.psf.model}"
              f"{'' if printer.calibrated else ', UNCALIBRATED'}): layers {display.rows}×{display.cols}, "
              f"minimum transmission {display.min_transmission:g}")
    on_step: Callable[[Step], object] | None = None
    on_beat: Callable[[Progress], object] | None = None
    close: Callable[[], None] = _nothing
    if plan.grid is None:
        shown = solver_progress(settings.iterations, settings.solver.upper())
        on_step = shown.on_step if observer is None else _both(shown.on_step, observer)
        on_beat = shown.on_progress if on_progress is None else _both(shown.on_progress,
                                                                      on_progress)
        close = shown.close

    def stage(text: str) -> None:
        progress(f"  {text} …")
        if on_stage is not None:
            on_stage(text)

    def on_tile(done: int, total: int, outcome) -> None:
        progress(f"  tile {done}/{total} {outcome.tile.index}: {outcome.psnr_db:.2f} dB in "
                 f"{outcome.seconds:.2f} s")

    try:
        metrics = run_optimize(lf, display, settings, out, scene=scene, input_desc=input_desc,
                               input_options=input_options, on_step=on_step,
                               on_stage=stage, cancel=cancel, on_progress=on_beat,
                               printer=printer, plan=plan, executor=executor, workers=workers,
                               on_tile=on_tile, print_model=print_model, job=job,
                               fixed=fixed, closed_loop=closed_loop)
    finally:
        close()
    say(f"done: {metrics['psnr_as_printed_db']:.2f} dB PSNR as printed (RMSE "
        f"{metrics['rmse_as_printed']:.4f}; {metrics['as_printed']['description']}; "
        f"{metrics['psnr_as_printed_srgb_db']:.2f} dB in sRGB); "
          f"solver model {metrics['psnr_model_db']:.2f} dB ({metrics['solver_model']}); "
          f"{metrics['iterations']} iterations in {metrics['seconds']:.2f} s "
          f"(total {metrics['total_seconds']:.2f} s)")
    loop = metrics.get("closed_loop", {})
    if "psnr_design_db" in loop:
        recovered = (f", {loop['recovery_pct']:.0f} % of the loss recovered"
                     if "recovery_pct" in loop else "")
        say(f"closed loop: {loop['psnr_design_db']:.2f} dB as designed, "
            f"{loop['psnr_assembled_db']:.2f} dB as assembled, {loop['psnr_resolved_db']:.2f} dB "
            f"re-solved{recovered} (as printed)")
    unreached = unreached_note(metrics, printer)
    if unreached is not None:
        say(f"note: {unreached}")
    if metrics["missed_rays"]:
        say(f"note: {metrics['missed_rays']} rays cross no layer; they show the bare backlight")
    say(f"wrote {shown_out or out}/layers.npz, layer PNGs, views/, history.csv, metrics.json, "
        "report.html")
    return metrics


def _nothing() -> None:
    """Close nothing (a tiled solve shows its tiles, no bar)."""


def _both(first: Callable[[E], object], second: Callable[[E], object]
          ) -> Callable[[E], bool]:
    """One callback calling ``first`` then ``second``; ``True`` from either stops."""
    def on_event(event: E) -> bool:
        a = first(event) is True
        b = second(event) is True
        return a or b

    return on_event


def run(args: argparse.Namespace) -> int:
    """Run ``optimize``."""
    run_job(JobSpec.from_namespace(args, "optimize"))
    return 0


def run_job(spec: JobSpec, *, observer: Callable[[Step], object] | None = None,
            cancel: Cancel | None = None, on_stage: Callable[[str], object] | None = None,
            on_plan: Callable[[object], object] | None = None,
            on_progress: Callable[[Progress], object] | None = None) -> dict:
    """Run the optimize job ``spec`` as ``layered3d optimize`` does (plan, progress and outcome
    printed; the result folder staged and swapped in whole); returns the metrics. A job file,
    a form or the command line build ``spec``.

    ``observer`` receives every solver step (``True`` stops the solve), ``on_progress`` the
    heartbeats within long iterations (:class:`~optimize.solvers.base.Progress`),
    ``on_stage`` each stage's text, ``on_plan`` the :class:`optimize.plan.Plan` before the
    solve; ``cancel`` (an event) stops the solve after the iteration in progress (``lsq``:
    within it) and keeps the layers reached: the workbench streams and cancels its jobs
    through them."""
    from layered3d.closedloop import assembled

    out_dir = spec.output.out
    if out_dir is None:
        raise UsageError("optimize needs --out DIR (the result folder)")
    inputs = [spec.input.source, spec.display.stack.file, spec.assembly.poses,
              spec.assembly.from_result]
    check_output(out_dir, inputs)
    settings = spec.solve.settings()
    printer = load_printer(spec.printer)
    tiling = spec.solve.tiling
    loaded = open_input(spec.input, spec.display, printer, stream_over=stream_threshold(tiling))
    built = assembled(spec.assembly, loaded.display)
    plan, lf, _depth, _suggestion = build_plan(
        loaded.light_field, built.display, settings, tiling, printer,
        baseline_auto=spec.input.geometry.baseline_auto, view_samples=spec.printer.view_samples)
    if on_plan is not None:
        on_plan(plan)
    job = spec.output.job
    with tile_executor(tiling.workers, tiling.scheduler) as (executor, in_flight), \
            output_folder(out_dir, inputs) as out:
        return solve_and_report(lf, built.display, settings, out, loaded.scene,
                                spec.input.source, printer, plan=plan,
                                executor=executor if plan.grid is not None else None,
                                workers=in_flight, input_options=loaded.options,
                                geometry_source=loaded.geometry_source,
                                notes=(*loaded.notes, *built.notes), fixed=built.fixed,
                                closed_loop=built.record or None,
                                view_samples=spec.printer.view_samples,
                                job=job.to_dict() if job is not None else None,
                                shown_out=out_dir, observer=observer, cancel=cancel,
                                on_stage=on_stage, on_progress=on_progress)
