"""``layered3d pdf RESULT_DIR [--printer P] --out masks.pdf``: masks as a printer-ready PDF."""

from __future__ import annotations

import argparse
import os

import numpy as np

from fab.keepout import DEFAULT_VIEW_ANGLE_DEG
from fab.profile import DEFAULT_PRINTER, load_profile
from layered3d.commands import command_help
from layered3d.console import say, warn


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``pdf`` subcommand."""
    p = subparsers.add_parser(
        "pdf",
        help=command_help("pdf"),
        description="Write every mask of RESULT_DIR at its exact physical size, tone-mapped "
        "through the printer profile, losslessly at the printer's pixels (a coarser mask "
        "upsampled without interpolation: each layer pixel a square of printer pixels), with "
        "corner crosses, per-layer ArUco "
        "fiducials, layer number, orientation mark, 50 mm scale bar and caption. A JSON "
        "sidecar (OUT without .pdf + .fiducials.json) describes the fiducials in mm.",
    )
    p.add_argument("result_dir", metavar="RESULT_DIR", help="optimizer result folder")
    p.add_argument("--printer", default=DEFAULT_PRINTER, metavar="P",
                   help="printer profile: a TOML file or a built-in name (default "
                        f"{DEFAULT_PRINTER}, uncalibrated: a note says so)")
    p.add_argument("--out", required=True, metavar="PDF", help="PDF to write")
    p.add_argument("--sheet", default="A4", help="A4, Letter, A3, ... or WIDTHxHEIGHT in mm")
    p.add_argument("--one-per-page", action="store_true",
                   help="one mask per page instead of packing several per sheet")
    p.add_argument("--marker-mm", type=float, default=8.0, help="fiducial marker side (mm)")
    p.add_argument("--margin-mm", type=float, default=10.0, help="unprintable page margin")
    p.add_argument("--view-angle-deg", type=float, default=DEFAULT_VIEW_ANGLE_DEG,
                   metavar="DEG",
                   help="steepest line of sight (degrees from the normal) for which labels, "
                   "crosses and scale bar stay clear of every other layer's markers, with the "
                   f"parallax of the result's stack (default {DEFAULT_VIEW_ANGLE_DEG:g})")
    p.add_argument("--sidecar", metavar="JSON", help="fiducial sidecar path")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``layered3d pdf``."""
    write_and_describe(args.result_dir, args.printer, args.out, sheet=args.sheet,
                       per_page=1 if args.one_per_page else None, marker_mm=args.marker_mm,
                       margin_mm=args.margin_mm, sidecar=args.sidecar,
                       view_angle_deg=args.view_angle_deg)
    return 0


def write_and_describe(result_dir, printer: str, out, *, sheet: str = "A4", per_page: int | None = None,
                       marker_mm: float = 8.0, margin_mm: float = 10.0, sidecar=None,
                       view_angle_deg: float = DEFAULT_VIEW_ANGLE_DEG,
                       shown: str | os.PathLike | None = None) -> dict:
    """Write the masks of ``result_dir`` as a PDF for ``printer`` and print what was written
    and what to watch for (uncalibrated profile, clipped tones, resampling, mirroring); returns
    the PDF's metadata (:func:`fab.mask_pdf.write_mask_pdf`). ``shown``: the PDF's path named
    in the messages (default ``out``; the demo writes into a staging folder)."""
    # here, not at import: the PDF writer loads the as-printed model (numba); --help needs
    # none of it (issue 17)
    from fab.mask_pdf import sidecar_path_for, write_mask_pdf
    from fab.result_dir import load_result

    profile = load_profile(printer)
    layers = load_result(result_dir)
    meta = write_mask_pdf(layers, profile, out, sheet=sheet, per_page=per_page,
                          marker_mm=marker_mm, margin_mm=margin_mm, sidecar_path=sidecar,
                          view_angle_deg=view_angle_deg)
    n_sheets = len(meta["sheets"])
    shown = shown or out
    say(f"wrote {shown}: {layers.n_layers} layers, {n_sheets} printed sheets on "
          f"{meta['pages']} page(s) of {meta['sheet_name']}")
    keep = meta["keep_out"]
    parallax = max(max(row) for row in keep["parallax_mm"])
    say(f"labels, crosses and scale bar clear of every other layer's markers for views up "
          f"to {keep['view_angle_deg']:g}° ({parallax:.1f} mm of parallax across the stack, "
          f"{keep['detection_margin_mm']:.1f} mm margin)")
    say(f"fiducial layout: {sidecar or sidecar_path_for(shown)}")
    if not profile.calibrated:
        say(f"note: profile {profile.name!r} is UNCALIBRATED; print `layered3d target`, "
              "measure it and run `layered3d printer-profile fit` for faithful tones")
    floor = profile.layer_min_transmission
    dark = float(np.mean(layers.transmittance < floor - 1e-6))
    if dark > 0:
        warn(f"{dark:.1%} of mask pixels are darker than this printer prints "
              f"({floor:g}); they are printed at {floor:g}. Optimise with "
              f"min_transmission >= {floor:g}.")
    h_mm, w_mm = layers.layer_size_mm
    _, h, w, _ = layers.transmittance.shape
    ph, pw = meta["printed_px"]
    layer_dpi = (h / h_mm * 25.4, w / w_mm * 25.4)
    if (ph, pw) != (h, w):
        squares = (f"each layer pixel {ph // h}×{pw // w} printer pixels"
                   if ph % h == 0 and pw % w == 0 else
                   f"each layer pixel the printer pixels whose centres it holds (about "
                   f"{ph / h:.1f}×{pw / w:.1f})")
        say(f"masks of {h}×{w} px ({layer_dpi[0]:.1f} x {layer_dpi[1]:.1f} dpi, rows x "
            f"columns) written at the printer's {ph}×{pw} px ({profile.dpi:g} dpi), {squares}, "
            "without interpolation")
    elif any(abs(d - profile.dpi) > 0.01 * profile.dpi for d in layer_dpi):
        say(f"note: masks are {layer_dpi[0]:.1f} x {layer_dpi[1]:.1f} dpi (rows x columns), "
              f"finer than the printer's {profile.dpi:g} dpi: the printer driver resamples them")
    if profile.mirror:
        say("mirrored: place each sheet with its ink side toward the backlight")
    return meta
