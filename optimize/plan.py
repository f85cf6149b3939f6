"""The plan of a solve: what the scene needs, what is left out, and why.

:func:`make_plan` looks at the light field and the display before anything is solved and
decides, each with a reason: which views to drop (their rays miss the display), whether one
channel suffices (a grey scene), whether the problem is 1-D (one angular axis of size 1 and
rows that do not couple), which layer pixels no ray reaches (left transparent), whether to
tile (memory budget) and with which tiles, and the baseline scale the caller chose. It also
estimates the peak memory and the run time. The plan is data (:meth:`Plan.to_dict`); the
application prints it and writes ``plan.json``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from optimize.as_printed import DEFAULT_VIEW_SAMPLES, PrintModel, sample_geometries
from optimize.choices import PRINT_MODEL_CHOICES
from optimize.costs import (
    EXACT_COST,
    EXPLICIT_TIME_FACTOR,
    ONE_D_TIME_FACTOR,
    RAY_SAMPLES_PASS_FACTOR,
    SECONDS_PER_CROSSING,
)
from optimize.display import Display
from optimize.lightfield import Geometry, PerspectiveGeometry, image_plane_size, select_views
from optimize.memory import available_memory, require_memory
from optimize.model_choice import (
    ModelEffects,
    choose_print_model,
    choose_refraction,
    measure_model_effects,
)
from optimize.projectors import REFRACTION_MODELS, layout_column_sums
from optimize.projectors.rowwise import decoupled_rows, transposed_layout
from optimize.rays import RayLayout, ray_layout
from optimize.refraction import paraxial_error
from optimize.tiling import TileGrid, tile_problem
from optimize.windows import WindowReader

log = logging.getLogger(__name__)

#: Light field bytes per 1-D band when a 1-D problem must be split for memory.
BAND_BYTES = 4 * 2**20
#: Light field bytes per band read to test greyness (:func:`is_grey`).
GREY_BAND_BYTES = 16 * 2**20
#: What a process streaming its light field takes after the plan beside what it holds when
#: planning: the kernels it loads, the report (its plots, and the parallax animations of up to
#: 32 frames of 512² px: ~4× the frames while encoding) and the pages the allocator keeps;
#: 150–190 MB measured (bench/bench_bigdata.py, tests/app/test_bigdata.py), counted as resident
#: in a streamed plan.
STREAMED_RUNTIME_BYTES = 192 * 2**20
#: Image rows and columns sampled (edges included) for the paraxial refraction error.
PARAXIAL_SAMPLE = 33


def solve_bytes(views: tuple[int, int], resolution: tuple[int, int], channels: int,
                layer_shape: tuple[int, int, int], chunks: int = 8) -> int:
    """Estimated peak bytes of one untiled solve: light field, log target, row sums, layer arrays.

    Layer arrays: absorbance, previous iterate, step, back projection, change, transmittance,
    column sums and ``chunks`` accumulators (float32).
    """
    rays = views[0] * views[1] * resolution[0] * resolution[1]
    layer = int(np.prod(layer_shape)) * channels * 4
    return 2 * rays * channels * 4 + rays * 4 + (7 + chunks) * layer


#: Bytes the streamed output stage (:mod:`layered3d.streamed_views`) holds per value of each
#: view it renders at a time: the as-printed sum (float64) and the rendered view, the solver
#: model's view, the input view and the 8-bit images (comparisons run band by band), and
#: the PNG encoders: 31 bytes measured (bench/bench_bigdata.py, 9 views of 512² at a time).
OUTPUT_BYTES_PER_VALUE = 32


def output_stage_bytes(views_at_once: int, resolution: tuple[int, int], channels: int,
                       layer_shape: tuple[int, int, int]) -> int:
    """Peak bytes of the streamed output stage beside the process: the layers' absorbance,
    masks and printed absorbance (float32, all ``channels``) while the printed layers are
    made, then the absorbance and the printed layers beside ``views_at_once`` views being
    rendered (:data:`OUTPUT_BYTES_PER_VALUE` per value)."""
    layers = int(np.prod(layer_shape)) * channels * 4
    view = resolution[0] * resolution[1] * channels
    return max(3 * layers, 2 * layers + views_at_once * view * OUTPUT_BYTES_PER_VALUE)


def output_views(free: int, views: tuple[int, int], resolution: tuple[int, int], channels: int,
                 layer_shape: tuple[int, int, int]) -> int:
    """The most views of a view row (1 … ``V``) the streamed output stage may render at a
    time within ``free`` bytes (at least 1, whatever ``free`` is)."""
    spare = free - 2 * int(np.prod(layer_shape)) * channels * 4
    view = resolution[0] * resolution[1] * channels * OUTPUT_BYTES_PER_VALUE
    return int(max(1, min(views[1], spare // max(1, view))))


#: Thinnest gap between layers that a stack of printed transparencies can hold (mm): a
#: transparency sheet is ~0.1 mm thick.
MIN_LAYER_GAP_MM = 0.1


def view_spread(geometry: Geometry, views: tuple[int, int]) -> tuple[float, float]:
    """Spread of the view coordinates along y and x: camera positions (mm, perspective) or
    view tangents (oblique); ``(0, 0)``: every view sees along the same ray bundle."""
    if isinstance(geometry, PerspectiveGeometry):
        cy, cx = geometry.positions(*views)
    else:
        cy, cx = geometry.tangents(*views)
    return float(np.ptp(cy)), float(np.ptp(cx))


def has_parallax(geometry: Geometry, views: tuple[int, int]) -> bool:
    """``True`` if the views differ in direction or position (two views or more, apart)."""
    return any(v > 0 for v in view_spread(geometry, views))


#: Layers more than this many times finer (per axis) than the light field's sampling of the
#: layer plane get a warning with a suggested resolution (:func:`matched_resolution`).
FINE_LAYERS = 4.0
#: Layer pixels per light field sample of the layer plane (per axis) of
#: :func:`matched_resolution`: the resolution the warning suggests, and a printer solve's
#: default.
MATCHED_SAMPLING = 2


def matched_resolution(geometry: Geometry, size_mm: tuple[float, float],
                       resolution: tuple[int, int]) -> tuple[int, int]:
    """The layer resolution matched to the light field's sampling: :data:`MATCHED_SAMPLING`
    layer pixels per light field pixel of the image plane, over layers of ``size_mm``
    (height, width) — ``resolution`` is the light field's ``(S, T)``."""
    img_h, img_w = image_plane_size(geometry, size_mm[0], size_mm[1])
    return (max(1, math.ceil(MATCHED_SAMPLING * resolution[0] * size_mm[0] / img_h - 1e-9)),
            max(1, math.ceil(MATCHED_SAMPLING * resolution[1] * size_mm[1] / img_w - 1e-9)))


def fine_layers_warning(geometry: Geometry, display: Display,
                        resolution: tuple[int, int]) -> str | None:
    """A warning when the layers sample the plane far more finely than the light field does
    (e.g. a printer's 600 dpi for a 128² light field): most layer pixels then lie between
    rays, the solve costs the square of the ratio more, and the printed mask gains nothing;
    ``None`` otherwise. The suggestion is :func:`matched_resolution`."""
    img_h, img_w = image_plane_size(geometry, display.height_mm, display.width_mm)
    ratio_y = (img_h / resolution[0]) / (display.height_mm / display.rows)
    ratio_x = (img_w / resolution[1]) / (display.width_mm / display.cols)
    ratio = max(ratio_y, ratio_x)
    if ratio <= FINE_LAYERS:
        return None
    rows, cols = matched_resolution(geometry, (display.height_mm, display.width_mm), resolution)
    return (f"layers of {display.rows}×{display.cols} px sample the plane {ratio:.0f}× finer "
            f"than the {resolution[0]}×{resolution[1]} px light field: most layer pixels lie "
            f"between rays and the solve costs up to ~{ratio ** 2:.0f}× more for detail the "
            f"light field does not sample; --resolution {rows} {cols} (twice the light "
            "field's sampling) solves in a fraction of the time, and the PDF still prints each "
            "mask at its size at the printer's resolution")


def degenerate_warnings(geometry: Geometry, display: Display, views: tuple[int, int],
                        resolution: tuple[int, int] | None = None) -> list[str]:
    """Plain warnings for settings a display can take but that defeat its purpose: no
    parallax (one view, zero baseline or field of view), layers too close to be built, and
    layers far finer than the light field (with ``resolution``, :func:`fine_layers_warning`)."""
    warnings = []
    fine = fine_layers_warning(geometry, display, resolution) if resolution else None
    if fine is not None:
        warnings.append(fine)
    n_views = views[0] * views[1]
    unit = "baseline" if isinstance(geometry, PerspectiveGeometry) else "field of view"
    if n_views == 1:
        warnings.append("no parallax: a single view; the layers reproduce one image, which "
                        "one printed mask shows as well (give several views for 3D)")
    elif not has_parallax(geometry, views):
        warnings.append(f"no parallax: the {unit} is zero, so all {n_views} views are the same "
                        f"rays; the display shows one flat image (set a non-zero {unit})")
    if display.layers > 1:
        gap = float(np.min(np.diff(np.sort(display.resolved_depths_mm))))
        if gap < MIN_LAYER_GAP_MM:
            warnings.append(f"layers {gap:.3g} mm apart ({display.layers} layers in "
                            f"{display.thickness_mm:g} mm): thinner than a transparency sheet "
                            f"(~{MIN_LAYER_GAP_MM:g} mm), so the stack cannot be built; use "
                            f"at most {int(display.thickness_mm / MIN_LAYER_GAP_MM) + 1} layers "
                            "or a thicker stack")
    return warnings


def image_plane_facts(display: Display) -> dict:
    """Where the light field's image plane lies and why (``plan.json`` → ``image_plane``)."""
    return {"z_mm": display.image_plane_mm, "coordinates": "air",
            "apparent_mid_plane_mm": display.apparent_mid_plane_mm,
            "default": display.image_plane_is_default,
            "reason": display.image_plane_description()}


@dataclass(frozen=True)
class Decision:
    """One decision of the plan: what (``name``), the choice, and why."""

    name: str
    choice: str
    reason: str

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {"name": self.name, "choice": self.choice, "reason": self.reason}


@dataclass
class Plan:
    """What will be solved and how; see the module docstring.

    Attributes
    ----------
    keep_view_rows, keep_view_cols
        Indices of the views kept (rows/columns of the grid whose rays reach the display).
    geometry
        Geometry of the kept views (baseline scaled if chosen).
    channels_solved
        1 for a grey scene, else the input's channels.
    one_d
        ``"rows"`` when image rows decouple (1-D parallax, solved by the 1-D row kernels of
        :mod:`optimize.projectors.rowwise`, in row bands only when memory forces it), else ``None``.
    grid
        Tiles, or ``None`` for an untiled solve.
    output_views
        Views of a view row the output stage renders and compares at a time, for a light field
        streamed from disk (:func:`output_views`); ``None``: a whole view row (in memory).
    refraction
        With a refracting stack: the model used (``"exact"`` or ``"paraxial"``), what was asked
        for, why, the optical layer depths and the paraxial error against the exact trace
        (:func:`optimize.refraction.paraxial_error`); else ``None``.
    """

    views: tuple[int, int]
    resolution: tuple[int, int]
    channels: int
    keep_view_rows: list[int]
    keep_view_cols: list[int]
    geometry: Geometry
    channels_solved: int
    one_d: str | None
    grid: TileGrid | None
    rays: int
    unknowns: int
    unreached_pixels: int
    estimated_peak_bytes: int
    estimated_seconds: float
    memory_budget_bytes: int
    baseline_scale: float
    decisions: list[Decision] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    refraction: dict | None = None
    image_plane: dict | None = None
    solver_model: dict = field(default_factory=dict)
    output_views: int | None = None

    def to_dict(self) -> dict:
        """JSON-ready form (``plan.json``)."""
        return {
            "views": list(self.views), "resolution": list(self.resolution), "channels": self.channels,
            "views_kept": [len(self.keep_view_rows), len(self.keep_view_cols)],
            "channels_solved": self.channels_solved, "one_d": self.one_d,
            "tiling": None if self.grid is None else self.grid.to_dict(),
            "rays": self.rays, "unknowns": self.unknowns, "unreached_pixels": self.unreached_pixels,
            "estimated_peak_mb": round(self.estimated_peak_bytes / 2**20, 1),
            "estimated_seconds": float(f"{self.estimated_seconds:.3g}"),
            "memory_budget_mb": round(self.memory_budget_bytes / 2**20, 1),
            "baseline_scale": self.baseline_scale, "geometry": self.geometry.to_dict(),
            "decisions": [d.to_dict() for d in self.decisions], "warnings": list(self.warnings),
            **({"image_plane": self.image_plane} if self.image_plane is not None else {}),
            **({"solver_model": self.solver_model} if self.solver_model else {}),
            **({"refraction": self.refraction} if self.refraction is not None else {}),
            **({"output_views": self.output_views} if self.output_views is not None else {}),
        }

    @property
    def print_model(self) -> bool:
        """``True`` where the solve uses the as-printed model itself (nearest weights, a bundle
        of rays per view pixel, exact refraction)."""
        return bool(self.solver_model.get("print_model", False))

    @property
    def refraction_model(self) -> str | None:
        """The ray model the solve uses with a refracting stack, ``None`` in air."""
        return None if self.refraction is None else self.refraction["model"]


def is_grey(reader: WindowReader, resolution: tuple[int, int], channels: int,
            tolerance: float = 1e-6, band_rows: int | None = None,
            views: tuple[int, int] = (1, 1)) -> bool:
    """``True`` if every channel equals the first (within ``tolerance``), read band by band:
    ``band_rows`` image rows of every view (default: as many as :data:`GREY_BAND_BYTES` of the
    ``views`` hold, at least 1)."""
    if channels == 1:
        return False
    s_count, t_count = resolution
    if band_rows is None:
        band_rows = max(1, GREY_BAND_BYTES // (views[0] * views[1] * t_count * channels * 4))
    for r0 in range(0, s_count, band_rows):
        w = reader(slice(r0, min(s_count, r0 + band_rows)), slice(0, t_count))
        if np.max(np.abs(w - w[..., :1])) > tolerance:
            return False
    return True


def view_hits(layout: RayLayout) -> tuple[np.ndarray, np.ndarray]:
    """Per view row and per view column: does any of its rays reach any layer (per axis)."""
    return np.asarray(layout.rows.hit.any(axis=(1, 2))), np.asarray(layout.cols.hit.any(axis=(1, 2)))


def _tile_bytes(layout: RayLayout, grid: TileGrid, channels: int) -> int:
    """Peak bytes of the largest tile of ``grid``: window read + gathered data + its solve."""
    worst = 0
    tiles = grid.tiles()
    for t in {tiles[0], tiles[len(tiles) // 2], tiles[-1]}:
        tp = tile_problem(layout, t)
        if tp is None:
            continue
        rs, cs = tp.window
        u, v = layout.views
        window = u * v * (rs.stop - rs.start) * (cs.stop - cs.start) * channels * 4
        shape = tp.layout.display
        worst = max(worst, window + solve_bytes(layout.views, tp.layout.resolution, channels,
                                                (shape.layers, shape.rows, shape.cols)))
    return worst


def _model_choices(geometry: Geometry, display: Display, views: tuple[int, int],
                   resolution: tuple[int, int], channels: int, reader: WindowReader,
                   keep_rows: list[int], keep_cols: list[int], decisions: list[Decision],
                   warnings: list[str], *, interpolation: str, refraction_model: str | None,
                   ray_samples: int, print_model: str, view_samples: int,
                   time_budget: float | None, iterations: int) -> tuple[dict | None, dict]:
    """The refraction model and the print model of the solve (appends their decisions):
    ``(refraction facts or None in air, solver model facts)``; both from one probe
    (:mod:`optimize.model_choice`) where a choice is automatic and the light field is in
    memory."""
    if print_model not in PRINT_MODEL_CHOICES:
        raise ValueError(f"print model must be one of {', '.join(PRINT_MODEL_CHOICES)}, "
                         f"got {print_model!r}")
    effects: ModelEffects | None = None
    wanted = (display.refracting and refraction_model is None) or print_model == "auto"
    if wanted and getattr(reader, "in_memory", False):
        data = np.asarray(reader.data)[np.ix_(keep_rows, keep_cols)]  # type: ignore[attr-defined]
        effects = measure_model_effects(
            geometry, display, views, resolution, data, interpolation,  # type: ignore[arg-type]
            print_model=PrintModel(view_samples) if print_model == "auto" else None)
    rays = views[0] * views[1] * resolution[0] * resolution[1]
    print_seconds = (rays * display.layers * SECONDS_PER_CROSSING[1 if channels == 1 else 3]
                     * view_samples**2 * RAY_SAMPLES_PASS_FACTOR
                     * (EXACT_COST[geometry.kind] if display.refracting else 1.0))
    use_print, why_print = choose_print_model(print_model, effects, view_samples, time_budget,
                                              print_seconds, interpolation, ray_samples)
    solver_model = {"print_model": use_print, "requested": print_model, "reason": why_print,
                    "interpolation": "nearest" if use_print else interpolation,
                    "ray_samples": view_samples if use_print else ray_samples}
    if effects is not None:
        solver_model["probe"] = effects.to_dict()
    label = (f"as printed (nearest, {view_samples}×{view_samples} rays per view pixel, exact "
             "refraction)" if use_print else
             f"{interpolation}, " + (f"{ray_samples}×{ray_samples} rays per view pixel"
                                     if ray_samples > 1 else "one ray per view pixel"))
    decisions.append(Decision("solver model", label, why_print))
    refraction = None
    if display.refracting:
        err = paraxial_error(geometry, display, views, resolution, sample=PARAXIAL_SAMPLE)
        if use_print:
            model, why = "exact", "the print model traces every ray exactly"
        else:
            model, why = choose_refraction(refraction_model, err, geometry.kind, effects,
                                           interpolation)
        refraction = {"model": model, "requested": refraction_model or "auto", "reason": why,
                      "optical_layer_z_mm": [float(z) for z in display.optical_layer_z],
                      "paraxial_error": err.to_dict()}
        label = ("exact Snell trace per ray" if model == "exact"
                 else "paraxial d/n model (separable tables)")
        decisions.append(Decision("refraction", label, why))
        if model == "paraxial" and err.max_px > 0.5:
            warnings.append(f"paraxial refraction error up to {err.max_px:.2g} layer px at "
                            f"{err.max_angle_deg:.0f}°: use --refraction exact, or expect blur")
    return refraction, solver_model


def make_plan(geometry: Geometry, display: Display, views: tuple[int, int],
              resolution: tuple[int, int], channels: int, reader: WindowReader, *,
              interpolation: str = "bilinear", iterations: int = 50,
              memory_budget: int | None = None, resident_bytes: int = 0, workers: int = 1,
              overlap: float = 0.5, tile_px: int | None = None, allow_tiling: bool = True,
              baseline_scale: float = 1.0, baseline_reason: str = "baseline as given",
              refraction_model: str | None = None, projector: str = "matrix-free",
              ray_samples: int = 1, print_model: str = "off",
              view_samples: int = DEFAULT_VIEW_SAMPLES, time_budget: float | None = None,
              column_spread: Callable[[np.ndarray], np.ndarray] | None = None,
              streamed: bool = False) -> Plan:
    """Decide how to solve; see the module docstring.

    Parameters
    ----------
    geometry, display, views, resolution, channels
        The light field (after any baseline scaling the caller chose) and the display.
    reader
        Window reader of the light field (:mod:`optimize.windows`), used to test greyness.
    interpolation, iterations
        Of the solve (for the ray tables and the time estimate).
    memory_budget
        Bytes the solve may use (default: half of the available memory).
    resident_bytes
        Bytes of input already held in memory (an in-memory light field), outside the budget's
        free part.
    workers
        Tiles solved at once (each holds its own tile).
    overlap
        Tile overlap as a fraction of the tile size, in [0, 1).
    tile_px
        Force tiles of this size (pixels, square); ``None``: tile only if over budget.
    allow_tiling
        ``False`` where the model cannot be tiled (the plan says why when it would be needed).
    baseline_scale, baseline_reason
        The baseline decision, made by the caller (:func:`optimize.depth.suggest_baseline`).
    refraction_model
        Ray model of a refracting stack asked for: ``"exact"``, ``"paraxial"``, or ``None``
        (auto: :func:`choose_refraction`). Tiled solves use the paraxial tables.
    projector
        The projector kind of the solve (:data:`optimize.projectors.PROJECTOR_KINDS`): the 1-D
        row kernels run only for ``"matrix-free"`` and the separable ray models.
    ray_samples
        ``K``: rays per view pixel and axis of the solve (:mod:`optimize.supersample`); ``K > 1``
        costs ``K²`` rays, passes that are not fused, and is not tiled.
    print_model
        ``"on"``: solve with the as-printed model itself (``nearest`` weights, ``view_samples²``
        rays per view pixel, exact refraction); ``"off"``: with the model of the arguments
        above; ``"auto"``: the probe decides (:func:`optimize.model_choice.choose_print_model`).
    view_samples
        ``K`` of the as-printed model.
    column_spread
        ``Kᵀ`` of a printer's ink spread on ``(N, H, W)`` column sums, where the solve's model
        is ``P K`` (:func:`decide_unreached`).
    time_budget
        The solve's time budget (s), if any: ``auto`` keeps the one-ray model where the print
        model could not run :data:`optimize.model_choice.PRINT_MODEL_MIN_ITERATIONS` iterations.
    streamed
        The light field is read from disk window by window (:mod:`optimize.streamed`), never
        whole: ``resident_bytes`` is then what the process holds already (interpreter,
        libraries) and :data:`STREAMED_RUNTIME_BYTES` are added for what it loads later;
        the tiles leave room for the blended layers the parent accumulates, and
        the output stage renders :attr:`Plan.output_views` views at a time to stay within the
        budget too.
    """
    if refraction_model not in (None, "auto", *REFRACTION_MODELS):
        raise ValueError(f"refraction must be auto, {' or '.join(REFRACTION_MODELS)}, "
                         f"got {refraction_model!r}")
    if refraction_model == "auto":
        refraction_model = None
    if not 0 <= overlap < 1:
        raise ValueError(f"tile overlap must lie in [0, 1), got {overlap!r}")
    budget = int(memory_budget if memory_budget is not None else available_memory() // 2)
    if budget <= 0:
        raise ValueError(f"memory budget must be > 0 bytes, got {budget}")
    if streamed:
        resident_bytes += STREAMED_RUNTIME_BYTES
    # the planner itself holds whole-layer arrays (column sums in float64, a few passes of
    # the model choice in float32), tiled or not: checked before any is allocated
    require_memory(4 * 8 * display.unknowns * channels,
                   f"planning {display.layers} layers of {display.rows}×{display.cols} px",
                   "choose a lower --resolution")
    decisions: list[Decision] = []
    warnings: list[str] = degenerate_warnings(geometry, display, views, resolution)

    kept = decide_views(geometry, display, views, resolution, interpolation)
    decisions.append(kept.decision)
    warnings += kept.warnings
    geometry, layout, keep_rows, keep_cols = kept.geometry, kept.layout, kept.rows, kept.cols
    kept_views = (len(keep_rows), len(keep_cols))
    image_plane = image_plane_facts(display)
    decisions.append(Decision("image plane", f"z = {display.image_plane_mm:+.4g} mm (air coordinates)",
                              display.image_plane_reason()))
    refraction, solver_model = _model_choices(
        geometry, display, kept_views, resolution, channels, reader, keep_rows, keep_cols,
        decisions, warnings, interpolation=interpolation, refraction_model=refraction_model,
        ray_samples=ray_samples, print_model=print_model, view_samples=view_samples,
        time_budget=time_budget, iterations=iterations)
    if solver_model["print_model"]:
        interpolation, ray_samples, allow_tiling = "nearest", view_samples, False
        layout = ray_layout(geometry, display, kept_views, resolution, "nearest")

    solved_c, decision = decide_channels(reader, resolution, channels, views)
    decisions.append(decision)
    exact = refraction is not None and refraction["model"] == "exact"
    parallax = decide_parallax(layout, kept_views, projector, exact)
    decisions.append(parallax.decision)
    one_d, row_kernels = parallax.one_d, parallax.row_kernels
    unreached, decision = decide_unreached(layout, geometry, display, kept_views, resolution,
                                           view_samples if solver_model["print_model"] else None,
                                           column_spread)
    decisions.append(decision)

    tiling = decide_tiling(layout, display, kept_views, resolution, solved_c, one_d=one_d,
                           row_kernels=row_kernels, allow_tiling=allow_tiling, budget=budget,
                           resident_bytes=resident_bytes, workers=workers, overlap=overlap,
                           tile_px=tile_px, held_bytes=(display.unknowns * solved_c * 4 +
                                                        display.rows * display.cols * 4
                                                        if streamed else 0))
    decisions.append(tiling.decision)
    warnings += tiling.warnings
    grid, peak, crossings = tiling.grid, tiling.peak, tiling.crossings
    out_views = None
    if streamed:
        layer_shape = (display.layers, display.rows, display.cols)
        out_views = output_views(budget - resident_bytes, kept_views, resolution, channels,
                                 layer_shape)
        out_bytes = output_stage_bytes(out_views, resolution, channels, layer_shape)
        peak = max(peak, resident_bytes + out_bytes)
        decisions.append(Decision(
            "output stage", f"{out_views} view(s) at a time, read from the file",
            f"the light field is read from disk: simulated views, error maps and PSNR come "
            f"{out_views} view(s) at a time (~{out_bytes / 2**20:.0f} MB with the layers, beside "
            f"the ~{resident_bytes / 2**20:.0f} MB of the process itself)"))
        if resident_bytes + out_bytes > budget:
            warnings.append(f"the output stage needs ~{out_bytes / 2**20:.0f} MB for the layers "
                            f"and one view, over the {(budget - resident_bytes) / 2**20:.0f} MB "
                            "free of the memory budget")
    rays = kept_views[0] * kept_views[1] * resolution[0] * resolution[1]
    if refraction is not None and refraction["model"] == "exact" and grid is not None:
        refraction["model"] = "paraxial"
        refraction["reason"] += "; but the solve is tiled and tiles use the separable tables"
        decisions.append(Decision("refraction", "paraxial d/n model in the tiles",
                                  "the exact kernels are not tiled: the tiles solve with the "
                                  "paraxial tables (the simulated views use the exact trace)"))
        warnings.append("tiled solve: refraction modelled paraxially "
                        f"(error up to {refraction['paraxial_error']['max_px']:.2g} layer px)")
    decisions.append(Decision("baseline", "scaled by " + f"{baseline_scale:.3g}"
                              if baseline_scale != 1.0 else "not scaled", baseline_reason))
    exact = refraction is not None and refraction["model"] == "exact"
    seconds, extra_bytes = estimate_time(
        crossings, iterations, solved_c, workers, exact_kind=geometry.kind if exact else None,
        ray_samples=ray_samples, row_kernels=one_d == "rows" and row_kernels,
        explicit=projector == "explicit",
        fine_bytes=kept_views[0] * kept_views[1] * resolution[0] * resolution[1] * solved_c * 4)
    peak += extra_bytes
    log.info("plan: %d rays, estimated peak %.0f MB of a %.0f MB budget, ~%.1f s",
             rays, peak / 2**20, budget / 2**20, seconds)
    for d in decisions:
        log.info("plan: %s: %s (%s)", d.name, d.choice, d.reason)
    return Plan(views, resolution, channels, keep_rows, keep_cols, geometry, solved_c, one_d, grid,
                rays, display.unknowns * solved_c, unreached, int(peak), float(seconds), budget,
                float(baseline_scale), decisions, warnings, refraction, image_plane, solver_model,
                out_views)


@dataclass(frozen=True)
class ViewChoice:
    """:func:`decide_views`: the views kept (rows and columns of the grid), the geometry and
    ray layout of those views, the decision and any warning."""

    rows: list[int]
    cols: list[int]
    geometry: Geometry
    layout: RayLayout
    decision: Decision
    warnings: list[str]


def decide_views(geometry: Geometry, display: Display, views: tuple[int, int],
                 resolution: tuple[int, int], interpolation: str) -> ViewChoice:
    """Drop the view rows and columns whose rays miss every layer; ``ValueError`` if none
    reaches the display."""
    layout = ray_layout(geometry, display, views, resolution, interpolation)  # type: ignore[arg-type]
    row_hit, col_hit = view_hits(layout)
    keep_rows = [int(i) for i in np.flatnonzero(row_hit)]
    keep_cols = [int(j) for j in np.flatnonzero(col_hit)]
    if not keep_rows or not keep_cols:
        raise ValueError("no view's rays reach the display: check the geometry (camera distance, "
                         "baseline or field of view) against the layer size")
    dropped = (views[0] - len(keep_rows), views[1] - len(keep_cols))
    if not any(dropped):
        return ViewChoice(keep_rows, keep_cols, geometry, layout,
                          Decision("views", "all kept", "every view row and column reaches the display"),
                          [])
    msg = (f"{dropped[0]} view row(s) {sorted(set(range(views[0])) - set(keep_rows))} and "
           f"{dropped[1]} view column(s) {sorted(set(range(views[1])) - set(keep_cols))} "
           f"have no ray that reaches a layer: dropped")
    geometry = select_views(geometry, keep_rows, keep_cols, views)
    layout = ray_layout(geometry, display, (len(keep_rows), len(keep_cols)), resolution,
                        interpolation)  # type: ignore[arg-type]
    return ViewChoice(keep_rows, keep_cols, geometry, layout,
                      Decision("views", f"dropped {dropped[0]} row(s), {dropped[1]} column(s)", msg),
                      [msg])


def decide_channels(reader: WindowReader, resolution: tuple[int, int],
                    channels: int, views: tuple[int, int] = (1, 1)) -> tuple[int, Decision]:
    """Channels to solve: one where every channel of the scene is equal (grey)."""
    if is_grey(reader, resolution, channels, views=views):
        return 1, Decision("channels", "1 of 3 solved",
                           "grey scene: all channels are equal, so one solve serves all three")
    return channels, Decision("channels", f"{channels} solved",
                              "single-channel input" if channels == 1 else "channels differ")


@dataclass(frozen=True)
class ParallaxChoice:
    """:func:`decide_parallax`: ``one_d`` (``"rows"`` where the rows decouple), whether the
    1-D row kernels run, and the decision."""

    one_d: str | None
    row_kernels: bool
    decision: Decision


def decide_parallax(layout: RayLayout, kept_views: tuple[int, int], projector: str,
                    exact: bool) -> ParallaxChoice:
    """1-D or 2-D: whether every image row reads one layer row (rows do not couple)."""
    row_kernels = projector == "matrix-free" and not exact
    if decoupled_rows(layout) is not None:
        solver_of_rows = ("row kernels: every image row solved on its own layer row" if row_kernels
                          else "rows decouple, but the " + ("exact ray model" if exact else
                                                           f"{projector} projector")
                          + " does not use the 1-D row kernels")
        return ParallaxChoice("rows", row_kernels, Decision(
            "parallax", f"1-D ({solver_of_rows})",
            "one view row and every image row reads one layer row on every layer: rows do not "
            "couple"))
    if kept_views[1] == 1 and kept_views[0] > 1 and decoupled_rows(transposed_layout(layout)) is not None:
        return ParallaxChoice(None, row_kernels, Decision(
            "parallax", "2-D (vertical-only parallax)",
            "one view column whose columns do not couple: the 2-D kernels resample the columns "
            "once per view column, here once, so they already do the 1-D work (as fast as the "
            "1-D row kernels on the transposed light field)"))
    if 1 in kept_views:
        return ParallaxChoice(None, row_kernels, Decision(
            "parallax", "2-D", "one angular axis has size 1, but rays move between layer rows "
            "(perspective magnification or resampling), so rows couple"))
    return ParallaxChoice(None, row_kernels,
                          Decision("parallax", "2-D", f"{kept_views[0]}×{kept_views[1]} views"))


def decide_unreached(layout: RayLayout, geometry: Geometry, display: Display,
                     kept_views: tuple[int, int], resolution: tuple[int, int],
                     bundle_samples: int | None,
                     column_spread: Callable[[np.ndarray], np.ndarray] | None = None,
                     ) -> tuple[int, Decision]:
    """Layer pixels no ray reaches (left clear); ``bundle_samples``: the rays are the print
    model's bundle of that many per view pixel and axis; ``column_spread``: the transpose of a
    printer's ink spread ``Kᵀ`` applied to the column sums ``(N, H, W)`` (the solve's model is
    then ``P K``, whose unreached pixels are those of ``Kᵀ Pᵀ 1``)."""
    if bundle_samples is not None:  # every sub-pixel ray of the bundle reaches its pixels
        sums = sum(layout_column_sums(ray_layout(g, display, kept_views, resolution, "nearest"))
                   for g in sample_geometries(geometry, display, resolution, bundle_samples))
    else:
        sums = layout_column_sums(layout)
    through = ""
    if column_spread is not None:  # P K: a pixel no ray reaches still counts through the ink
        sums = column_spread(np.asarray(sums, dtype=np.float64))
        through = " (directly or through the ink spread)"
    unreached = int(np.count_nonzero(sums <= 0))
    if unreached:
        return unreached, Decision("unreached pixels", f"{unreached} left transparent",
                                   f"{unreached} of {display.unknowns} layer pixels are reached by "
                                   f"no ray{through}: not optimised, kept clear")
    return 0, Decision("unreached pixels", "none", f"every layer pixel is reached by a ray{through}")


@dataclass(frozen=True)
class TilingChoice:
    """:func:`decide_tiling`: the tiles (``None``: solved whole), the peak memory (bytes),
    the ray–layer crossings per iteration, the decision and any warning."""

    grid: TileGrid | None
    peak: int
    crossings: int
    decision: Decision
    warnings: list[str]


def decide_tiling(layout: RayLayout, display: Display, kept_views: tuple[int, int],
                  resolution: tuple[int, int], solved_c: int, *, one_d: str | None,
                  row_kernels: bool, allow_tiling: bool, budget: int, resident_bytes: int,
                  workers: int, overlap: float, tile_px: int | None,
                  held_bytes: int = 0) -> TilingChoice:
    """Solve whole, in 1-D row bands or in overlapping tiles, by the memory budget;
    ``held_bytes`` (a streamed light field: the blended layers) stay held beside the tiles."""
    layer_shape = (display.layers, display.rows, display.cols)
    untiled = solve_bytes(kept_views, resolution, solved_c, layer_shape)
    free = budget - resident_bytes
    crossings = kept_views[0] * kept_views[1] * resolution[0] * resolution[1] * display.layers
    whole = resident_bytes + untiled
    if one_d == "rows" and not allow_tiling:
        return TilingChoice(None, whole, crossings, Decision(
            "tiling", "none", "1-D, but the ink-spread model is not tiled: solved whole"), [])
    if one_d == "rows" and untiled <= free:
        return TilingChoice(None, whole, crossings, Decision(
            "tiling", "none", f"1-D and fits the budget (~{untiled / 2**20:.0f} MB of "
            f"{free / 2**20:.0f} MB free): solved whole"
            + (" by the 1-D row kernels" if row_kernels else "")), [])
    if one_d == "rows":
        band_bytes = kept_views[1] * resolution[1] * solved_c * 4
        band = min(display.rows, max(8, BAND_BYTES // max(1, band_bytes)))
        while band > 1 and band * band_bytes * 3 * workers > free:
            band //= 2
        grid = TileGrid((display.rows, display.cols), (band, display.cols), (0, 0))
        peak = resident_bytes + workers * solve_bytes(kept_views, (band, resolution[1]), solved_c,
                                                      (display.layers, band, display.cols))
        return TilingChoice(grid, peak, crossings, Decision(
            "tiling", f"{grid.counts[0]} row band(s) of {band} rows, no overlap",
            "1-D and over the budget: row bands are exact (no ray crosses between rows), need "
            "no overlap or blending"), [])
    if tile_px is not None or (untiled > free and allow_tiling):
        size = tile_px or max(display.rows, display.cols)
        while True:
            o = round(overlap * size)
            cand = TileGrid((display.rows, display.cols), (size, size), (o, o))
            need = workers * _tile_bytes(layout, cand, solved_c)
            if tile_px is not None or need <= free - held_bytes or size <= 16:
                break
            size = max(16, int(size * 0.8))
        if need > free - held_bytes and tile_px is None:
            raise ValueError(f"memory budget {budget / 2**20:.0f} MB is too small: even 16-pixel tiles "
                             f"need {need / 2**20:.0f} MB beside the "
                             f"{(resident_bytes + held_bytes) / 2**20:.0f} MB held already")
        why = (f"forced by --tile {tile_px}" if tile_px is not None else
               f"the untiled solve needs ~{untiled / 2**20:.0f} MB, over the "
               f"{free / 2**20:.0f} MB free of the budget")
        if held_bytes:
            why += f", less ~{held_bytes / 2**20:.0f} MB for the blended layers"
        crossings = sum(
            (tp.layout.n_rays if tp is not None else 0) for tp in
            (tile_problem(layout, t) for t in cand.tiles())) * display.layers
        return TilingChoice(cand, resident_bytes + held_bytes + need, crossings, Decision(
            "tiling", f"{cand.counts[0]}×{cand.counts[1]} tiles of {cand.tile[0]}×{cand.tile[1]} "
            f"px, overlap {cand.overlap[0]} px",
            why + f"; each of {workers} worker(s) holds ~{need / workers / 2**20:.0f} MB"), [])
    if untiled > free:
        return TilingChoice(None, whole, crossings, Decision(
            "tiling", "none (over budget)", "the ink-spread model is not tiled; solved whole"),
            [f"the solve needs ~{untiled / 2**20:.0f} MB, over the budget's "
             f"{free / 2**20:.0f} MB free"])
    return TilingChoice(None, whole, crossings, Decision(
        "tiling", "none", f"fits the memory budget: ~{untiled / 2**20:.0f} MB of "
        f"{free / 2**20:.0f} MB free"), [])


def estimate_time(crossings: int, iterations: int, solved_c: int, workers: int, *,
                  exact_kind: str | None, ray_samples: int, row_kernels: bool, explicit: bool,
                  fine_bytes: int) -> tuple[float, int]:
    """Seconds of the solve and the extra peak bytes of a ray bundle, from the measured costs
    (:mod:`optimize.costs`): ``crossings`` per iteration, the exact kernels' cost for
    ``exact_kind`` (``None``: separable), ``ray_samples²`` unfused rays per view pixel, the
    1-D row kernels, the explicit matrix."""
    extra = 0
    cost = float(crossings)
    if exact_kind is not None:
        cost = float(int(cost * EXACT_COST[exact_kind]))
    if ray_samples > 1:  # every view pixel is the mean of a bundle: K² rays, unfused passes
        cost *= ray_samples * ray_samples * RAY_SAMPLES_PASS_FACTOR
        extra = 3 * min(fine_bytes * ray_samples * ray_samples, 3 * 256 * 2**20)
    seconds = iterations * cost * SECONDS_PER_CROSSING[1 if solved_c == 1 else 3] / max(1, workers)
    if row_kernels:
        seconds *= ONE_D_TIME_FACTOR
    if explicit:
        seconds *= EXPLICIT_TIME_FACTOR
    return float(seconds), int(extra)
