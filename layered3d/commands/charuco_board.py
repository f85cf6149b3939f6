"""``layered3d charuco-board --out board.pdf``: a ChArUco board to calibrate the camera."""

from __future__ import annotations

import argparse

from layered3d.commands import command_help
from layered3d.console import say


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``charuco-board`` subcommand."""
    p = subparsers.add_parser(
        "charuco-board",
        help=command_help("charuco-board"),
        description="Write a ChArUco board PDF at its exact size and the board description "
        "(OUT with .json) that `layered3d camera-calibrate --board` reads.")
    p.add_argument("--out", required=True, metavar="PDF", help="PDF to write")
    p.add_argument("--squares", type=int, nargs=2, default=(9, 6), metavar=("X", "Y"),
                   help="squares across and down (default 9 6)")
    p.add_argument("--square-mm", type=float, default=25.0, help="square side (default 25)")
    p.add_argument("--marker-mm", type=float, default=18.0, help="marker side (default 18)")
    p.add_argument("--sheet", default="A4", help="A4, Letter, ... or WIDTHxHEIGHT in mm")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``layered3d charuco-board``."""
    # here, not at import: the board loads OpenCV and the PDF writer; --help needs neither
    from calibration.charuco import BoardSpec, write_board_pdf

    spec = BoardSpec(args.squares[0], args.squares[1], args.square_mm, args.marker_mm)
    jp = write_board_pdf(spec, args.out, sheet=args.sheet)
    say(f"wrote {args.out} ({spec.size_mm[0]:g} x {spec.size_mm[1]:g} mm) and {jp}")
    say("print at 100 %, check a square with calipers (edit square_mm/marker_mm in the "
          "JSON if it differs), mount it flat, photograph it 10-20 times from varied angles")
    return 0
