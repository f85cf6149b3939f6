"""The subcommands of ``layered3d``: one module each, listed in :data:`COMMANDS`.

The table names each command's module and its one-line help, so that ``layered3d --help``
lists every command and ``layered3d COMMAND`` builds the parser of that command alone,
importing no other command's module (and none of the libraries only they use): start-up
stays that of the command run (:func:`layered3d.cli.build_parser`).
"""

from __future__ import annotations

from typing import NamedTuple


class Command(NamedTuple):
    """A subcommand: the module that registers it and its help in ``layered3d --help``."""

    module: str
    help: str


#: Subcommands in the order ``layered3d --help`` lists them.
COMMANDS: dict[str, Command] = {
    "demo": Command("layered3d.commands.demo",
                    "optimise, simulate and report on a built-in sample scene"),
    "example": Command("layered3d.commands.example",
                       "write a small example dataset in one input layout"),
    "info": Command("layered3d.commands.info",
                    "describe a light field: format, size, colour, geometry"),
    "convert": Command("layered3d.commands.convert",
                       "write a light field as .npz (+ JSON geometry) or a quilt"),
    "optimize": Command("layered3d.commands.optimize_cmd",
                        "optimise attenuation layers for a light field"),
    "rerun": Command("layered3d.commands.rerun",
                     "run the job a result recorded again (same layers)"),
    "compare-solvers": Command("layered3d.commands.compare_solvers",
                               "run several solvers on one problem; PSNR against run time"),
    "plan": Command("layered3d.commands.plan_cmd",
                    "show what a solve would do and why (plan.json), without solving"),
    "refocus": Command("layered3d.commands.refocus_cmd",
                       "back-project the light field onto every layer (refocus)"),
    "simulate": Command("layered3d.commands.simulate_cmd",
                        "render views of optimised layers (also new viewpoints)"),
    "pdf": Command("layered3d.commands.pdf",
                   "write the optimised masks as a printer-calibrated PDF with fiducials"),
    "target": Command("layered3d.commands.target",
                      "write a printer calibration target (step wedges, ink spread, rulers, "
                      "fiducials)"),
    "printer-profile": Command("layered3d.commands.printer_profile",
                               "fit or show a printer profile"),
    "backlight": Command("layered3d.commands.backlight",
                         "switch and dim the LED backlight over serial"),
    "charuco-board": Command("layered3d.commands.charuco_board",
                             "write a printable ChArUco board (OUT.pdf) and its description "
                             "(OUT.json)"),
    "camera-calibrate": Command("layered3d.commands.camera_calibrate",
                                "camera intrinsics from photos of a ChArUco board"),
    "check-alignment": Command("layered3d.commands.check_alignment",
                               "measure each layer's misalignment from photos of the lit stack"),
    "printer-calibrate": Command("layered3d.commands.printer_calibrate",
                                 "fit a printer profile from a photo of the printed target over "
                                 "the backlight"),
    "workbench": Command("layered3d.commands.workbench",
                         "the whole workflow in a local web app (browser)"),
}


def command_help(name: str) -> str:
    """The one-line help of command ``name`` (:data:`COMMANDS`), for its ``add_parser``."""
    return COMMANDS[name].help
