"""``layered3d printer-calibrate TARGET_PHOTO --flat FLAT_PHOTO --target T.json --out P.toml``."""

from __future__ import annotations

import argparse
from pathlib import Path

from layered3d.commands import command_help
from layered3d.console import say
from layered3d.errors import UsageError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``printer-calibrate`` subcommand."""
    p = subparsers.add_parser(
        "printer-calibrate",
        help=command_help("printer-calibrate"),
        description="Divide the photo of the printed target (over the lit backlight) by a "
        "photo of the bare backlight taken with the same exposure, read every step-wedge "
        "patch (tone curves, darkest transmittance) and the knife edge (Gaussian ink spread), "
        "and write a calibrated printer profile.")
    p.add_argument("photo", metavar="TARGET_PHOTO", help="photo of the printed target")
    p.add_argument("--flat", required=True, metavar="FLAT_PHOTO",
                   help="photo of the bare lit backlight, same exposure and position")
    p.add_argument("--target", required=True, metavar="JSON",
                   help="the target's sidecar (target.target.json from `layered3d target`)")
    p.add_argument("--out", required=True, metavar="TOML", help="profile to write")
    p.add_argument("--base", default="generic-inkjet", metavar="P",
                   help="profile the unmeasured settings come from (default generic-inkjet)")
    p.add_argument("--name", help="profile name")
    p.add_argument("--encoding", default="srgb",
                   help="how the photos encode light: srgb (default), linear, gamma:G")
    p.add_argument("--camera-blur-px", type=float, default=0.0,
                   help="the camera's own blur sigma in photo pixels, removed from the knife "
                   "edge (default 0: shoot close enough that it is negligible)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``layered3d printer-calibrate``."""
    # here, not at import: OpenCV and scipy; --help needs neither (issue 17)
    from calibration.photo import read_photo
    from calibration.printer_calibration import calibrate_printer
    from fab.profile import load_profile

    if args.camera_blur_px < 0:
        raise UsageError(f"--camera-blur-px must be >= 0, got {args.camera_blur_px}")
    base = load_profile(args.base)
    result = calibrate_printer(read_photo(args.photo), read_photo(args.flat), Path(args.target),
                               base, encoding=args.encoding, camera_blur_px=args.camera_blur_px,
                               name=args.name, source=args.photo)
    result.profile.save(args.out)
    e = result.edge
    say(f"wrote {args.out}: profile {result.profile.name!r}, {result.profile.dpi:g} dpi, "
          f"min transmission {result.profile.min_transmission:.4f}, ink spread sigma "
          f"{e.sigma_px:.2f} printer px ({e.sigma_mm:.3f} mm)")
    for c in result.channels:
        say(f"  {c.channel:5s}: {c.readings} patches -> {c.points} curve points, darkest "
              f"{c.darkest:.4f}")
    for n in result.notes:
        say(f"note: {n}")
    return 0
