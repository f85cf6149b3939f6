"""``layered3d check-alignment PHOTO... --result DIR --camera camera.json --out DIR``."""

from __future__ import annotations

import argparse
import re
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from layered3d.commands import command_help
from layered3d.console import progress, say, warn
from layered3d.errors import UsageError, UserError
from layered3d.images import error_colours, write_png
from layered3d.options import finite_float, stack_from_spec
from layered3d.outputs import check_output, output_folder
from layered3d.spec import StackSpec
from optimize.atomic import write_json
from optimize.colour import to_uint8_srgb
from optimize.resultdir import read_result
from optimize.stack import Stack, parse_index

if TYPE_CHECKING:
    from calibration.stack_layout import StackLayout

#: Difference maps are colour-mapped over [0, DIFF_MAX] (linear RMSE).
DIFF_MAX = 0.1


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``check-alignment`` subcommand."""
    p = subparsers.add_parser(
        "check-alignment",
        help=command_help("check-alignment"),
        description="Detect every layer's fiducials in the photos, estimate each camera pose "
        "from the reference layer, fit every other layer's offset, rotation and scale with "
        "parallax modelled, combine all photos, and compare each photo with the simulated "
        "view. Writes alignment.json, annotated photos and comparison images to --out.",
    )
    p.add_argument("photos", nargs="+", metavar="PHOTO", help="photos of the lit stack")
    p.add_argument("--result", required=True, metavar="RESULT_DIR",
                   help="optimizer result folder the masks were printed from")
    p.add_argument("--camera", metavar="JSON",
                   help="camera.json from `layered3d camera-calibrate` (default: approximate "
                   "intrinsics from the first photo's EXIF)")
    p.add_argument("--focal-mm", type=float, help="focal length when EXIF lacks it")
    p.add_argument("--sensor-width-mm", type=float, help="sensor width when EXIF lacks it")
    p.add_argument("--fiducials", metavar="JSON",
                   help="fiducial sidecar of the printed PDF (default: RESULT_DIR/"
                   "masks.fiducials.json or the only *.fiducials.json there)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--encoding", default="srgb",
                   help="how the photos encode light: srgb (JPEG, default), linear (RAW "
                   "converted to linear 16-bit), gamma:G")
    p.add_argument("--reference-layer", type=int, default=1, metavar="N",
                   help="layer the others are measured against, as printed (1 = nearest the "
                   "backlight, default)")
    p.add_argument("--tolerance-mm", type=float, default=0.1, help="offset tolerance (mm)")
    p.add_argument("--tolerance-deg", type=float, default=0.1, help="rotation tolerance (deg)")
    p.add_argument("--tolerance-scale-pct", type=float, default=0.2,
                   help="scale tolerance (percent)")
    p.add_argument("--no-compare", action="store_true",
                   help="skip the photo-against-simulation comparison")
    p.add_argument("--update-profile", metavar="OUT.toml",
                   help="from the registered photos, measure the printed transmittance the "
                   "sheets reached against what was requested (one response for all sheets) "
                   "and write the printer profile with it folded into its tone curves, so "
                   "the next print starts from the measured response")
    p.add_argument("--printer", metavar="PROFILE",
                   help="with --update-profile: the profile the masks were printed with "
                   "(default: the one the fiducial sidecar records)")
    g = p.add_argument_group(
        "stack", "the slabs the sheets sit between (rays are traced through them with Snell's "
        "law). Default: the stack recorded in the sidecar, else the result's display, else air")
    g.add_argument("--spacer-mm", type=finite_float, metavar="MM",
                   help="thickness of every spacer between consecutive layers (uniform stack, "
                   "no cover); must match the layer depths")
    g.add_argument("--spacer-index", metavar="N|MATERIAL",
                   help="refractive index of the spacers: air, glass (1.52), pmma (1.49) or a "
                   "number >= 1 (alone: the recorded stack's gaps and cover with this gap index; "
                   "`air` checks the gaps without refraction)")
    g.add_argument("--stack", metavar="FILE.toml",
                   help="stack file: cover, every gap and the back slab with thickness and "
                   "index (see README)")
    p.set_defaults(func=run)


#: Largest difference between the result's and the sidecar's layer size (mm) that is accepted.
SIZE_TOLERANCE_MM = 0.01


def _check_layout(layout: StackLayout, layer_z: np.ndarray, result: str,
                  layer_size_mm: tuple[float, float]) -> None:
    """Refuse a sidecar that does not belong to the result (layers, depths, layer size)."""
    h, w = (float(v) for v in layer_size_mm)
    sh, sw = (float(v) for v in layout.layer_size_mm)
    if max(abs(h - sh), abs(w - sw)) > SIZE_TOLERANCE_MM:
        raise UserError(f"{layout.source} describes {sw:g} x {sh:g} mm layers (width x height) "
                        f"but {Path(result) / 'result.json'} has {w:g} x {h:g} mm "
                        "(display.layer_size_mm); sidecar and result do not belong together: "
                        "pass the sidecar of the PDF printed from this result (--fiducials)")
    layers = {s.layer for s in layout.sheets}
    if layers != set(range(len(layer_z))):
        raise UserError(f"{layout.source}: describes layers {sorted(i + 1 for i in layers)} "
                        f"but {result} has {len(layer_z)} layers; pass the sidecar of the PDF "
                        "printed from this result (--fiducials)")
    for s in layout.sheets:
        if abs(s.z_mm - float(layer_z[s.layer])) > 1e-3:
            raise UserError(f"{layout.source}: {s.name} is at z = {s.z_mm:g} mm but {result} "
                            f"puts it at {float(layer_z[s.layer]):g} mm; sidecar and result "
                            "do not belong together")


def _rgb(u: np.ndarray) -> np.ndarray:
    """An ``(H, W, 1)`` or ``(H, W, 3)`` image as three channels (grey repeated)."""
    return np.repeat(u, 3, axis=2) if u.shape[2] == 1 else u


def _resolve_stack(spec: StackSpec, layout: StackLayout, display_stack: Stack | None,
                   layers: int, thickness_mm: float) -> tuple[StackLayout, str]:
    """The layout with the stack to trace rays through, and where that stack came from.

    ``--spacer-index`` alone changes only the gaps' index of the recorded stack (sidecar, else
    result), keeping its cover and gap thicknesses; without a recorded stack it makes uniform
    gaps from the result's thickness.
    """
    base = layout.stack if layout.stack is not None else display_stack
    index_only = spec.spacer_index is not None and spec.spacer_mm is None and spec.file is None
    if index_only and base is not None:
        try:
            n = parse_index(spec.spacer_index, "--spacer-index")
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        stack = replace(base, gaps=tuple(replace(g, index=n) for g in base.gaps))
        return layout.with_stack(stack), "recorded stack, gaps' index from the command line"
    override = stack_from_spec(spec, layers, thickness_mm)
    if override is not None:
        return layout.with_stack(override), "command line"
    if layout.stack is not None:
        return layout, "sidecar"
    if display_stack is not None:
        return layout.with_stack(display_stack), "result (the sidecar records none)"
    return layout, "none"


def describe_stack(stack: Stack | None) -> str:
    """One line: ``"2 mm cover n 1.52, 3 gaps of 4 mm n 1.52"`` or ``"air"``."""
    if stack is None or stack.is_air:
        return "air (straight rays)"
    parts = []
    if stack.cover.thickness_mm > 0:
        parts.append(f"{stack.cover.thickness_mm:g} mm cover n {stack.cover.index:g}")
    gaps = sorted({(g.thickness_mm, g.index) for g in stack.gaps})
    if len(gaps) == 1:
        d, n = gaps[0]
        parts.append(f"{len(stack.gaps)} gap{'s' * (len(stack.gaps) != 1)} of {d:g} mm "
                     f"n {n:g}")
    else:
        parts.append("gaps " + ", ".join(f"{g.thickness_mm:g} mm n {g.index:g}"
                                         for g in stack.gaps))
    return ", ".join(parts)


def _stem(k: int, photo: str) -> str:
    return f"{k:02d}_" + re.sub(r"[^A-Za-z0-9_-]+", "_", Path(photo).stem)[:40]


def run(args: argparse.Namespace) -> int:
    """Run ``layered3d check-alignment``."""
    # here, not at import: the fit, the photos and the simulation load scipy, OpenCV and the
    # as-printed model (numba); --help needs none of them (issue 17)
    from calibration.alignment import Tolerance, check_alignment
    from calibration.annotate import annotate_photo
    from calibration.camera import camera_from_exif, load_camera
    from calibration.compare import compare_with_simulation
    from calibration.errors import CalibrationError
    from calibration.photo import decode, read_photo, write_photo
    from calibration.response import StackPhoto, fit_response, saturated_pixels
    from calibration.stack_layout import find_sidecar, load_layout
    from layered3d import profile_update

    stored = read_result(args.result)
    side = Path(args.fiducials) if args.fiducials else find_sidecar(args.result)
    layout = load_layout(side)
    _check_layout(layout, stored.display.layer_z, args.result,
                  (stored.display.height_mm, stored.display.width_mm))
    layout, stack_source = _resolve_stack(StackSpec.from_namespace(args), layout, stored.display.stack,
                                          stored.display.layers, stored.display.thickness_mm)
    if stack_source != "none":
        say(f"stack: {describe_stack(layout.stack)} (from the {stack_source}); rays are "
              "traced through it")
    ref_layer = args.reference_layer - 1
    ref = [s.sheet for s in layout.sheets if s.layer == ref_layer]
    if not ref:
        raise UserError(f"--reference-layer {args.reference_layer}: the stack has layers "
                        f"1–{stored.display.layers}")
    if args.camera:
        camera = load_camera(args.camera)
    else:
        camera = camera_from_exif(args.photos[0], focal_mm=args.focal_mm,
                                  sensor_width_mm=args.sensor_width_mm)
        say(f"note: no --camera given; {camera.note} (f = {camera.focal_px:.0f} px). "
              "Calibrate with `layered3d camera-calibrate` for exact results.")
    check_output(args.out, [args.result, *args.photos])
    update = None
    if args.update_profile:
        if args.no_compare:
            raise UsageError("--update-profile needs the comparison with the simulation; "
                             "drop --no-compare")
        update = (profile_update.check_target(args.update_profile),
                  profile_update.old_profile(args.printer, side))
    elif args.printer:
        raise UsageError("--printer is only used with --update-profile")
    photos = [(p, read_photo(p)) for p in args.photos]
    shots: list[StackPhoto] = []
    refused = None
    update_lines: list[str] = []
    tol = Tolerance(args.tolerance_mm, args.tolerance_deg, args.tolerance_scale_pct)
    report = check_alignment(photos, camera, layout, encoding=args.encoding, reference=ref[0],
                             tolerance=tol,
                             progress=lambda m: progress(f"  {m}"))
    with output_folder(args.out, [args.result, *args.photos]) as out:
        data = report.to_dict()
        data["result"] = str(args.result)
        data["fiducials"] = str(side)
        data["stack_source"] = stack_source
        data["display"] = {"layers": stored.display.layers,  # checked by optimize.poses
                           "layer_size_mm": [stored.display.height_mm, stored.display.width_mm]}
        comparisons = []
        # a stack built one sheet at a time: the photos show only the sheets mounted so far,
        # and so does the simulation they are compared with (sheets found in no photo are
        # left out of it, as clear film)
        missing = [r.sheet for r in report.sheets if r.status == "not found"]
        mounted = replace(layout, sheets=tuple(s for s in layout.sheets
                                               if s.sheet not in missing))
        if missing and not args.no_compare:
            say(f"note: sheet(s) {', '.join(str(k) for k in missing)} found in no photo: the "
                "simulation shows the stack without them (not mounted yet)")
        data["compared_sheets"] = [s.sheet for s in mounted.sheets]
        for k, (name, img) in enumerate(photos):
            stem = _stem(k, name)
            write_photo(out / f"annotated_{stem}.png", annotate_photo(img, report, layout, k,
                                                                      encoding=args.encoding))
            if args.no_compare or name not in report.fit.photos:
                continue
            pose = report.fit.poses[report.fit.photos.index(name)]
            linear = decode(img, args.encoding)  # once: the comparison and the response fit
            try:
                cmp_ = compare_with_simulation(linear, camera, pose,
                                               mounted, stored.transmittance,
                                               report.fit.misalignment)
            except CalibrationError as exc:
                warn(f"{name}: no comparison with the simulation: {exc}")
                continue
            sim8 = to_uint8_srgb(cmp_.simulated)  # each image converted once, written twice
            reg8 = to_uint8_srgb(cmp_.photo_registered)
            diff8 = error_colours(cmp_.difference, DIFF_MAX)
            write_png(out / f"simulated_{stem}.png", sim8)
            write_png(out / f"registered_{stem}.png", reg8)
            write_png(out / f"difference_{stem}.png", diff8)
            side_by_side = np.concatenate([_rgb(reg8), _rgb(sim8), diff8], axis=1)
            write_photo(out / f"compare_{stem}.png", side_by_side)
            comparisons.append({"photo": name, **cmp_.summary()})
            if update is not None:
                shots.append(StackPhoto(name, linear, saturated_pixels(img), pose, cmp_))
        data["comparison"] = comparisons
        if update is not None:
            try:
                fit = fit_response(shots, camera, mounted, stored.transmittance,
                                   report.fit.misalignment)
                data["printer_response"], update_lines = profile_update.write_update(
                    fit, update[1], update[0], args.result)
            except CalibrationError as exc:
                refused = f"--update-profile: no profile written: {exc}"
                data["printer_response"] = {"error": refused}
        write_json(out / "alignment.json", data, indent=1)
    used = len(report.fit.photos)
    for w in report.warnings:
        warn(w)
    q = report.quality
    noise = "" if q is None else f" (detection noise {q.noise_px:.2f} px)"
    print(f"alignment of {len(layout.sheets)} sheets from {used} of {len(photos)} photo(s), "
          f"reference {layout.sheet(report.reference).name}, corner rms "
          f"{report.fit.rms_px:.2f} px{noise}, {len(report.fit.left_out)} marker(s) left out:")
    for s in report.sheets:
        if s.misalignment is not None and s.status == "unreliable":
            print(f"  {s.name}: not reported (the model does not fit its markers; see the "
                  "warning)")
        elif s.misalignment is not None and s.status != "reference":
            m, sd = s.misalignment, s.sigma
            if sd is None:
                raise RuntimeError(f"{s.name}: measured, but without its uncertainty")
            print(f"  {s.name}: x {m.dx_mm:+.3f} ± {sd.dx_mm:.3f} mm, y {m.dy_mm:+.3f} ± "
                  f"{sd.dy_mm:.3f} mm, rotation {m.rotation_deg:+.3f} ± {sd.rotation_deg:.3f}°, "
                  f"scale {100 * m.scale:+.3f} ± {100 * sd.scale:.3f} %  [{s.status}]")
    print("corrections:")
    for line in report.corrections():
        print(f"  {line}")
    for c in comparisons:
        print(f"  {c['photo']}: photo vs simulation PSNR {c['psnr_db']:.2f} dB, SSIM "
              f"{c['ssim']:.3f} ({'ECC' if c['ecc_used'] else 'markers only'}; registered on "
              f"{c['markers_matched']} markers, {len(c['markers_left_out'])} left out)")
    for n in report.notes:
        say(f"note: {n}")
    if report.warnings:  # a reminder after the numbers
        warn("the layers marked unreliable above get no correction (see the first "
              "warning)")
    say(f"wrote {Path(args.out) / 'alignment.json'}")
    for line in update_lines:
        print(line)
    if refused is not None:
        raise UserError(refused)
    return 0
