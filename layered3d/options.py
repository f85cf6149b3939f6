"""Command-line options shared by the commands that solve or simulate, and their validation.

Two-value options are always *vertical first*, like the array axes: ``--grid U V`` (view
rows, view columns), ``--resolution ROWS COLS``, ``--image-size HEIGHT WIDTH``,
``--baseline VERTICAL HORIZONTAL``, ``--fov VERTICAL HORIZONTAL``. One value means both.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

from fab.profile import PrinterProfile, load_profile
from layered3d.errors import UsageError, UserError
from layered3d.spec import NATIVE_RESOLUTION, DisplaySpec, GeometrySpec, InputSpec, PrinterSpec, StackSpec
from optimize.choices import DEFAULT_VIEW_SAMPLES, ORDERINGS, PROJECTOR_KINDS, SOLVER_NAMES
from optimize.costs import EXACT_COST
from optimize.display import Display
from optimize.formats import FORMATS, AxisRange, GeometryHint, LazyLightField, open_light_field
from optimize.formats.arrays import ArraySource
from optimize.formats.quilt import LOOKING_GLASS, parse_layout
from optimize.formats.selection import scale_geometry
from optimize.lightfield import Geometry, LightField, geometry_from_dict
from optimize.rays import INTERPOLATIONS
from optimize.scenes import SCENE_NAMES, SampleScene, sample_scene
from optimize.stack import Stack, load_stack
from optimize.streamed import AnyLightField, StreamedLightField

SAMPLE_PREFIX = "sample:"


_LOOKING_GLASS_HELP = "; ".join(f"{k}: {d.cols}x{d.rows}, aspect {d.aspect:.4g}, "
                                f"{d.view_cone_deg:g}°" for k, d in LOOKING_GLASS.items())


def quilt_layout(text: str) -> tuple[int, int]:
    """argparse type: ``COLSxROWS``."""
    try:
        return parse_layout(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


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


def view_range(text: str) -> AxisRange:
    """argparse type: ``FROM:STEP:TO`` (inclusive; parts may be empty); refuses a step < 1
    and a range empty whatever the views (``TO < FROM``)."""
    try:
        r = AxisRange.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if r.step < 1:
        raise argparse.ArgumentTypeError(f"view step must be >= 1, got {r.step}")
    if r.start is not None and r.stop is not None and r.stop < r.start:
        raise argparse.ArgumentTypeError(f"view range {text} is empty (To < From)")
    return r


def pixel_range(text: str) -> tuple[int, int]:
    """argparse type: ``A:B``, a half-open pixel range."""
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        a, b = int(parts[0]), int(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected A:B pixel range (e.g. 0:256), got {text!r}") from None
    if not 0 <= a < b:
        raise argparse.ArgumentTypeError(f"pixel range {text!r} must satisfy 0 <= A < B")
    return a, b


def resolution_value(text: str) -> int | str:
    """argparse type: an integer >= 1 or the word ``native``."""
    return NATIVE_RESOLUTION if text == NATIVE_RESOLUTION else positive_int(text)


def baseline_value(text: str) -> float | str:
    """argparse type: a finite float or the word ``auto``."""
    return "auto" if text == "auto" else finite_float(text)


def add_input_options(p: argparse.ArgumentParser) -> None:
    """Light field input, selection and geometry options (shared by the commands that read one)."""
    p.add_argument("input", metavar="INPUT",
                   help="image folder (generic with --grid, Stanford out_RR_CC_*.png, HCI "
                        "input_CamNNN.png + parameters.cfg), Looking Glass quilt "
                        "…_qs{cols}x{rows}a{aspect}.png, .npy/.npz array, or "
                        f"{SAMPLE_PREFIX}NAME for a built-in scene ({', '.join(SCENE_NAMES)})")
    i = p.add_argument_group("input format and selection")
    i.add_argument("--format", default="auto", choices=("auto", *FORMATS),
                   help="input format (default: detected from the names)")
    i.add_argument("--grid", nargs=2, type=positive_int, metavar=("U", "V"),
                   help="views per column and per row of the grid (generic folders; sample "
                        "scenes); checked against the views of other formats")
    i.add_argument("--invert-u", action="store_true",
                   help="reverse the view rows (image folders stored bottom to top)")
    i.add_argument("--invert-v", action="store_true",
                   help="reverse the view columns (image folders stored right to left)")
    i.add_argument("--transpose-grid", action="store_true",
                   help="files run down the columns of the grid instead of along the rows")
    i.add_argument("--linear", action="store_true",
                   help="image files hold linear values (default: 8/16-bit files are sRGB)")
    i.add_argument("--angular", nargs="+", type=view_range, metavar="FROM:STEP:TO",
                   help="keep views FROM, FROM+STEP, … up to TO (inclusive), view rows [columns]; "
                        "parts may be empty (:2: = every other view)")
    i.add_argument("--crop", nargs=2, type=pixel_range, metavar=("Y0:Y1", "X0:X1"),
                   help="keep image rows Y0..Y1-1 and columns X0..X1-1 (source pixels)")
    i.add_argument("--downsample", type=positive_int, default=1, metavar="K",
                   help="average K×K pixel blocks (anti-aliased decimation; default 1)")
    i.add_argument("--exposure", type=finite_float, default=0.0, metavar="EV",
                   help="change the exposure by EV stops in linear light (values × 2^EV, "
                        "clipped at 1): brightens a dark capture (info and the plan suggest one)")
    i.add_argument("--quilt", type=quilt_layout, metavar="COLSxROWS",
                   help="a quilt image's tiles, where its name has no _qs{cols}x{rows} suffix "
                        "(view 0 bottom left)")
    i.add_argument("--aspect", type=finite_float, metavar="A",
                   help="a quilt's display aspect, width / height (where its name has none)")
    i.add_argument("--looking-glass", choices=tuple(LOOKING_GLASS), metavar="DEVICE",
                   help="Looking Glass preset: quilt layout, aspect and view cone (oblique "
                        "field of view) of the device, as documented by Looking Glass "
                        f"({_LOOKING_GLASS_HELP})")
    g = p.add_argument_group("light field geometry (of the stored light field; "
                             "default: what the format carries)")
    g.add_argument("--projection", choices=("perspective", "oblique"),
                   help="perspective (camera grid) or oblique (parallel views)")
    g.add_argument("--baseline", nargs="+", type=baseline_value, metavar="MM|auto",
                   help="camera grid extent, vertical [horizontal] (perspective); 'auto' (alone "
                        "or after the values) scales the baseline (or the oblique field of view) "
                        "so the scene's estimated depth fits the display's depth of field")
    g.add_argument("--camera-distance", type=finite_float, metavar="MM",
                   help="camera plane to image plane distance (perspective)")
    g.add_argument("--image-size", nargs="+", type=finite_float, metavar="MM",
                   help="image plane size, height [width], of the stored (uncropped) views: "
                        "--crop keeps its part of it (info shows the size solved); default: "
                        "the layer size")
    g.add_argument("--fov", nargs="+", type=finite_float, metavar="DEG",
                   help="field of view from first to last view, vertical [horizontal] (oblique)")


def add_display_options(p: argparse.ArgumentParser) -> None:
    """Display (layer stack) options."""
    g = p.add_argument_group("display")
    g.add_argument("--layers", type=positive_int, metavar="N", help="number of layers (default 5)")
    g.add_argument("--thickness", type=finite_float, metavar="MM",
                   help="distance from the back to the front layer (default 12)")
    g.add_argument("--resolution", nargs="+", type=resolution_value, metavar="PX|native",
                   help="layer resolution, rows [cols], or native: the printer's pixels over "
                        "the layer size (with --printer). Default: the light field's; with "
                        "--printer twice the light field's sampling of the layer plane (at "
                        "most the printer's pixels), and the PDF prints each layer pixel as a "
                        "square of printer pixels")
    g.add_argument("--layer-size", nargs="+", type=finite_float, metavar="MM",
                   help="layer size, height [width]; default: the image plane size")
    g.add_argument("--min-transmission", type=finite_float, metavar="T",
                   help="darkest printable transmittance, in (0, 1) (default 0.01, or the "
                        "printer profile's)")
    g.add_argument("--printer", metavar="PROFILE",
                   help="printer profile (TOML or built-in name): sets the minimum transmission "
                        "and folds its ink spread, on its own pixels, into the model, so the "
                        "solve finds what to print; the layers are solved at twice the light "
                        "field's sampling and printed at the printer's pixels (--resolution "
                        "native solves at those)")
    g.add_argument("--spacer-mm", type=finite_float, metavar="MM",
                   help="thickness of every spacer between consecutive layers (uniform stack); "
                        "the display thickness becomes (layers - 1) × MM")
    g.add_argument("--spacer-index", metavar="N|MATERIAL",
                   help="refractive index of the spacers: air (default), glass (1.52), pmma "
                        "(1.49) or a number >= 1; rays refract in them (see --refraction)")
    g.add_argument("--stack", metavar="FILE.toml",
                   help="stack file: cover, every gap and the back slab with thickness and "
                        "index (see README); sets the layer count and depths")
    g.add_argument("--image-plane-mm", type=finite_float, metavar="Z",
                   help="where the light field's image plane lies, as z in air coordinates "
                        "(mm from the layers' physical mid-plane, toward the viewer positive): "
                        "its rays are straight lines in air through their pixel there, refracted "
                        "where they enter the stack. Default: the stack's apparent mid-plane "
                        "(the physical mid-plane without glass), so content without disparity "
                        "appears centred in the display")


def add_solver_options(p: argparse.ArgumentParser, choose_solver: bool = True) -> None:
    """Solver options (``choose_solver=False`` leaves out ``--solver``)."""
    g = p.add_argument_group("solver")
    if choose_solver:
        g.add_argument("--solver", default="sart", choices=SOLVER_NAMES,
                       help="solver (default sart)")
    g.add_argument("--iterations", type=int, default=50, metavar="N",
                   help="iterations (default 50)")
    g.add_argument("--relaxation", type=finite_float, metavar="L",
                   help="relaxation: λ in (0, 2) for sart, os-sart and the SART warm start of "
                        "transmittance --transmittance-method lbfgsb; step in (0, 1] for fista, "
                        "in (0, 2) for transmittance (default 1)")
    g.add_argument("--tolerance", type=finite_float, metavar="TOL",
                   help="stop once the relative change of the layers falls below TOL")
    g.add_argument("--subsets", type=positive_int, metavar="N",
                   help="os-sart: number of view subsets (default min(3, view rows))")
    g.add_argument("--ordering", choices=ORDERINGS,
                   help="os-sart: subset ordering (default angular-distance)")
    g.add_argument("--warm-start", type=int, metavar="N",
                   help="transmittance: log-domain iterations first (FISTA, or SART before "
                        "L-BFGS-B; default 3)")
    g.add_argument("--transmittance-method", choices=("fista", "lbfgsb"),
                   help="transmittance: Gauss–Newton-preconditioned FISTA (default) or scipy "
                        "L-BFGS-B")
    g.add_argument("--interp", choices=INTERPOLATIONS,
                   help="ray–layer weights of the solver's model: nearest, bilinear (default; "
                        "the absorbance interpolated between pixel centres) or box (the overlap "
                        "of the view pixel's footprint with each layer pixel; paraxial tables "
                        "only)")
    g.add_argument("--projector", choices=PROJECTOR_KINDS, default="matrix-free",
                   help="projector implementation: matrix-free (default; 1-D row kernels when the "
                        "rows of a horizontal-only light field do not couple), matrix-free-2d "
                        "(always the 2-D kernels), explicit (sparse matrix, small problems)")
    g.add_argument("--refraction", choices=("auto", "exact", "paraxial"), default="auto",
                   help="ray model of a refracting stack: exact (Snell's law per ray; about "
                        f"{EXACT_COST['perspective']:g}× an air iteration for perspective, "
                        f"{EXACT_COST['oblique']:g}× for oblique light fields), paraxial (each "
                        "slab an air gap of d/n; as fast as air), or auto (default: exact where "
                        "its difference to paraxial would show in what the solve reaches, "
                        "measured by a short probe; see README)")
    g.add_argument("--print-model", choices=("auto", "on", "off"),
                   help="solve with the as-printed model itself (on: nearest weights on the "
                        "printed squares, --view-samples² rays per view pixel averaged, exact "
                        "refraction; ~2K² passes per iteration), with the model of --interp/"
                        "--ray-samples/--refraction (off), or let a short probe decide where its "
                        "difference would show (auto, the default unless --interp or "
                        "--ray-samples is given)")
    g.add_argument("--ray-samples", type=positive_int, metavar="K",
                   help="solve with K×K rays per view pixel whose transmittances are averaged, as "
                        "a camera pixel averages them (default 1: one ray through the pixel "
                        "centre); with --interp nearest --refraction exact and K = --view-samples "
                        "the solver's model is the as-printed model itself (--print-model on); "
                        "costs ~2K² passes per iteration")
    g.add_argument("--view-samples", type=positive_int, default=DEFAULT_VIEW_SAMPLES, metavar="K",
                   help="rays per view pixel and axis of the as-printed simulation that the views, "
                        "error maps and psnr_as_printed_db come from (default "
                        f"{DEFAULT_VIEW_SAMPLES}: {DEFAULT_VIEW_SAMPLES}×{DEFAULT_VIEW_SAMPLES} "
                        "rays)")
    g.add_argument("--time-budget", type=finite_float, metavar="S", help="stop after S seconds")
    g.add_argument("--target-psnr", type=finite_float, metavar="DB", help="stop at this PSNR")


@dataclass(frozen=True)
class LoadedInput:
    """What :func:`open_input` found: the light field, its display and where things came from."""

    light_field: AnyLightField
    display: Display
    scene: str
    geometry_source: str
    options: dict
    notes: tuple[str, ...] = ()


def _geometry_from_spec(spec: GeometrySpec, hint: GeometryHint | None,
                        ) -> tuple[Geometry | None, str, str | None]:
    """Merge the format's geometry ``hint`` with the geometry options (which win).

    Returns ``(geometry or None, where it came from, what is missing or None)``.
    """
    values = dict(hint.values) if hint is not None else {}
    projection = spec.projection or values.get("projection")
    if spec.projection and values.get("projection") not in (None, spec.projection):
        values = {}  # another projection than the file's: none of its fields apply
    from_file: list[str] = []
    from_opts: list[str] = []

    def pick(key: str, option: str, cli):
        if cli is not None:
            from_opts.append(option)
            return list(cli) if isinstance(cli, tuple) else cli
        if values.get(key) is not None:
            from_file.append(key)
            return values[key]
        return None

    image_size = pick("image_size_mm", "--image-size", spec.image_size_mm)
    if projection is None:
        return None, "", "--projection {perspective,oblique} (and its parameters)"
    if projection == "perspective":
        if spec.fov_deg is not None:
            raise UsageError("--fov applies to oblique light fields; use --baseline for perspective")
        baseline = pick("baseline_mm", "--baseline", spec.baseline_mm)
        distance = pick("camera_distance_mm", "--camera-distance", spec.camera_distance_mm)
        positions = {} if spec.baseline_mm is not None else {
            k: values[k] for k in ("camera_y_mm", "camera_x_mm") if values.get(k) is not None}
        missing = [o for o, v in (("--baseline MM [MM]", baseline),
                                  ("--camera-distance MM", distance)) if v is None]
        d = {"projection": "perspective", "baseline_mm": baseline,
             "camera_distance_mm": distance, "image_size_mm": image_size, **positions}
    else:
        if spec.baseline_mm is not None or spec.camera_distance_mm is not None:
            raise UsageError("--baseline/--camera-distance apply to perspective light fields; "
                            "use --fov")
        fov = pick("fov_deg", "--fov", spec.fov_deg)
        angles = {} if spec.fov_deg is not None else {
            k: values[k] for k in ("angle_y_deg", "angle_x_deg") if values.get(k) is not None}
        missing = ["--fov DEG [DEG]"] if fov is None else []
        d = {"projection": "oblique", "fov_deg": fov, "image_size_mm": image_size, **angles}
    parts = []
    if from_file and hint is not None:
        parts.append(hint.source)
    if from_opts or (spec.projection and not from_file):
        parts.append("options" + (f" ({', '.join(from_opts)})" if from_opts else ""))
    source = " + ".join(parts) or "options"
    if missing:
        known = f" ({hint.source} gives the rest)" if from_file and hint is not None else ""
        return None, source, f"{projection} light fields need {' and '.join(missing)}{known}"
    try:
        return geometry_from_dict(d), source, None
    except ValueError as exc:
        raise UsageError(f"geometry: {exc}") from None


def input_options(spec: InputSpec) -> dict:
    """The input options as JSON-ready values (stored in result.json to reload the input)."""
    ang = spec.angular

    def fmt(r: AxisRange) -> str:
        return f"{'' if r.start is None else r.start}:{r.step}:{'' if r.stop is None else r.stop}"

    return {
        "format": spec.format, "grid": list(spec.grid) if spec.grid else None,
        "linear": spec.linear, "invert_u": spec.invert_u,
        "invert_v": spec.invert_v, "transpose": spec.transpose_grid,
        "angular": [fmt(ang[0]), fmt(ang[-1])] if ang else None,
        "crop": [*spec.crop[0], *spec.crop[1]] if spec.crop else None,
        "downsample": int(spec.downsample),
        "quilt": list(spec.quilt) if spec.quilt else None, "aspect": spec.aspect,
        "looking_glass": spec.looking_glass, "exposure_ev": spec.exposure_ev,
    }


def open_lazy(source: str, options: dict) -> LazyLightField:
    """Open ``source`` with stored :func:`input_options` and apply the selection."""
    lazy = open_light_field(source, tuple(options["grid"]) if options.get("grid") else None,
                            options.get("linear", False), invert_u=options.get("invert_u", False),
                            invert_v=options.get("invert_v", False),
                            transpose=options.get("transpose", False),
                            format=options.get("format", "auto"),
                            quilt_layout=tuple(options["quilt"]) if options.get("quilt") else None,
                            quilt_aspect=options.get("aspect"),
                            looking_glass=options.get("looking_glass"))
    ang = options.get("angular")
    u, v = (AxisRange.parse(ang[0]), AxisRange.parse(ang[1])) if ang else (None, None)
    crop = tuple(options["crop"]) if options.get("crop") else None
    lazy = lazy.select(u, v, crop, options.get("downsample", 1))
    return lazy.with_exposure(options["exposure_ev"]) if options.get("exposure_ev") else lazy


def open_input_lazy(spec: InputSpec, resolution: tuple[int, int] | None = None,
                    ) -> tuple[LazyLightField, dict, SampleScene | None]:
    """Open the input lazily with its selection; ``(lazy, options, sample scene or None)``.

    ``resolution`` is the image size a built-in scene is rendered at (default 128 × 128).
    """
    options = input_options(spec)
    if spec.is_sample:
        name = spec.source[len(SAMPLE_PREFIX):]
        views = spec.grid or (7, 7)
        try:
            scene = sample_scene(name, views, resolution or (128, 128))
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        lf = scene.light_field
        lazy = LazyLightField(ArraySource(lf.data, spec.source), name=spec.source, format="sample",
                              hint=GeometryHint(lf.geometry.to_dict(), "built-in scene"))
        options = {**options, "grid": None}
    else:
        scene = None
        lazy = open_light_field(spec.source, spec.grid, spec.linear, invert_u=spec.invert_u,
                                invert_v=spec.invert_v, transpose=spec.transpose_grid,
                                format=spec.format, quilt_layout=spec.quilt,
                                quilt_aspect=spec.aspect, looking_glass=spec.looking_glass)
    ang = spec.angular
    crop = (*spec.crop[0], *spec.crop[1]) if spec.crop else None
    lazy = lazy.select(ang[0] if ang else None, ang[-1] if ang else None, crop, spec.downsample)
    if spec.exposure_ev:
        lazy = lazy.with_exposure(spec.exposure_ev)
    return lazy, options, scene


def resolve_geometry(spec: GeometrySpec, lazy: LazyLightField,
                     ) -> tuple[Geometry | None, str, str | None]:
    """Geometry of the selection from the format and the options (see _geometry_from_spec)."""
    full, source, missing = _geometry_from_spec(spec, lazy.hint)
    if full is None:
        return None, source, missing
    try:
        return lazy.geometry(full), source, None
    except ValueError as exc:
        raise UserError(f"{lazy.name}: {exc}") from None


def load_printer(spec: PrinterSpec) -> PrinterProfile | None:
    """The printer profile of ``spec`` (``--printer``), or ``None``."""
    if spec.profile is None:
        return None
    return load_profile(spec.profile)


def stack_from_spec(spec: StackSpec, layers: int, thickness: float, *,
                    given_layers: int | None = None,
                    given_thickness: float | None = None) -> Stack | None:
    """The display's :class:`Stack` from ``--stack`` or ``--spacer-mm``/``--spacer-index``.

    ``None`` when none of them is given (air, as before). ``--spacer-index`` alone keeps the
    gaps of ``thickness``; ``--spacer-mm`` sets them (and conflicts with a different
    ``--thickness``, ``given_thickness``). ``--stack`` must agree with ``--layers``
    (``given_layers``) and ``--thickness`` where they are given.
    """
    spacer_mm = spec.spacer_mm
    path = spec.file
    try:
        if path is not None:
            stack = load_stack(path)
            if given_layers is not None and given_layers != stack.layers:
                raise UserError(f"--layers {given_layers} but the stack file {path} holds "
                                f"{stack.layers} layers ({len(stack.gaps)} gaps)")
            if given_thickness is not None and stack.layers > 1 and abs(
                    given_thickness - stack.thickness_mm) > 1e-9:
                raise UserError(f"--thickness {given_thickness:g} but the stack file's gaps "
                                f"add up to {stack.thickness_mm:g} mm")
            return stack
        if not spec.given:
            return None
        if layers < 2:
            raise UsageError("--spacer-mm/--spacer-index need at least 2 layers")
        if spacer_mm is None:
            spacer_mm = thickness / (layers - 1)
        elif given_thickness is not None and abs(
                given_thickness - spacer_mm * (layers - 1)) > 1e-9:
            raise UsageError(f"--thickness {given_thickness:g} conflicts with --spacer-mm "
                            f"{spacer_mm:g} × {layers - 1} gaps = {spacer_mm * (layers - 1):g} mm")
        return Stack.uniform(layers, spacer_mm,
                             spec.spacer_index if spec.spacer_index is not None else "air")
    except ValueError as exc:  # the stack file's content, else the options' values
        raise (UserError if path is not None else UsageError)(str(exc)) from None


def open_input(spec: InputSpec, display_spec: DisplaySpec,
               printer: PrinterProfile | None = None, *,
               stream_over: int | None = None) -> LoadedInput:
    """Load the input (with selection), resolve its geometry and build the display.

    ``stream_over``: a light field stored in files whose float32 size exceeds this many bytes
    is not loaded but streamed (:class:`optimize.streamed.StreamedLightField`: read a window
    or a view at a time, never whole); ``None``: always loaded.

    With a ``printer`` profile the layer resolution defaults to the light field's sampling of
    the layer plane (:func:`optimize.plan.matched_resolution`, at most the printer's pixels:
    the PDF prints each layer pixel as a square of printer pixels) and ``--resolution native``
    gives the printer's pixels over the layer size; the minimum transmission defaults to what
    one printed layer reaches.
    """
    from optimize.plan import matched_resolution  # (the planner loads numba: not for --help)

    ds = display_spec
    native = ds.resolution == NATIVE_RESOLUTION
    if native and printer is None:
        raise UsageError("--resolution native is the printer's pixels over the layer size: "
                         "give --printer PROFILE, or the resolution in pixels")
    res = None if isinstance(ds.resolution, str) else ds.resolution
    lazy, options, scene = open_input_lazy(spec, res)
    if scene is not None and spec.geometry.given:
        raise UsageError("a sample scene's geometry is fixed; geometry options do not apply to it")
    geometry, geo_source, missing = resolve_geometry(spec.geometry, lazy)
    if geometry is None:
        raise UsageError(f"{lazy.name}: {missing}")
    notes: list[str] = [f"{lazy.name}: {w}" for w in lazy.warnings]
    size_from_file = spec.geometry.image_size_mm is None and geometry.image_size_mm is not None
    layer_size = ds.layer_size_mm
    if (size_from_file and layer_size is not None and scene is None
            and geometry.image_size_mm is not None):
        k = layer_size[1] / geometry.image_size_mm[1]
        if abs(k - 1) > 1e-9:
            geometry = scale_geometry(geometry, k)
            geo_source += f", scaled ×{k:.4g} to the layer width"
            notes.append(f"geometry scaled ×{k:.4g} so its image plane matches --layer-size "
                         "(ray angles kept; give --image-size to place the image plane yourself)")
    lf: AnyLightField
    if stream_over is not None and lazy.nbytes > stream_over and scene is None:
        lf = StreamedLightField(lazy, geometry)  # geometry is the selection's
        notes.append(f"the light field takes {lazy.nbytes / 2**20:,.0f} MB as float32, over "
                     f"{stream_over / 2**20:,.0f} MB: read from {lazy.name} a window at a time "
                     "(tiles) and a view at a time (outputs), never whole")
    else:
        lf = LightField(lazy.read_window(), geometry, name=lazy.name)  # the selection's geometry
    s, t = lf.resolution
    base = scene.display if scene else None
    size = layer_size or geometry.image_size_mm or (
        (base.height_mm * s / scene.light_field.resolution[0],
         base.width_mm * t / scene.light_field.resolution[1]) if base and scene else None)
    if size is None:
        raise UsageError("give the physical size: --layer-size MM [MM] or --image-size MM [MM]")
    if native and printer is not None:
        rows, cols = printer.native_pixels(size)
        notes.append(f"layers {rows}×{cols} px: the printer's pixels ({printer.dpi:g} dpi) over "
                     f"{size[0]:g} × {size[1]:g} mm (--resolution native)")
    elif res:
        rows, cols = int(res[0]), int(res[1])
    elif printer is not None:
        printer_px = printer.native_pixels(size)
        matched = matched_resolution(geometry, (size[0], size[1]), (s, t))
        rows, cols = printer.aligned_resolution(size, matched)
        if (rows, cols) == printer_px:
            notes.append(f"layers {rows}×{cols} px: the printer's pixels ({printer.dpi:g} dpi), "
                         f"no finer than twice the {s}×{t} px light field's sampling")
        else:
            printed = printer.printed_pixels(size, (rows, cols))
            notes.append(f"layers {rows}×{cols} px: at least twice the {s}×{t} px light field's "
                         f"sampling of the layer plane, each layer pixel {printed[0] // rows}×"
                         f"{printed[1] // cols} of the printer's pixels ({printer.dpi:g} dpi): "
                         f"the PDF prints {printed[0]}×{printed[1]} px and the model spreads the "
                         "ink there (--resolution native solves at the printer's pixels)")
    else:
        rows, cols = s, t
    default_t_min = printer.layer_min_transmission if printer is not None else (
        base.min_transmission if base else 0.01)
    layers = ds.layers if ds.layers is not None else (base.layers if base else 5)
    thickness = ds.thickness_mm if ds.thickness_mm is not None else (
        base.thickness_mm if base else 12.0)
    stack = stack_from_spec(ds.stack, layers, thickness, given_layers=ds.layers,
                            given_thickness=ds.thickness_mm)
    image_plane = ds.image_plane_mm
    if stack is None and base is not None and base.stack is not None:
        # a built-in scene rendered through its own stack: the stack and the light field's
        # image plane belong to the scene
        if layers != base.layers:
            raise UsageError(f"{spec.source} is rendered through a {base.layers}-layer stack; "
                            f"--layers {layers} needs a stack of its own (--spacer-mm/--stack)")
        stack = base.stack
        if image_plane is None:
            image_plane = base.image_plane_mm
    if stack is not None:
        layers, thickness = stack.layers, stack.thickness_mm if stack.layers > 1 else thickness
    try:
        display = Display(
            layers=layers,
            rows=rows, cols=cols, height_mm=size[0], width_mm=size[1],
            thickness_mm=thickness,
            min_transmission=ds.min_transmission if ds.min_transmission is not None
            else default_t_min,
            image_plane_mm=image_plane,
            stack=stack,
        )
    except ValueError as exc:  # the display's values come from the options
        raise UsageError(str(exc)) from None
    return LoadedInput(lf, display, spec.source if scene else lf.name, geo_source, options,
                       tuple(notes))


def load_input(spec: InputSpec, display_spec: DisplaySpec,
               printer: PrinterProfile | None = None) -> tuple[LightField, Display, str]:
    """Load the input and build the display; returns ``(lf, display, scene name)``."""
    loaded = open_input(spec, display_spec, printer)
    if not isinstance(loaded.light_field, LightField):  # open_input streams only when asked
        raise TypeError("load_input: the light field was not loaded")
    return loaded.light_field, loaded.display, loaded.scene
