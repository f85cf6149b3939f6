"""``layered3d demo --out DIR``: the whole pipeline on a built-in sample scene: plan, solve,
simulated views and report, and the masks as a printer-ready PDF with fiducials."""

from __future__ import annotations

import argparse
from pathlib import Path

from fab.profile import DEFAULT_PRINTER
from layered3d.commands import command_help
from layered3d.commands.optimize_cmd import solve_and_report
from layered3d.console import say
from layered3d.outputs import output_folder
from layered3d.report import link_pdf
from layered3d.spec import OutputSpec
from optimize.scenes import SCENE_NAMES, sample_scene


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` subcommand."""
    p = sub.add_parser("demo", help=command_help("demo"),
                       description=__doc__)
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--scene", default="perspective-rgb", choices=SCENE_NAMES,
                   help="built-in scene (default perspective-rgb)")
    p.add_argument("--iterations", type=int, default=50, metavar="N", help="SART iterations (default 50)")
    p.add_argument("--printer", default=DEFAULT_PRINTER, metavar="PROFILE",
                   help="printer profile of the PDF (TOML file or built-in name; default "
                        f"{DEFAULT_PRINTER}, uncalibrated)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``demo``."""
    # the solve and the PDF writer load numba, OpenCV and reportlab: not for `demo --help`
    from layered3d.commands.pdf import write_and_describe
    from layered3d.pipeline import SolveSettings

    settings = SolveSettings(iterations=args.iterations)
    scene = sample_scene(args.scene, (7, 7), (128, 128))
    say(f"demo scene: {scene.description}")
    recorded = OutputSpec.from_namespace(args).job
    job = recorded.to_dict() if recorded is not None else None
    with output_folder(args.out) as out:
        solve_and_report(scene.light_field, scene.display, settings, out,
                         f"sample:{args.scene}", f"sample:{args.scene}", job=job,
                         shown_out=args.out)
        meta = write_and_describe(out, args.printer, out / "masks.pdf",
                                  shown=Path(args.out) / "masks.pdf")
        link_pdf(out, "masks.pdf", f"the masks for printing on {len(meta['sheets'])} "
                 f"sheet(s), {meta['pages']} page(s) of {meta['sheet_name']}, profile "
                 f"{meta['profile']['name']}{'' if meta['profile']['calibrated'] else ' (uncalibrated)'}"
                 "; print at 100 % (no scaling); the fiducial layout is in masks.fiducials.json")
    say(f"open {Path(args.out) / 'report.html'}; print {Path(args.out) / 'masks.pdf'}")
    return 0
