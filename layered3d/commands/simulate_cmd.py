"""``layered3d simulate DIR --out DIR2``: render what the optimised layers show, for any view.

Views are named ``I,J`` (view row, view column of the input grid), ``all`` (the whole input
grid, the default) or given as new camera positions with ``--camera Y,X`` — millimetres on
the camera plane for perspective light fields, degrees for oblique ones. Grid views are
compared with the input light field when it can be loaded again.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from fab.profile import load_profile
from fab.psf import InkBlur
from layered3d import images
from layered3d.errors import UserError
from layered3d.options import open_lazy
from optimize.atomic import write_json
from optimize.lightfield import Geometry, LightField, ObliqueGeometry, PerspectiveGeometry
from optimize.metrics import error_map, per_view_metrics
from optimize.resultdir import read_result
from optimize.scenes import sample_scene
from optimize.simulate import simulate


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` subcommand."""
    p = sub.add_parser("simulate", help="render views of optimised layers (also new viewpoints)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("result", metavar="DIR", help="result directory of `layered3d optimize`")
    p.add_argument("--views", nargs="+", default=["all"], metavar="I,J",
                   help="grid views to render: 'all' (default) or I,J pairs")
    p.add_argument("--camera", nargs="+", default=[], metavar="Y,X",
                   help="extra viewpoints: camera position in mm (perspective) or view angles "
                        "in degrees (oblique), vertical first")
    p.add_argument("--refraction", choices=("exact", "paraxial"), default="exact",
                   help="ray model of a refracting stack: exact (default: Snell's law per ray, "
                        "what the stack shows) or paraxial (what a paraxial solve assumed)")
    p.add_argument("--out", required=True, metavar="DIR2", help="output directory")
    p.set_defaults(func=run)


def _parse_pairs(values: list[str], what: str, kind: type) -> list[tuple]:
    pairs = []
    for text in values:
        parts = text.split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            pairs.append((kind(parts[0]), kind(parts[1])))
        except ValueError:
            raise UserError(f"{what} must look like A,B (e.g. 0,3), got {text!r}") from None
    return pairs


def _novel_geometry(geometry: Geometry, y: float, x: float) -> Geometry:
    if isinstance(geometry, PerspectiveGeometry):
        return replace(geometry, camera_y_mm=(y,), camera_x_mm=(x,))
    if isinstance(geometry, ObliqueGeometry):
        return replace(geometry, angle_y_deg=(y,), angle_x_deg=(x,))
    raise UserError(f"unsupported geometry {geometry!r}")


def _reload_input(meta: dict, geometry: Geometry):
    """The input light field again (with the selection it was solved with), if it can be
    found; else ``None``."""
    src = meta.get("input", "")
    views = tuple(meta["views"])
    res = tuple(meta["resolution"])
    options = meta.get("input_options")
    try:
        if src.startswith("sample:"):
            if options and (options.get("angular") or options.get("crop")
                            or options.get("downsample", 1) != 1):
                return None  # the solved scene was a selection of a differently sized one
            return sample_scene(src[len("sample:"):], views, res).light_field
        if src and Path(src).exists():
            if options is None:  # results written before input options were recorded
                options = {"grid": list(views)} if Path(src).is_dir() else {}
            lazy = open_lazy(src, options)
            if lazy.views != views or lazy.resolution != res:
                return None
            return LightField(lazy.read_window(), geometry, name=src)
    except (ValueError, OSError):
        return None
    return None


def _printed_layers(stored) -> tuple[np.ndarray, str | None]:
    """The layers as printed: a ``--printer`` solve stored what to *print*; the display shows
    it spread by the ink (``K``), as ``optimize`` simulated it. Returns the layers and a note
    saying what was done (``None`` without a printer)."""
    printer = stored.meta.get("printer")
    if not printer:
        return stored.transmittance, None
    d = stored.display
    for source in (printer.get("source"), printer.get("name")):
        try:
            profile = load_profile(source)
        except (OSError, ValueError):
            continue
        blur = InkBlur.from_profile(profile, (d.height_mm, d.width_mm), (d.rows, d.cols))
        printed = np.clip(blur.simulate_print(stored.transmittance), d.min_transmission, 1.0)
        return printed, f"masks shown as printed with {profile.name}'s ink spread"
    return stored.transmittance, (f"printer profile {printer.get('name')!r} not found: masks shown "
                                  "without its ink spread")


def run(args: argparse.Namespace) -> int:
    """Run ``simulate``."""
    stored = read_result(args.result)
    meta = stored.meta
    out = images.ensure_dir(args.out)
    u_count, v_count = meta["views"]
    interp = meta.get("interpolation", "bilinear")
    res = tuple(meta["resolution"])
    if args.views == ["all"]:
        grid = [(i, j) for i in range(u_count) for j in range(v_count)]
    else:
        grid = _parse_pairs(args.views, "--views", int)
        for i, j in grid:
            if not (0 <= i < u_count and 0 <= j < v_count):
                raise UserError(f"view {i},{j} is outside the {u_count}×{v_count} grid")
    novel = _parse_pairs(args.camera, "--camera", float)
    summary: dict = {"views": {}, "cameras": {},
                     "refraction": args.refraction if stored.display.refracting else "air"}
    layers, note = _printed_layers(stored)
    summary["printed"] = note
    if note:
        print(f"note: {note}")
    jobs: list[tuple] = []
    if grid:
        shown = simulate(stored.display, layers, stored.geometry,
                         (u_count, v_count), res, interp, refraction=args.refraction).data
        reference = _reload_input(meta, stored.geometry)
        if reference is not None and reference.data.shape != shown.shape:
            reference = None
        if reference is not None:
            rmse, psnr = per_view_metrics(shown, reference.data)
        for i, j in grid:
            name = images.view_name(i, j)
            jobs.append((images.write_srgb_png, out / f"sim_{name}.png", shown[i, j]))
            entry: dict = {"file": f"sim_{name}.png"}
            if reference is not None:
                entry.update(psnr_db=round(float(psnr[i, j]), 3), rmse=round(float(rmse[i, j]), 6))
                jobs.append((images.write_error_png, out / f"error_{name}.png",
                             error_map(shown[i, j], reference.data[i, j])))
            summary["views"][f"{i},{j}"] = entry
        summary["compared_with_input"] = reference is not None
    for n, (y, x) in enumerate(novel):
        try:
            geometry = _novel_geometry(stored.geometry, y, x)
        except ValueError as exc:
            raise UserError(f"--camera {y},{x}: {exc}") from None
        view = simulate(stored.display, layers, geometry, (1, 1), res, interp,
                        refraction=args.refraction).data
        fname = f"camera_{n:02d}.png"
        jobs.append((images.write_srgb_png, out / fname, view[0, 0]))
        summary["cameras"][fname] = {"y": y, "x": x,
                                     "unit": "mm" if stored.geometry.kind == "perspective" else "deg"}
    images.write_many(jobs)
    write_json(out / "simulate.json", summary)
    n_files = len(grid) + len(novel)
    msg = f"wrote {n_files} simulated view(s) to {out}"
    if grid and summary.get("compared_with_input"):
        ps = [v["psnr_db"] for v in summary["views"].values()]
        msg += f"; PSNR against the input {min(ps):.2f}–{max(ps):.2f} dB (mean {np.mean(ps):.2f})"
    print(msg)
    return 0
