"""``layered3d optimize INPUT --out DIR``: light field in, attenuation layers out."""

from __future__ import annotations

import argparse
import sys

from layered3d.errors import UserError
from layered3d.options import (
    add_display_options,
    add_input_options,
    add_solver_options,
    load_printer,
    open_input,
    solver_options_from_args,
)
from layered3d.pipeline import SolveSettings, plan_summary, run_optimize
from layered3d.progress import solver_progress


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``optimize`` subcommand."""
    p = sub.add_parser("optimize", help="optimise attenuation layers for a light field",
                       description=__doc__ + "\n\n" + (
                           "Two-value options are vertical first (rows, height); one value means both."),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_input_options(p)
    add_display_options(p)
    add_solver_options(p)
    p.add_argument("--out", required=True, metavar="DIR", help="result directory")
    p.set_defaults(func=run)


def settings_from_args(args: argparse.Namespace) -> SolveSettings:
    """Build and validate the solve settings."""
    try:
        options = solver_options_from_args(args, [args.solver])[args.solver]
        return SolveSettings(solver=args.solver, iterations=args.iterations,
                             relaxation=args.relaxation, interpolation=args.interp,
                             projector=args.projector, time_budget=args.time_budget,
                             target_psnr=args.target_psnr, tolerance=args.tolerance,
                             options=options)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def solve_and_report(lf, display, settings: SolveSettings, out: str, scene: str, input_desc: str,
                     input_options: dict | None = None, geometry_source: str | None = None,
                     notes: tuple[str, ...] = (), printer=None) -> dict:
    """Print the plan, run the pipeline with progress, print the outcome; returns metrics."""
    plan = plan_summary(lf, display, settings)
    u, v = lf.views
    s, t = lf.resolution
    if geometry_source:
        print(f"input: {u}×{v} views × {s}×{t} px × {lf.channels} channel(s); "
              f"{lf.geometry.kind} geometry from {geometry_source}")
    for note in notes:
        print(f"note: {note}")
    print(f"plan: {plan['rays']:,} rays × {plan['channels']} channel(s), {plan['unknowns']:,} unknowns; "
          f"light field {plan['light_field_mb']:.0f} MB, estimated peak {plan['estimated_peak_mb']:.0f} MB; "
          f"{settings.solver}, {settings.iterations} iterations, {settings.interpolation}, "
          f"{settings.projector} projector")
    if printer is not None:
        print(f"printer: {printer.name} ({printer.dpi:g} dpi, ink spread {printer.psf.model}"
              f"{'' if printer.calibrated else ', UNCALIBRATED'}): layers {display.rows}×{display.cols}, "
              f"minimum transmission {display.min_transmission:g}")
    on_step, close = solver_progress(settings.iterations, settings.solver.upper())
    try:
        metrics = run_optimize(lf, display, settings, out, scene=scene, input_desc=input_desc,
                               input_options=input_options,
                               on_step=on_step,
                               on_stage=lambda text: print(f"  {text} …", file=sys.stderr, flush=True),
                               printer=printer)
    finally:
        close()
    print(f"done: {metrics['psnr_db']:.2f} dB PSNR (RMSE {metrics['rmse']:.4f}) after "
          f"{metrics['iterations']} iterations in {metrics['seconds']:.2f} s "
          f"(total {metrics['total_seconds']:.2f} s)")
    if metrics["unreached_pixels"]:
        print(f"note: {metrics['unreached_pixels']} layer pixels are reached by no ray; left clear")
    if metrics["missed_rays"]:
        print(f"note: {metrics['missed_rays']} rays cross no layer; they show the bare backlight")
    print(f"wrote {out}/layers.npz, layer PNGs, views/, history.csv, metrics.json, report.html")
    return metrics


def run(args: argparse.Namespace) -> int:
    """Run ``optimize``."""
    settings = settings_from_args(args)
    printer = load_printer(args)
    loaded = open_input(args, printer)
    solve_and_report(loaded.light_field, loaded.display, settings, args.out, loaded.scene,
                     args.input, loaded.options, loaded.geometry_source, loaded.notes, printer)
    return 0
