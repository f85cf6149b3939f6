"""``layered3d plan INPUT [options]``: what a solve would do, and why, without solving.

Prints and writes ``plan.json`` (to ``--out``, default the current folder): rays, unknowns,
estimated peak memory and time, and every decision with its reason (views dropped, channels,
1-D or 2-D, unreached pixels, tiling, baseline). It also estimates the scene's depth range and
the display's depth of field, and says which baseline scale ``--baseline auto`` would apply.
"""

from __future__ import annotations

import argparse

import numpy as np

from layered3d.commands import command_help
from layered3d.console import say
from layered3d.images import write_png
from layered3d.options import (
    add_display_options,
    add_input_options,
    add_solver_options,
    load_printer,
    open_input,
)
from layered3d.planning import add_plan_options, build_plan, plan_text, stream_threshold, write_plan
from layered3d.spec import JobSpec


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``plan`` subcommand."""
    p = sub.add_parser("plan", help=command_help("plan"),
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_input_options(p)
    add_display_options(p)
    add_solver_options(p)
    add_plan_options(p)
    p.add_argument("--out", default=".", metavar="DIR", help="where to write plan.json (default .)")
    p.set_defaults(func=run)


def plan_outputs(spec: JobSpec, out: str | None = None) -> dict:
    """Plan the job ``spec`` without solving and write ``plan.json``, ``dof.png``,
    ``spectral_support.png`` (and ``trusted.png``) to ``out`` (default ``spec.output.out`` or
    the current folder). Returns ``{"plan": Plan, "text", "depth", "suggestion", "notes",
    "folder", "written"}``: what ``layered3d plan`` prints, and the workbench shows."""
    # the depth-of-field model and the plots load numba and matplotlib: not for `plan --help`
    from layered3d.plots import plot_dof, plot_spectral_support
    from optimize.dof import default_frequency, emitted_epi_spectrum

    settings = spec.solve.settings()
    printer = load_printer(spec.printer)
    loaded = open_input(spec.input, spec.display, printer,
                        stream_over=stream_threshold(spec.solve.tiling))
    lf, display = loaded.light_field, loaded.display
    plan, _lf, depth, suggestion = build_plan(
        lf, display, settings, spec.solve.tiling, printer,
        baseline_auto=spec.input.geometry.baseline_auto, analyse=True,
        view_samples=spec.printer.view_samples)
    extra = {}
    lines: list[str] = []
    notes: list[str] = list(loaded.notes)  # e.g. the layer resolution a printer solve takes
    if depth is not None and suggestion is not None:  # (estimated together)
        extra = {"depth": depth.to_dict(), "baseline_suggestion": suggestion}
        lines.append(
            f"scene depth: z in [{depth.z_min_mm:.1f}, {depth.z_max_mm:.1f}] mm, disparity "
            f"[{depth.disparity_px[0]:.2f}, {depth.disparity_px[1]:.2f}] px per view; "
            f"suggested baseline scale ×{suggestion['scale']:.3g}; depth measured on "
            f"{depth.trusted_fraction:.0%} of the pixels (trusted.png)")
        if depth.partial:
            notes.append(f"a partial depth estimate: {1 - depth.trusted_fraction:.0%} of the "
                         "pixels had too little texture to trust (smooth regions); the range "
                         "and the baseline suggestion rest on the rest")
    path = write_plan(out or spec.output.out or ".", plan, extra)
    written = ["dof.png", "spectral_support.png"]
    if depth is not None and depth.trusted_map is not None:
        # white: depth measured there; black: too little texture to trust
        write_png(path.parent / "trusted.png", depth.trusted_map.astype(np.uint8) * 255)
        written.append("trusted.png")
    freq = default_frequency(display, max(display.pixel_pitch_mm))
    scene = (depth.z_min_mm, depth.z_max_mm) if depth is not None else None
    scaled = tuple(suggestion["scaled_z_range_mm"]) if suggestion and suggestion["scale"] != 1 else None
    if display.layers >= 2:
        plot_dof(path.parent / "dof.png", display, frequency=freq, scene_range_mm=scene,
                 scaled_range_mm=scaled)
    else:
        written.remove("dof.png")
    plot_spectral_support(path.parent / "spectral_support.png",
                          {n: emitted_epi_spectrum(n, display.thickness_mm) for n in (2, 3, 5)})
    return {"plan": plan, "text": "\n".join([plan_text(plan), *lines]), "depth": extra.get("depth"),
            "suggestion": suggestion, "notes": notes, "folder": path.parent, "written": written,
            "display": display, "light_field": lf}


def run(args: argparse.Namespace) -> int:
    """Run ``plan``."""
    made = plan_outputs(JobSpec.from_namespace(args, "plan"))
    print(made["text"])
    for note in made["notes"]:
        say(f"note: {note}")
    say(f"wrote {made['folder'] / 'plan.json'}, {', '.join(made['written'])}")
    return 0
