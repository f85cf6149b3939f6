"""Command-line options shared by the commands that solve or simulate, and their validation.

Two-value options are always *vertical first*, like the array axes: ``--grid U V`` (view
rows, view columns), ``--resolution ROWS COLS``, ``--image-size HEIGHT WIDTH``,
``--baseline VERTICAL HORIZONTAL``, ``--fov VERTICAL HORIZONTAL``. One value means both.
"""

from __future__ import annotations

import argparse
import math

from fab.profile import PrinterProfile, load_profile
from layered3d.errors import UserError
from optimize.display import Display
from optimize.io import load_light_field
from optimize.lightfield import Geometry, LightField, ObliqueGeometry, PerspectiveGeometry
from optimize.scenes import SCENE_NAMES, SampleScene, sample_scene

SAMPLE_PREFIX = "sample:"


def _pair(name: str, values: list[float] | None) -> tuple[float, float] | None:
    if values is None:
        return None
    if len(values) not in (1, 2):
        raise UserError(f"{name} takes one or two values, got {len(values)}")
    return (values[0], values[-1])


def positive_int(text: str) -> int:
    """argparse type: an integer ≥ 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def finite_float(text: str) -> float:
    """argparse type: a finite float."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def baseline_value(text: str) -> float | str:
    """argparse type: a finite float or the word ``auto``."""
    return "auto" if text == "auto" else finite_float(text)


def _split_baseline(args: argparse.Namespace) -> None:
    """Move ``auto`` out of ``--baseline`` into ``args.baseline_auto``."""
    values = getattr(args, "baseline", None) or []
    args.baseline_auto = "auto" in values
    numbers = [v for v in values if v != "auto"]
    args.baseline = numbers or None


def add_input_options(p: argparse.ArgumentParser) -> None:
    """Light field input and geometry options."""
    p.add_argument("input", metavar="INPUT",
                   help=f"image folder (views sorted by name, row-major), .npy/.npz array, or "
                        f"{SAMPLE_PREFIX}NAME for a built-in scene ({', '.join(SCENE_NAMES)})")
    g = p.add_argument_group("light field geometry")
    g.add_argument("--projection", choices=("perspective", "oblique"),
                   help="perspective (camera grid) or oblique (parallel views); required for files")
    g.add_argument("--grid", nargs=2, type=positive_int, metavar=("U", "V"),
                   help="views per column and per row of the grid (folders; sample scenes)")
    g.add_argument("--baseline", nargs="+", type=baseline_value, metavar="MM|auto",
                   help="camera grid extent, vertical [horizontal] (perspective); 'auto' (alone "
                        "or after the values) scales the baseline (or the oblique field of view) "
                        "so the scene's estimated depth fits the display's depth of field")
    g.add_argument("--camera-distance", type=finite_float, metavar="MM",
                   help="camera plane to image plane distance (perspective)")
    g.add_argument("--image-size", nargs="+", type=finite_float, metavar="MM",
                   help="image plane size, height [width]; default: the layer size")
    g.add_argument("--fov", nargs="+", type=finite_float, metavar="DEG",
                   help="field of view from first to last view, vertical [horizontal] (oblique)")
    g.add_argument("--linear", action="store_true",
                   help="image files hold linear values (default: 8/16-bit files are sRGB)")


def add_display_options(p: argparse.ArgumentParser) -> None:
    """Display (layer stack) options."""
    g = p.add_argument_group("display")
    g.add_argument("--layers", type=positive_int, metavar="N", help="number of layers (default 5)")
    g.add_argument("--thickness", type=finite_float, metavar="MM",
                   help="distance from the back to the front layer (default 12)")
    g.add_argument("--resolution", nargs="+", type=positive_int, metavar="PX",
                   help="layer resolution, rows [cols]; default: the light field's")
    g.add_argument("--layer-size", nargs="+", type=finite_float, metavar="MM",
                   help="layer size, height [width]; default: the image plane size")
    g.add_argument("--min-transmission", type=finite_float, metavar="T",
                   help="darkest printable transmittance, in (0, 1) (default 0.01, or the "
                        "printer profile's)")
    g.add_argument("--printer", metavar="PROFILE",
                   help="printer profile (TOML or built-in name): sets the minimum transmission, "
                        "the layer resolution from its dpi (unless --resolution) and folds its "
                        "ink spread into the model, so the solve finds what to print")


def add_solver_options(p: argparse.ArgumentParser) -> None:
    """Solver options."""
    g = p.add_argument_group("solver")
    g.add_argument("--solver", default="sart", choices=("sart",), help="solver (default sart)")
    g.add_argument("--iterations", type=int, default=50, metavar="N", help="iterations (default 50)")
    g.add_argument("--relaxation", type=finite_float, default=1.0, metavar="L",
                   help="SART relaxation λ in (0, 2) (default 1)")
    g.add_argument("--interp", choices=("nearest", "bilinear"), default="bilinear",
                   help="ray–layer interpolation (default bilinear)")
    g.add_argument("--projector", choices=("matrix-free", "explicit"), default="matrix-free",
                   help="projector implementation (default matrix-free)")
    g.add_argument("--time-budget", type=finite_float, metavar="S", help="stop after S seconds")
    g.add_argument("--target-psnr", type=finite_float, metavar="DB", help="stop at this PSNR")


def _geometry_from_args(args: argparse.Namespace, base: Geometry | None) -> Geometry:
    image_size = _pair("--image-size", args.image_size)
    projection = args.projection or (base.kind if base is not None else None)
    if projection is None:
        raise UserError("--projection {perspective,oblique} is required for a light field file")
    if projection == "perspective":
        b = base if isinstance(base, PerspectiveGeometry) else None
        baseline = _pair("--baseline", args.baseline) or (
            (b.baseline_y_mm, b.baseline_x_mm) if b else None)
        distance = args.camera_distance if args.camera_distance is not None else (
            b.camera_distance_mm if b else None)
        if baseline is None or distance is None:
            raise UserError("perspective light fields need --baseline MM [MM] and --camera-distance MM "
                            "(with auto: --baseline MM [MM] auto scales that nominal baseline)")
        if args.fov is not None:
            raise UserError("--fov applies to oblique light fields; use --baseline for perspective")
        return PerspectiveGeometry(baseline[0], baseline[1], distance,
                                   image_size or (b.image_size_mm if b else None))
    o = base if isinstance(base, ObliqueGeometry) else None
    fov = _pair("--fov", args.fov) or ((o.fov_y_deg, o.fov_x_deg) if o else None)
    if fov is None:
        raise UserError("oblique light fields need --fov DEG [DEG]")
    if args.baseline is not None or args.camera_distance is not None:
        raise UserError("--baseline MM/--camera-distance apply to perspective light fields; use --fov")
    return ObliqueGeometry(fov[0], fov[1], image_size or (o.image_size_mm if o else None))


def load_printer(args: argparse.Namespace) -> PrinterProfile | None:
    """The printer profile named by ``--printer``, or ``None``."""
    if getattr(args, "printer", None) is None:
        return None
    return load_profile(args.printer)


def load_input(args: argparse.Namespace, printer: PrinterProfile | None = None
               ) -> tuple[LightField, Display, str]:
    """Load INPUT and build the display from the options; returns ``(lf, display, scene name)``.

    With a ``printer`` profile the layer resolution defaults to the printer's pixels over the
    layer size and the minimum transmission to what one printed layer reaches.
    """
    _split_baseline(args)
    scene: SampleScene | None = None
    if args.input.startswith(SAMPLE_PREFIX):
        name = args.input[len(SAMPLE_PREFIX):]
        views = tuple(args.grid) if args.grid else (7, 7)
        res = _pair("--resolution", args.resolution)
        scene = sample_scene(name, views, tuple(int(r) for r in res) if res else (128, 128))
        lf = scene.light_field
        geometry = _geometry_from_args(args, lf.geometry)
        if geometry != lf.geometry:
            raise UserError("a sample scene's geometry is fixed; geometry options do not apply to it")
        scene_name = args.input
    else:
        geometry = _geometry_from_args(args, None)
        lf = load_light_field(args.input, geometry, tuple(args.grid) if args.grid else None,
                              linear=args.linear)
        scene_name = lf.name
    s, t = lf.resolution
    base = scene.display if scene else None
    res = _pair("--resolution", args.resolution)
    size = _pair("--layer-size", args.layer_size) or geometry.image_size_mm or (
        (base.height_mm, base.width_mm) if base else None)
    if size is None:
        raise UserError("give the physical size: --layer-size MM [MM] or --image-size MM [MM]")
    if res:
        rows, cols = int(res[0]), int(res[1])
    elif printer is not None:
        rows, cols = (max(1, round(size[0] / printer.pixel_mm)), max(1, round(size[1] / printer.pixel_mm)))
    else:
        rows, cols = s, t
    default_t_min = printer.layer_min_transmission if printer is not None else (
        base.min_transmission if base else 0.01)
    try:
        display = Display(
            layers=args.layers if args.layers is not None else (base.layers if base else 5),
            rows=rows, cols=cols, height_mm=size[0], width_mm=size[1],
            thickness_mm=args.thickness if args.thickness is not None else (
                base.thickness_mm if base else 12.0),
            min_transmission=args.min_transmission if args.min_transmission is not None
            else default_t_min,
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    return lf, display, scene_name
