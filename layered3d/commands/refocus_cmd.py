"""``layered3d refocus INPUT [geometry] --out DIR``: the light field back-projected on every layer.

Each layer shows the mean of the rays through its pixels (``Pᵀ L`` normalised by the column
sums, thesis 5.5): what lies at that layer's depth is sharp. Compare the front and back
layers to see whether the scene's depth range fits the display (``--baseline auto`` applies
the suggested baseline first). Writes ``refocus_NN.png`` per layer, ``contact.png`` with all
layers side by side, and ``refocus.npz`` (key ``images``, linear, ``(N, H, W, C)``).
"""

from __future__ import annotations

import argparse

import numpy as np

from layered3d import images
from layered3d.commands import command_help
from layered3d.console import say
from layered3d.options import add_display_options, add_input_options, load_input
from layered3d.outputs import output_folder
from layered3d.spec import DisplaySpec, InputSpec
from optimize.atomic import atomic_path


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``refocus`` subcommand."""
    p = sub.add_parser("refocus", help=command_help("refocus"),
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_input_options(p)
    add_display_options(p)
    p.add_argument("--interp", choices=("nearest", "bilinear"), default="bilinear",
                   help="ray–layer interpolation (default bilinear)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``refocus``."""
    # the projectors, the depth estimate and the plots load numba: not for `refocus --help`
    from layered3d.plots import contact_sheet
    from optimize.depth import estimate_depth_range, scale_baseline, suggest_baseline
    from optimize.projectors import make_projector
    from optimize.refocus import back_project

    spec = InputSpec.from_namespace(args)
    lf, display, _scene = load_input(spec, DisplaySpec.from_namespace(args))
    geometry = lf.geometry
    if spec.geometry.baseline_auto:
        depth = estimate_depth_range(lf.data, geometry, display)
        sugg = suggest_baseline(depth, geometry, display, lf.resolution)
        geometry = scale_baseline(geometry, sugg.scale, lf.views)
        say(f"baseline ×{sugg.scale:.3g}: {sugg.reason}")
    proj = make_projector(geometry, display, lf.views, lf.resolution, args.interp or "bilinear",
                          refraction="exact" if display.refracting else None)
    refocused, unreached = back_project(proj, lf.data)
    if display.refracting:  # physical depth, and where the glass makes the layer appear
        labels = [f"layer {n} (z = {z:+.1f} mm, appears at {za:+.1f})" for n, (z, za) in
                  enumerate(zip(display.resolved_depths_mm, display.optical_layer_z))]
    else:
        labels = [f"layer {n} (z = {z:+.1f} mm)" for n, z in enumerate(display.resolved_depths_mm)]
    with output_folder(args.out, [spec.source]) as out:
        jobs = [(images.write_srgb_png, out / f"refocus_{n:02d}.png", refocused[n])
                for n in range(display.layers)]
        images.write_many(jobs)
        contact_sheet(out / "contact.png", refocused, labels)
        with atomic_path(out / "refocus.npz") as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, images=refocused)
    say(f"wrote {display.layers} refocused layers, contact.png and refocus.npz to {args.out}"
          + (f" ({unreached} layer pixels no ray reaches are black)" if unreached else ""))
    return 0
