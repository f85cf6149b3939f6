"""``layered3d convert INPUT --out FILE``: write a loaded light field (with any selection) as

* ``FILE.npz`` + ``FILE.json``: float32 linear values, bit-exact, and the geometry, so it
  loads again with no geometry option;
* ``FILE_qs{cols}x{rows}a{aspect}.png`` (or any ``FILE.png``, which gets that suffix): a
  Looking Glass quilt, 8-bit sRGB, view 0 bottom left. A quilt shows horizontal parallax only:
  a light field with several view rows exports its middle row (or ``--quilt-row``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from layered3d import images
from layered3d.commands import command_help
from layered3d.console import say
from layered3d.errors import UsageError, UserError
from layered3d.options import add_input_options, open_input_lazy, resolve_geometry
from layered3d.spec import InputSpec
from optimize.formats.arrays import write_npz
from optimize.formats.quilt import assemble_quilt, parse_name, quilt_layout, quilt_name
from optimize.lightfield import LightField


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``convert`` subcommand."""
    p = sub.add_parser("convert", help=command_help("convert"),
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_input_options(p)
    p.add_argument("--out", required=True, metavar="FILE", help="FILE.npz or FILE[_qsCxRaA].png")
    p.add_argument("--quilt-row", type=int, metavar="I",
                   help="view row exported to a quilt (default: the middle one)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``convert``."""
    out = Path(args.out)
    spec = InputSpec.from_namespace(args)
    suffix = out.suffix.lower()
    if suffix not in (".npz", ".png"):
        raise UsageError(f"{out}: unknown output type (use .npz or a .png quilt)")
    lazy, _options, _scene = open_input_lazy(spec)
    if suffix == ".npz":
        geometry, source, missing = resolve_geometry(spec.geometry, lazy)
        if geometry is None:
            raise UsageError(f"{lazy.name}: an .npz export stores the geometry: {missing}")
        lf = LightField(lazy.read_window(), geometry, name=lazy.name)
        side = write_npz(out, lf, source=lazy.name, geometry_source=source)
        u, v = lf.views
        s, t = lf.resolution
        say(f"wrote {out} ({u}×{v} views × {s}×{t} px × {lf.channels}, float32) and {side} "
              f"({lf.geometry.kind} geometry from {source})")
        return 0
    u, v = lazy.views
    row = u // 2 if args.quilt_row is None else args.quilt_row
    if not 0 <= row < u:
        raise UserError(f"--quilt-row {row} is outside the {u} view rows")
    views = lazy.read_window(views=(range(row, row + 1), range(v)))[0]
    s, t = lazy.resolution
    parsed = parse_name(out)
    if parsed is None:
        cols, rows = quilt_layout(v)
        out = out.with_name(quilt_name(out.stem, cols, rows, t / s))
    else:
        cols, rows, _aspect = parsed
    try:
        quilt = assemble_quilt(views, cols, rows)
    except ValueError as exc:
        raise UserError(f"{out}: {exc}") from None
    images.write_srgb_png(out, quilt)
    note = f" (view row {row} of {u})" if u > 1 else ""
    say(f"wrote {out}: {v} views{note} as a {cols}×{rows} quilt of {t}×{s} px tiles, 8-bit sRGB")
    return 0
