"""``layered3d simulate DIR --out DIR2``: render what the printed layers show, for any view.

Views are named ``I,J`` (view row, view column of the input grid), ``all`` (the whole input
grid, the default) or given as new camera positions with ``--camera Y,X`` — millimetres on
the camera plane for perspective light fields, degrees for oblique ones. Grid views are
compared with the input light field when it can be loaded again.

By default the views are rendered **as printed** (printed squares, the printer's ink spread
and tone curve when the result was solved with one, rays straight in air and refracted exactly
at every slab face, ``--view-samples``² rays averaged per view pixel). ``--model`` renders the
solver's own model instead (its interpolation, one ray per pixel, ``--refraction``).
``--spacer-mm``/``--spacer-index``/``--stack`` show the masks through another physical stack
than the one they were solved for (the light field's image plane stays where it is).
``--poses alignment.json`` shows the stack as assembled (every layer at its measured pose) next
to the design: ``simulate.json`` holds the PSNR of both and the loss of every view.
"""

from __future__ import annotations

import argparse
import re
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from fab.profile import load_profile
from layered3d import images
from layered3d.commands import command_help
from layered3d.console import say
from layered3d.errors import UsageError, UserError
from layered3d.options import finite_float, open_lazy, positive_int, stack_from_spec
from layered3d.outputs import output_folder
from layered3d.report import write_assembled_report
from layered3d.spec import StackSpec
from optimize.atomic import write_json
from optimize.choices import DEFAULT_VIEW_SAMPLES
from optimize.display import Display
from optimize.lightfield import Geometry, LightField, ObliqueGeometry, PerspectiveGeometry
from optimize.metrics import error_map, per_view_metrics, psnr_from_mse
from optimize.rays import Interpolation
from optimize.resultdir import StoredResult, read_result
from optimize.scenes import sample_scene

if TYPE_CHECKING:  # the renderers load numba: imported where they run, not for `--help`
    from optimize.as_printed import PrintModel

#: What argparse reads as a (negative) value, not an option: numbers and ``Y,X`` pairs.
_NEGATIVE_PAIR = re.compile(r"^-\d*\.?\d+(,-?\d*\.?\d+)?$")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` subcommand."""
    p = sub.add_parser("simulate", help=command_help("simulate"),
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("result", metavar="DIR", help="result directory of `layered3d optimize`")
    p.add_argument("--views", nargs="+", default=["all"], metavar="I,J",
                   help="grid views to render: 'all' (default) or I,J pairs")
    # "-9,14" is a value of --camera, not an option: argparse takes only plain negative
    # numbers for values, so let it take negative "Y,X" pairs too
    p._negative_number_matcher = _NEGATIVE_PAIR
    p.add_argument("--camera", nargs="+", default=[], metavar="Y,X",
                   help="extra viewpoints: camera position in mm (perspective) or view angles "
                        "in degrees (oblique), vertical first")
    p.add_argument("--view-samples", type=positive_int, default=DEFAULT_VIEW_SAMPLES, metavar="K",
                   help=f"rays per view pixel and axis, as printed (default {DEFAULT_VIEW_SAMPLES})")
    p.add_argument("--model", action="store_true",
                   help="render the solver's model (its interpolation, one ray per pixel) instead "
                        "of the print")
    p.add_argument("--refraction", choices=("exact", "paraxial"), default="exact",
                   help="with --model: ray model of a refracting stack, exact (default) or "
                        "paraxial (what a paraxial solve assumed); the print is always exact")
    g = p.add_argument_group("another physical stack (default: the one solved for)")
    g.add_argument("--spacer-mm", type=finite_float, metavar="MM",
                   help="thickness of every spacer between consecutive layers")
    g.add_argument("--spacer-index", metavar="N|MATERIAL",
                   help="refractive index of the spacers: air, glass, pmma or a number >= 1")
    g.add_argument("--stack", metavar="FILE.toml", help="stack file (see README)")
    p.add_argument("--poses", metavar="FILE.json",
                   help="the stack as assembled: alignment.json of `layered3d check-alignment` "
                        "(or a hand-written file of sheets and their misalignment); the views "
                        "are rendered with every layer at its measured pose and compared with "
                        "the design's (PSNR of both, loss per view)")
    p.add_argument("--out", required=True, metavar="DIR2", help="output directory")
    p.set_defaults(func=run)


def assembled_display(display: Display, poses_file: str | None) -> tuple[Display, list[str]]:
    """``display`` with its layers at the poses of ``poses_file`` (``None``: as it is) and the
    loader's notes; a bad file is a :class:`UserError` naming it and the cause."""
    from layered3d.closedloop import pose_file

    if poses_file is None:
        return display, []
    found = pose_file(poses_file, display)
    return replace(display, poses=found.poses), list(found.notes)


def _parse_pairs(values: list[str], what: str, kind: type) -> list[tuple]:
    pairs = []
    for text in values:
        parts = text.split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            pairs.append((kind(parts[0]), kind(parts[1])))
        except ValueError:
            raise UsageError(f"{what} must look like A,B (e.g. 0,3), got {text!r}") from None
    return pairs


def _novel_geometry(geometry: Geometry, y: float, x: float) -> Geometry:
    if isinstance(geometry, PerspectiveGeometry):
        return replace(geometry, camera_y_mm=(y,), camera_x_mm=(x,))
    if isinstance(geometry, ObliqueGeometry):
        return replace(geometry, angle_y_deg=(y,), angle_x_deg=(x,))
    raise UserError(f"unsupported geometry {geometry!r}")


def reload_input(meta: dict, geometry: Geometry) -> LightField | None:
    """The input light field of a result again (with the selection it was solved with), if it
    can be found; else ``None``. ``meta`` is the result's record (``result.json``), ``geometry``
    its light field geometry (``simulate`` and the workbench's preview use it)."""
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


def result_print_model(stored: StoredResult, display: Display,
                       view_samples: int) -> tuple[PrintModel, str | None]:
    """The print model of a result: with the printer profile it was solved with (ink spread,
    tone curve) when it can be found. Returns the model and a note (``None`` without a printer).
    ``simulate`` and the workbench's preview use it."""
    from fab.print_model import print_model as printer_print_model

    printer = stored.record.printer
    if not printer:
        return printer_print_model(None, display, view_samples), None
    for source in (printer.get("source"), printer.get("name")):
        if source is None:  # (load_profile(None) raises TypeError, which is not caught below)
            continue
        try:
            profile = load_profile(source)
        except (OSError, ValueError):
            continue
        return (printer_print_model(profile, display, view_samples),
                f"masks shown as printed by {profile.name} (ink spread, tone curve)")
    return (printer_print_model(None, display, view_samples),
            f"printer profile {printer.get('name')!r} not found: masks shown without its ink spread")


def _display_for(spec: StackSpec, display: Display) -> Display:
    """The result's display, or the same layers held in the stack of the options."""
    stack = stack_from_spec(spec, display.layers, display.thickness_mm,
                            given_layers=display.layers)
    if stack is None:
        return display
    try:
        return replace(display, stack=stack, depths_mm=None,
                       thickness_mm=stack.thickness_mm if stack.layers > 1 else display.thickness_mm)
    except ValueError as exc:
        raise UserError(f"--stack/--spacer-*: {exc}") from None


def _render(solver_refraction: str | None, display: Display, layers: np.ndarray,
            geometry: Geometry, views: tuple[int, int], res: tuple[int, int],
            interp: Interpolation, model: PrintModel) -> np.ndarray:
    """The views as printed (``model``), or with ``solver_refraction`` given the solver's
    model with that ray model (``--model``)."""
    from optimize.as_printed import simulate_as_printed
    from optimize.simulate import simulate

    if solver_refraction is not None:
        return simulate(display, layers, geometry, views, res, interp,
                        refraction=solver_refraction).data
    return simulate_as_printed(display, layers, geometry, views, res, model).data


def run(args: argparse.Namespace) -> int:
    """Run ``simulate``."""
    stored = read_result(args.result)
    meta = stored.meta
    design = _display_for(StackSpec.from_namespace(args), stored.display)
    display, pose_notes = assembled_display(design, args.poses)
    for line in pose_notes:
        say(f"note: {line}")
    solver_refraction = args.refraction if args.model else None
    u_count, v_count = stored.views
    # the record's string; the ray tables reject any value but these
    interp = cast(Interpolation, stored.record.interpolation)
    res = stored.resolution
    if args.views == ["all"]:
        grid = [(i, j) for i in range(u_count) for j in range(v_count)]
    else:
        grid = _parse_pairs(args.views, "--views", int)
        for i, j in grid:
            if not (0 <= i < u_count and 0 <= j < v_count):
                raise UserError(f"view {i},{j} is outside the {u_count}×{v_count} grid")
    novel = _parse_pairs(args.camera, "--camera", float)
    model, note = result_print_model(stored, display, args.view_samples)
    what = (f"solver model ({interp}, one ray per pixel, "
            f"{args.refraction if display.refracting else 'air'})" if args.model
            else f"as printed ({model.description or model.default_description(display)})")
    key = "psnr_model_db" if args.model else "psnr_as_printed_db"
    summary: dict = {"views": {}, "cameras": {}, "rendered": what,
                     "refraction": (args.refraction if args.model else "exact")
                     if display.refracting else "air",
                     "display": display.to_dict()}
    layers = stored.transmittance
    if args.model and stored.record.printer:  # the solver's model of a --printer solve: P K
        layers, _ = _blurred(stored, display)
    summary["printed"] = note
    if design is not stored.display:
        say(f"note: masks shown through another stack: {design.image_plane_description()}")
    posed = display is not design
    if posed:
        from layered3d.closedloop import pose_record

        summary["poses"] = pose_record(args.poses, display.poses)
    if note and not args.model:
        say(f"note: {note}")
    jobs: list[tuple] = []
    if grid:
        shown = _render(solver_refraction, display, layers, stored.geometry, (u_count, v_count), res, interp,
                        model)
        reference = reload_input(meta, stored.geometry)
        if reference is not None and reference.data.shape[:4] != shown.shape[:4]:
            reference = None
        if reference is not None and shown.shape[4] != reference.data.shape[4]:
            shown = np.repeat(shown, reference.data.shape[4], axis=4)
        if reference is not None:
            rmse, psnr = per_view_metrics(shown, reference.data)
        if posed and reference is not None:  # the design's views, for the loss of the assembly
            planned = _render(solver_refraction, design, layers, stored.geometry,
                              (u_count, v_count), res, interp, model)
            if planned.shape[4] != reference.data.shape[4]:
                planned = np.repeat(planned, reference.data.shape[4], axis=4)
            d_rmse, d_psnr = per_view_metrics(planned, reference.data)
            summary["design_" + key] = float(psnr_from_mse(float(np.mean(d_rmse**2))))
        for i, j in grid:
            name = images.view_name(i, j)
            jobs.append((images.write_srgb_png, f"sim_{name}.png", shown[i, j]))
            entry: dict = {"file": f"sim_{name}.png"}
            if reference is not None:
                entry[key] = round(float(psnr[i, j]), 3)
                entry["rmse"] = round(float(rmse[i, j]), 6)
                if posed:
                    entry["design_" + key] = round(float(d_psnr[i, j]), 3)
                    entry["loss_db"] = round(float(d_psnr[i, j] - psnr[i, j]), 3)
                jobs.append((images.write_error_png, f"error_{name}.png",
                             error_map(shown[i, j], reference.data[i, j])))
            summary["views"][f"{i},{j}"] = entry
        summary["compared_with_input"] = reference is not None
        if reference is not None:
            summary[key] = float(psnr_from_mse(float(np.mean(rmse**2))))
            if posed:
                summary["loss_db"] = summary["design_" + key] - summary[key]
    for n, (y, x) in enumerate(novel):
        try:
            geometry = _novel_geometry(stored.geometry, y, x)
        except ValueError as exc:
            raise UsageError(f"--camera {y},{x}: {exc}") from None
        view = _render(solver_refraction, display, layers, geometry, (1, 1), res, interp, model)
        fname = f"camera_{n:02d}.png"
        jobs.append((images.write_srgb_png, fname, view[0, 0]))
        summary["cameras"][fname] = {"y": y, "x": x,
                                     "unit": "mm" if stored.geometry.kind == "perspective" else "deg"}
    with output_folder(args.out, [args.result]) as out:
        images.write_many([(write, out / name, *rest) for write, name, *rest in jobs])
        write_json(out / "simulate.json", summary)
        if posed and summary.get("compared_with_input"):
            write_assembled_report(out, result=str(args.result), summary=summary)
    n_files = len(grid) + len(novel)
    msg = f"wrote {n_files} view(s) rendered {what} to {args.out}"
    if grid and summary.get("compared_with_input"):
        ps = [v[key] for v in summary["views"].values()]
        msg += (f"; PSNR against the input {summary[key]:.2f} dB "
                f"(views {min(ps):.2f}–{max(ps):.2f})")
        if posed:
            losses = [v["loss_db"] for v in summary["views"].values()]
            msg += (f" as assembled at the poses of {args.poses}, against "
                    f"{summary['design_' + key]:.2f} dB as designed: {summary['loss_db']:.2f} dB "
                    f"lost (views {min(losses):.2f}–{max(losses):.2f})")
    say(msg)
    if posed and summary.get("compared_with_input"):
        worst = max(summary["views"], key=lambda name: summary["views"][name]["loss_db"])
        say(f"most lost at view {worst} ({summary['views'][worst]['loss_db']:.2f} dB); loss per "
            f"view in {args.out}/report.html and loss_views.png")
    return 0


def _blurred(stored, display: Display) -> tuple[np.ndarray, str | None]:
    """The solver model's layers of a ``--printer`` solve: the masks spread by the ink on the
    layer grid (``K``), as the solver saw them."""
    from fab.psf import InkBlur

    printer = stored.record.printer or {}
    for source in (printer.get("source"), printer.get("name")):
        if source is None:  # (load_profile(None) raises TypeError, which is not caught below)
            continue
        try:
            profile = load_profile(source)
        except (OSError, ValueError):
            continue
        blur = InkBlur.from_profile(profile, (display.height_mm, display.width_mm),
                                    (display.rows, display.cols))
        return np.clip(blur.simulate_print(stored.transmittance), display.min_transmission, 1.0), None
    return stored.transmittance, "printer profile not found"
