"""``layered3d compare-solvers INPUT --solvers a,b,c --time-budget S --out DIR``.

Runs every listed solver on the same problem (same projector, same targets, compiled code
warmed up first) and writes ``compare.csv`` (solver, iteration, seconds, psnr_model_db,
rmse_model: the solver model's error), ``compare.png`` (PSNR against seconds, all solvers on
one plot), ``time_to_target.csv``, ``compare.json`` and ``report.html``. The time-to-target
table uses the final PSNR of the first listed solver (the reference) and every ``--targets``
value, and gives every solver's final layers' PSNR as printed.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from layered3d.commands import command_help
from layered3d.compare_report import plot_comparison, table_csv, table_text, write_compare_report
from layered3d.console import say
from layered3d.errors import UsageError
from layered3d.options import (
    add_display_options,
    add_input_options,
    add_solver_options,
    finite_float,
    load_input,
    load_printer,
)
from layered3d.outputs import check_output, output_folder
from layered3d.progress import solver_progress
from layered3d.spec import JobSpec
from optimize.atomic import write_json, write_text
from optimize.choices import SOLVER_NAMES
from optimize.metrics import per_view_metrics, psnr, psnr_from_mse
from optimize.solvers.base import StopRules

#: Iteration cap when only a time budget is given.
UNLIMITED_ITERATIONS = 1_000_000


def _names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected a comma-separated list of solvers")
    bad = [n for n in names if n not in SOLVER_NAMES]
    if bad:
        raise argparse.ArgumentTypeError(
            f"unknown solver(s) {', '.join(bad)}; choose from {', '.join(SOLVER_NAMES)}")
    return names


def _targets(text: str) -> list[float]:
    return [finite_float(t) for t in text.split(",") if t.strip()]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``compare-solvers`` subcommand."""
    p = sub.add_parser("compare-solvers", help=command_help("compare-solvers"), description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_input_options(p)
    add_display_options(p)
    add_solver_options(p, choose_solver=False)
    p.set_defaults(iterations=None)
    p.add_argument("--solvers", type=_names, required=True, metavar="A,B,C",
                   help=f"solvers to compare, first = reference ({', '.join(SOLVER_NAMES)})")
    p.add_argument("--targets", type=_targets, default=[], metavar="DB,DB",
                   help="further PSNR targets of the time-to-target table")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=run)


def printed_psnrs(results: dict, lf, display, model) -> dict[str, tuple[float, float]]:
    """Per solver, the PSNR of its final layers as printed (:mod:`optimize.as_printed`), in
    linear light and in sRGB values (perceptual)."""
    from optimize.as_printed import simulate_as_printed

    out = {}
    for name, r in results.items():
        t = r.transmittance
        shown = simulate_as_printed(display, t, lf.geometry, lf.views, lf.resolution, model).data
        if shown.shape[4] != lf.channels:
            shown = np.repeat(shown, lf.channels, axis=4)
        srgb_rmse, _ = per_view_metrics(shown, lf.data, srgb=True)
        out[name] = (psnr(shown, lf.data), psnr_from_mse(float(np.mean(srgb_rmse ** 2))))
    return out


def run(args: argparse.Namespace) -> int:
    """Run ``compare-solvers``."""
    # the solvers, the pipeline and the print model load numba: not for `--help`
    from fab.print_model import print_model as printer_print_model
    from layered3d.pipeline import SolveSettings, plan_for, settled, setup_problem
    from optimize.solvers.compare import compare_solvers, comparison_csv, target_table

    spec = JobSpec.from_namespace(args, "compare-solvers")
    solve = spec.solve
    if solve.time_budget_s is None and solve.iterations is None:
        raise UsageError("give --time-budget S (and/or --iterations N) so every solver stops")
    names = args.solvers
    if len(set(names)) != len(names):
        raise UsageError(f"--solvers lists a solver twice: {','.join(names)}")
    iterations = solve.iterations if solve.iterations is not None else UNLIMITED_ITERATIONS
    try:
        rules = StopRules(iterations, solve.time_budget_s, solve.target_psnr_db, solve.tolerance)
        settings = SolveSettings(solver=names[0], iterations=iterations,
                                 interpolation=solve.interpolation or "bilinear",  # type: ignore[arg-type]
                                 projector=solve.projector, refraction=solve.refraction,
                                 ray_samples=solve.ray_samples or 1,
                                 print_model=solve.print_model_choice())
    except ValueError as exc:  # the options' values
        raise UsageError(str(exc)) from None
    options = solve.solver_options(names)
    printer = load_printer(spec.printer)
    lf, display, scene = load_input(spec.input, spec.display, printer)
    check_output(args.out, [spec.input.source])
    view_samples = spec.printer.view_samples
    t0 = time.perf_counter()
    plan = plan_for(lf, display, settings, printer=printer, view_samples=view_samples)
    for d in plan.decisions:
        if d.name in ("solver model", "refraction"):
            say(f"{d.name}: {d.choice} — {d.reason}")
    settings = settled(settings, plan)
    model = plan.refraction_model
    _proj, problem = setup_problem(lf, display, settings, printer)
    say(f"problem: {lf.views[0]}×{lf.views[1]} views × {lf.resolution[0]}×{lf.resolution[1]}"
          f" × {lf.channels} channel(s), {display.layers} layers {display.rows}×{display.cols}; "
          f"set up in {time.perf_counter() - t0:.2f} s; solvers: {', '.join(names)}")
    closers = []

    def callback_for(name: str):
        shown = solver_progress(solve.iterations, name.upper())
        closers.append(shown.close)
        return shown.on_step

    try:
        results = compare_solvers(problem, names, rules, relaxation=solve.relaxation,
                                  options=options, callback_for=callback_for)
    finally:
        for close in closers:
            close()
    reference = results[names[0]].final.psnr_db
    targets = [reference, *args.targets]
    rows = target_table(results, targets)
    pm = printer_print_model(printer, display, view_samples)
    printed = printed_psnrs(results, lf, display, pm)
    for row in rows:
        row["final_psnr_as_printed_db"], row["final_psnr_as_printed_srgb_db"] = \
            printed[row["solver"]]
    desc = {"input": spec.input.source, "scene": scene, "views": list(lf.views),
            "resolution": list(lf.resolution), "channels": lf.channels,
            "display": display.to_dict(), "interpolation": settings.interpolation,
            "ray_samples": settings.ray_samples, "solver_model": plan.solver_model,
            "projector": solve.projector, "ray_model": model or "air",
            "as_printed": pm.summary(display), "time_budget": solve.time_budget_s,
            "iterations": solve.iterations, "relaxation": solve.relaxation,
            "solvers": {n: r.solver for n, r in results.items()}}
    with output_folder(args.out, [spec.input.source]) as out:
        write_text(out / "compare.csv", comparison_csv(results))
        write_text(out / "time_to_target.csv", table_csv(rows, targets))
        write_json(out / "compare.json", {"problem": desc, "targets": targets, "table": rows})
        plot_comparison(out / "compare.png", results, targets)
        write_compare_report(out, problem_desc=desc, rows=rows, targets=targets)
    print(table_text(rows, targets))
    say(f"wrote {args.out}/compare.csv, compare.png, time_to_target.csv, compare.json, "
        "report.html")
    return 0
