"""``layered3d target --printer P --out target.pdf``: the printer calibration target."""

from __future__ import annotations

import argparse

from layered3d.commands import command_help
from layered3d.console import say


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``target`` subcommand."""
    p = subparsers.add_parser(
        "target",
        help=command_help("target"),
        description="Write a calibration target at the profile's dpi: a step wedge per "
        "channel (gray, red, green, blue; >= 21 steps from no ink to full ink), knife edges "
        "and dots to measure ink spread, 100 mm rulers and pitch gratings to check scaling, "
        "and ArUco markers to register a photo. A JSON sidecar lists every patch.",
    )
    p.add_argument("--printer", required=True, metavar="P",
                   help="printer profile: a TOML file or a built-in name (generic-inkjet)")
    p.add_argument("--out", required=True, metavar="PDF", help="PDF to write")
    p.add_argument("--sheet", default="A4", help="A4, Letter, ... or WIDTHxHEIGHT in mm")
    p.add_argument("--steps", type=int, default=21, help="steps per wedge (>= 21)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``layered3d target``."""
    from fab.profile import load_profile  # here: --help needs no PDF or OpenCV (issue 17)
    from fab.target import target_sidecar_path, write_target

    profile = load_profile(args.printer)
    meta = write_target(profile, args.out, sheet=args.sheet, steps=args.steps)
    say(f"wrote {args.out}: {len(meta['patches'])} patches at {profile.dpi:g} dpi; "
          f"patch list {target_sidecar_path(args.out)}")
    say("print it at 100 % with the settings you will print masks with, measure each "
          "patch's transmittance and write channel,value,transmittance rows to a CSV for "
          "`layered3d printer-profile fit`")
    return 0
