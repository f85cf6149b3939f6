"""Command-line entry point: ``layered3d SUBCOMMAND ...``.

Each subcommand lives in its own module under :mod:`layered3d.commands` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a callable taking the
parsed ``argparse.Namespace`` and returning an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from layered3d.errors import REPORTED_ERRORS

#: Subcommand modules, in the order ``layered3d --help`` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "layered3d.commands.demo",
    "layered3d.commands.info",
    "layered3d.commands.convert",
    "layered3d.commands.optimize_cmd",
    "layered3d.commands.compare_solvers",
    "layered3d.commands.plan_cmd",
    "layered3d.commands.refocus_cmd",
    "layered3d.commands.simulate_cmd",
    "layered3d.commands.pdf",
    "layered3d.commands.target",
    "layered3d.commands.printer_profile",
    "layered3d.commands.backlight",
    "layered3d.commands.charuco_board",
    "layered3d.commands.camera_calibrate",
    "layered3d.commands.check_alignment",
    "layered3d.commands.printer_calibrate",
)


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="layered3d",
        description="Layered 3D light field displays: masks, printing, alignment, backlight.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except REPORTED_ERRORS as exc:
        if os.environ.get("LAYERED3D_DEBUG"):
            raise
        print(f"layered3d {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"layered3d {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
