"""``layered3d printer-profile fit|show``: build and inspect printer profiles."""

from __future__ import annotations

import argparse

from layered3d.commands import command_help
from layered3d.console import say
from layered3d.errors import UsageError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``printer-profile`` subcommand with ``fit`` and ``show``."""
    p = subparsers.add_parser("printer-profile", help=command_help("printer-profile"))
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    f = sub.add_parser(
        "fit",
        help="fit tone curves from measured step-wedge transmittances (isotonic regression)",
        description="Read CSV rows channel,value,transmittance (value: the printed value of "
        "the patch, 1 = no ink, 0 = full ink; channel: gray, red, green, blue), fit a "
        "monotone tone curve per channel, and write a calibrated profile. Other settings "
        "come from --base or the options below.",
    )
    f.add_argument("measurements", metavar="CSV", help="measurements file")
    f.add_argument("--out", required=True, metavar="TOML", help="profile to write")
    f.add_argument("--base", default="generic-inkjet", metavar="P",
                   help="profile the other settings come from (default: generic-inkjet)")
    f.add_argument("--name", help="profile name")
    f.add_argument("--printer-model", help="printer make and model")
    f.add_argument("--media", help="film or paper")
    f.add_argument("--dpi", type=float, help="printer resolution")
    f.add_argument("--psf-sigma-px", type=float,
                   help="Gaussian ink spread in printer pixels (from the knife-edge pattern)")
    f.add_argument("--mirror", action=argparse.BooleanOptionalAction, default=None,
                   help="print mirrored (ink side toward the backlight)")
    f.add_argument("--double-print", action=argparse.BooleanOptionalAction, default=None,
                   help="print every layer on two sheets of sqrt(t)")
    f.set_defaults(func=run_fit)
    s = sub.add_parser("show", help="validate a profile and print its summary")
    s.add_argument("profile", metavar="P", help="a TOML file or a built-in name")
    s.set_defaults(func=run_show)


def run_fit(args: argparse.Namespace) -> int:
    """Run ``layered3d printer-profile fit``."""
    from fab.profile import PSFSpec, load_profile  # here: the fit loads scipy (issue 17)
    from fab.profile_fit import fit_profile, read_measurements

    if args.psf_sigma_px is not None and not args.psf_sigma_px >= 0:
        raise UsageError(f"--psf-sigma-px must be >= 0, got {args.psf_sigma_px}")
    if args.dpi is not None and not args.dpi > 0:
        raise UsageError(f"--dpi must be > 0, got {args.dpi}")
    base = load_profile(args.base)
    if args.psf_sigma_px is not None:
        base = base.with_changes(psf=PSFSpec("gaussian", args.psf_sigma_px))
    if args.mirror is not None:
        base = base.with_changes(mirror=args.mirror)
    if args.double_print is not None:
        base = base.with_changes(double_print=args.double_print)
    result = fit_profile(
        read_measurements(args.measurements), base, name=args.name,
        printer=args.printer_model, media=args.media, dpi=args.dpi, source=args.measurements,
    )
    result.profile.save(args.out)
    say(f"wrote {args.out}: profile {result.profile.name!r}, min transmission "
          f"{result.profile.min_transmission:.4f}")
    for d in result.channels:
        say(f"  {d.channel:5s}: {d.readings} readings -> {d.points} curve points, darkest "
              f"{d.darkest:.4f}, rms residual {d.rms_residual:.4f} (of white)")
    return 0


def run_show(args: argparse.Namespace) -> int:
    """Run ``layered3d printer-profile show``."""
    from fab.profile import load_profile

    p = load_profile(args.profile)
    print(f"{p.name}: {p.printer} on {p.media}, {p.dpi:g} dpi"
          + ("" if p.calibrated else "  [UNCALIBRATED]"))
    print(f"  min transmission {p.min_transmission:g} per sheet, {p.layer_min_transmission:g} "
          f"per layer{' (double printing)' if p.double_print else ''}")
    print(f"  tone curves: {', '.join(p.tone_curves)}; psf {p.psf.model}"
          + (f" sigma {p.psf.sigma_px:g} px" if p.psf.model == "gaussian" else ""))
    print(f"  mirror: {'yes, ink side toward the backlight' if p.mirror else 'no'}")
    return 0
