"""The job specification: what a solve job (``optimize``, ``plan``, ``compare-solvers``) is
asked to do, as plain frozen dataclasses.

:class:`JobSpec` groups :class:`InputSpec` (the light field, its selection and
:class:`GeometrySpec`), :class:`DisplaySpec` (layers and :class:`StackSpec`),
:class:`PrinterSpec`, :class:`SolveSpec` (with :class:`TilingSpec`) and :class:`OutputSpec`.
Every field is named after the option that sets it (``field.metadata["option"]``) and holds
the value the command line would give, ``None`` where the option was not given (its default
is then worked out when the input is known: the layer resolution from the light field, the
minimum transmission from the printer, …).

A spec is built three ways, with the same result for the same options:

* :meth:`JobSpec.from_namespace` from a parsed command line: the **only** place that reads an
  ``argparse.Namespace`` (the commands' thin ``run`` functions call it, and pass the spec's
  parts on);
* :meth:`JobSpec.from_options` from a dict keyed like the long options (``layers``,
  ``image-plane-mm``, ``input``), as a job file or a web form holds them: every value is
  converted and checked by the option's own type and choices (:mod:`layered3d.jobfile`), so
  what the command line refuses, this refuses too;
* directly, ``JobSpec(input=InputSpec("sample:perspective-rgb"), display=DisplaySpec(layers=3))``.

Every dataclass validates in ``__post_init__`` and raises :class:`UsageError` naming the
option (``--layers must be an integer >= 1, got 0``). :meth:`JobSpec.to_options` is the
inverse of :meth:`JobSpec.from_options`: the options that differ from their defaults.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields
from typing import TYPE_CHECKING, Any

from layered3d.errors import UsageError
from layered3d.jobfile import Job, options_namespace
from optimize.choices import (
    DEFAULT_VIEW_SAMPLES,
    ORDERINGS,
    PRINT_MODEL_CHOICES,
    PROJECTOR_KINDS,
    SOLVER_NAMES,
)
from optimize.formats import FORMATS, AxisRange
from optimize.formats.quilt import LOOKING_GLASS
from optimize.rays import INTERPOLATIONS
from optimize.stack import parse_index
from optimize.validation import require_int_at_least

if TYPE_CHECKING:  # the pipeline and the solvers load numba: imported where a spec is checked
    from layered3d.pipeline import SolveSettings

#: ``--resolution native``: the printer's own pixels over the layer size.
NATIVE_RESOLUTION = "native"

#: Commands whose options make a whole :class:`JobSpec`.
JOB_COMMANDS = ("optimize", "plan", "compare-solvers")

#: Ray models ``--refraction`` takes.
REFRACTION_CHOICES = ("auto", "exact", "paraxial")

#: Solver-specific options: field of :class:`SolveSpec` → (solver, keyword of its options).
SOLVER_OPTIONS = {"subsets": ("os-sart", "subsets"), "ordering": ("os-sart", "ordering"),
                  "warm_start": ("transmittance", "warm_start"),
                  "transmittance_method": ("transmittance", "method")}

Pair = tuple[float, float]


def _o(option: str) -> dict[str, str]:
    """Field metadata: the option that sets the field (its long option, or ``input``)."""
    return {"option": option}


def _int_at_least(option: str, value: object, low: int, none_ok: bool = True) -> None:
    if value is None and none_ok:
        return
    try:
        require_int_at_least(option, value, low)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _number(option: str, value: object, *, positive: bool = False, none_ok: bool = True,
            below: float | None = None, at_least: float | None = None) -> None:
    """``value`` is a finite number (``> 0``, ``< below``, ``>= at_least`` as asked)."""
    if value is None and none_ok:
        return
    ok = (isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
          and (not positive or value > 0) and (below is None or value < below)
          and (at_least is None or value >= at_least))
    if not ok:
        limits = (["> 0"] if positive else []) + \
            ([f">= {at_least:g}"] if at_least is not None else []) + \
            ([f"< {below:g}"] if below is not None else [])
        text = f" {' and '.join(limits)}" if limits else ""
        raise UsageError(f"{option} must be a finite number{text}, got {value!r}")


def _choice(option: str, value: object, choices: tuple[str, ...], none_ok: bool = True) -> None:
    if (value is None and none_ok) or value in choices:
        return
    raise UsageError(f"{option} must be one of {', '.join(choices)}, got {value!r}")


def _pair_of(option: str, value: object, kind: type | tuple[type, ...], what: str) -> None:
    """``value`` is ``None`` or two ``kind`` values (vertical first)."""
    if value is None:
        return
    if not (isinstance(value, tuple) and len(value) == 2
            and all(isinstance(v, kind) and not isinstance(v, bool) for v in value)):
        raise UsageError(f"{option} must be two {what} (vertical first), got {value!r}")


def _pair(option: str, values: object) -> Any:
    """One or two command-line values as a pair (one value means both)."""
    if values is None:
        return None
    items = list(values) if isinstance(values, list | tuple) else [values]
    if len(items) not in (1, 2):
        raise UsageError(f"{option} takes one or two values, got {len(items)}")
    return (items[0], items[-1])


def _resolution(values: object) -> Any:
    """``--resolution``'s values: a pair of integers, or the word ``native`` alone."""
    items = list(values) if isinstance(values, list | tuple) else [values]
    if NATIVE_RESOLUTION in items:
        if len(items) != 1:
            raise UsageError(f"--resolution {NATIVE_RESOLUTION} takes no other value, got "
                             f"{' '.join(map(str, items))}")
        return NATIVE_RESOLUTION
    return _pair("--resolution", values)


def _range_text(r: AxisRange) -> str:
    return f"{'' if r.start is None else r.start}:{r.step}:{'' if r.stop is None else r.stop}"


def _toml(value: object) -> object:
    """A field value as a job file writes it (what the option's type reads back)."""
    if isinstance(value, AxisRange):
        return _range_text(value)
    if isinstance(value, tuple):
        return [_toml(v) for v in value]
    return value


class _Options:
    """A part of the spec whose fields name their options (``metadata["option"]``)."""

    def to_options(self) -> dict[str, object]:
        """The options that differ from their defaults (``None`` left out), nested parts'
        included, as job-file keys → values (as a job file writes them):
        ``JobSpec.from_options(spec.to_options(), spec.command) == spec``."""
        out: dict[str, object] = {}
        for f in fields(self):  # type: ignore[arg-type]  # (the subclasses are dataclasses)
            value = getattr(self, f.name)
            option = f.metadata.get("option")
            if isinstance(value, _Options):
                out.update(value.to_options())
            elif option is not None and value is not None and not (
                    f.default is not MISSING and value == f.default):
                out[option.removeprefix("--")] = _toml(value)
        return out


def _read(ns: argparse.Namespace, dest: str, default: Any = None) -> Any:
    """``ns.dest``, or ``default`` where the command has no such option."""
    return getattr(ns, dest, default)


@dataclass(frozen=True)
class GeometrySpec(_Options):
    """The stored light field's geometry as the options give it; ``None`` fields come from
    the format (HCI ``parameters.cfg``, an ``.npz`` sidecar, a quilt's name).

    Attributes
    ----------
    projection
        Perspective or oblique (``--projection``).
    baseline_mm
        Camera grid extent (mm), vertical, horizontal (perspective) (``--baseline``).
    baseline_auto
        Scale the baseline (or the oblique field of view) so the scene's estimated depth fits
        the display's depth of field (``--baseline auto``).
    camera_distance_mm
        Camera plane to image plane (mm) (``--camera-distance``).
    image_size_mm
        Image plane height, width (mm); default: the layer size (``--image-size``).
    fov_deg
        Field of view first to last view, vertical, horizontal (degrees; oblique) (``--fov``).
    """

    projection: str | None = field(default=None, metadata=_o("--projection"))
    baseline_mm: Pair | None = field(default=None, metadata=_o("--baseline"))
    baseline_auto: bool = False
    camera_distance_mm: float | None = field(default=None, metadata=_o("--camera-distance"))
    image_size_mm: Pair | None = field(default=None, metadata=_o("--image-size"))
    fov_deg: Pair | None = field(default=None, metadata=_o("--fov"))

    def __post_init__(self) -> None:
        _choice("--projection", self.projection, ("perspective", "oblique"))
        for option, value in (("--baseline", self.baseline_mm), ("--image-size", self.image_size_mm),
                              ("--fov", self.fov_deg)):
            _pair_of(option, value, (int, float), "numbers")
            for v in value or ():
                _number(option, v)
        _number("--camera-distance", self.camera_distance_mm)
        if not isinstance(self.baseline_auto, bool):
            raise UsageError(f"--baseline auto must be true or false, got {self.baseline_auto!r}")

    @property
    def given(self) -> bool:
        """``True`` if any geometry option was given (``--baseline auto`` alone is none)."""
        return any(v is not None for v in (self.projection, self.baseline_mm,
                                           self.camera_distance_mm, self.image_size_mm,
                                           self.fov_deg))

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace) -> GeometrySpec:
        """The geometry options of a parsed command line (``auto`` split off ``--baseline``)."""
        values = _read(ns, "baseline") or []
        numbers = [v for v in values if v != "auto"]
        return cls(projection=_read(ns, "projection"),
                   baseline_mm=_pair("--baseline", numbers or None),
                   baseline_auto="auto" in values,
                   camera_distance_mm=_read(ns, "camera_distance"),
                   image_size_mm=_pair("--image-size", _read(ns, "image_size")),
                   fov_deg=_pair("--fov", _read(ns, "fov")))

    def to_options(self) -> dict[str, object]:
        """The options that differ from their defaults (``auto`` after the baseline)."""
        out = super().to_options()
        if self.baseline_auto:
            out["baseline"] = [*out.get("baseline", []), "auto"]  # type: ignore[misc]
        return out


@dataclass(frozen=True)
class InputSpec(_Options):
    """The light field to read, how to read it and which part of it to keep.

    Attributes
    ----------
    source
        Image folder, quilt, .npy/.npz file, or sample:NAME for a built-in scene (``INPUT``).
    format
        Input format, or auto (detected from the names) (``--format``).
    grid
        Views per column and per row (generic folders, sample scenes) (``--grid``).
    invert_u
        Reverse the view rows (``--invert-u``).
    invert_v
        Reverse the view columns (``--invert-v``).
    transpose_grid
        Files run down the grid's columns (``--transpose-grid``).
    linear
        Image files hold linear values (not sRGB) (``--linear``).
    angular
        Views kept: one range for both axes, or view rows and view columns (``--angular``).
    crop
        Image rows and columns kept, half-open source pixel ranges (``--crop``).
    downsample
        K×K pixel blocks averaged (``--downsample``).
    quilt
        A quilt's tiles ``(cols, rows)`` where its name does not say them (``--quilt``).
    aspect
        A quilt's display aspect, width / height (``--aspect``).
    looking_glass
        Looking Glass device preset: quilt layout, aspect and view cone (``--looking-glass``).
    exposure_ev
        Exposure change in stops, linear light, clipped at 1 (``--exposure``).
    geometry
        The stored light field's geometry options.
    """

    source: str = field(default="", metadata=_o("input"))
    format: str = field(default="auto", metadata=_o("--format"))
    grid: tuple[int, int] | None = field(default=None, metadata=_o("--grid"))
    invert_u: bool = field(default=False, metadata=_o("--invert-u"))
    invert_v: bool = field(default=False, metadata=_o("--invert-v"))
    transpose_grid: bool = field(default=False, metadata=_o("--transpose-grid"))
    linear: bool = field(default=False, metadata=_o("--linear"))
    angular: tuple[AxisRange, ...] = field(default=(), metadata=_o("--angular"))
    crop: tuple[tuple[int, int], tuple[int, int]] | None = field(default=None, metadata=_o("--crop"))
    downsample: int = field(default=1, metadata=_o("--downsample"))
    quilt: tuple[int, int] | None = field(default=None, metadata=_o("--quilt"))
    aspect: float | None = field(default=None, metadata=_o("--aspect"))
    looking_glass: str | None = field(default=None, metadata=_o("--looking-glass"))
    exposure_ev: float = field(default=0.0, metadata=_o("--exposure"))
    geometry: GeometrySpec = field(default_factory=GeometrySpec)

    def __post_init__(self) -> None:
        if not isinstance(self.source, str) or not self.source:
            raise UsageError(f"INPUT (input) must name a light field, got {self.source!r}")
        _choice("--format", self.format, ("auto", *FORMATS), none_ok=False)
        _pair_of("--grid", self.grid, int, "integers")
        for v in self.grid or ():
            _int_at_least("--grid", v, 1)
        for option, value in (("--invert-u", self.invert_u), ("--invert-v", self.invert_v),
                              ("--transpose-grid", self.transpose_grid),
                              ("--linear", self.linear)):
            if not isinstance(value, bool):
                raise UsageError(f"{option} is a flag: true or false, got {value!r}")
        if not isinstance(self.angular, tuple) or not all(
                isinstance(r, AxisRange) for r in self.angular):
            raise UsageError(f"--angular must be view ranges (FROM:STEP:TO), got {self.angular!r}")
        if len(self.angular) > 2:
            raise UsageError(f"--angular takes one or two ranges, got {len(self.angular)}")
        if self.crop is not None:
            ok = isinstance(self.crop, tuple) and len(self.crop) == 2 and all(
                isinstance(r, tuple) and len(r) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) for v in r)
                and 0 <= r[0] < r[1] for r in self.crop)
            if not ok:
                raise UsageError(f"--crop must be two pixel ranges (Y0, Y1), (X0, X1) with "
                            f"0 <= A < B, got {self.crop!r}")
        _int_at_least("--downsample", self.downsample, 1, none_ok=False)
        if self.quilt is not None and not (
                isinstance(self.quilt, tuple) and len(self.quilt) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) and v >= 1
                        for v in self.quilt)):
            raise UsageError(f"--quilt must be two integers >= 1 (columns, rows), got "
                             f"{self.quilt!r}")
        if self.aspect is not None and not (isinstance(self.aspect, int | float)
                                            and math.isfinite(self.aspect) and self.aspect > 0):
            raise UsageError(f"--aspect must be a number > 0, got {self.aspect!r}")
        _choice("--looking-glass", self.looking_glass, tuple(LOOKING_GLASS))
        if not (isinstance(self.exposure_ev, int | float) and not isinstance(self.exposure_ev, bool)
                and math.isfinite(self.exposure_ev) and abs(self.exposure_ev) <= 16):
            raise UsageError(f"--exposure must be a number of stops in -16..16, got "
                             f"{self.exposure_ev!r}")
        if not isinstance(self.geometry, GeometrySpec):
            raise UsageError(f"geometry must be a GeometrySpec, got {self.geometry!r}")

    @property
    def is_sample(self) -> bool:
        """``True`` for a built-in scene (``sample:NAME``)."""
        return self.source.startswith("sample:")

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace) -> InputSpec:
        """The input, selection and geometry options of a parsed command line."""
        grid, crop = _read(ns, "grid"), _read(ns, "crop")
        return cls(source=_read(ns, "input"), format=_read(ns, "format", "auto"),
                   grid=(int(grid[0]), int(grid[1])) if grid else None,
                   invert_u=bool(_read(ns, "invert_u", False)),
                   invert_v=bool(_read(ns, "invert_v", False)),
                   transpose_grid=bool(_read(ns, "transpose_grid", False)),
                   linear=bool(_read(ns, "linear", False)),
                   angular=tuple(_read(ns, "angular") or ()),
                   crop=(tuple(crop[0]), tuple(crop[1])) if crop else None,
                   downsample=_read(ns, "downsample", 1),
                   quilt=_read(ns, "quilt"), aspect=_read(ns, "aspect"),
                   looking_glass=_read(ns, "looking_glass"),
                   exposure_ev=_read(ns, "exposure", 0.0),
                   geometry=GeometrySpec.from_namespace(ns))

    def to_options(self) -> dict[str, object]:
        """The options that differ from their defaults (``--crop`` as ``A:B`` ranges)."""
        out = super().to_options()
        if self.crop is not None:
            out["crop"] = [f"{a}:{b}" for a, b in self.crop]
        return out


@dataclass(frozen=True)
class StackSpec(_Options):
    """The slabs the layers sit between, as the options give them (all ``None``: air, or the
    stack of a built-in scene).

    Attributes
    ----------
    spacer_mm
        Every spacer's thickness (mm); the display thickness becomes (layers - 1) × this
        (``--spacer-mm``).
    spacer_index
        Spacers' refractive index: air, glass, pmma or a number >= 1 (``--spacer-index``).
    file
        Stack file (TOML): cover, every gap, the back slab (``--stack``).
    """

    spacer_mm: float | None = field(default=None, metadata=_o("--spacer-mm"))
    spacer_index: str | None = field(default=None, metadata=_o("--spacer-index"))
    file: str | None = field(default=None, metadata=_o("--stack"))

    def __post_init__(self) -> None:
        _number("--spacer-mm", self.spacer_mm, positive=True)
        if self.spacer_index is not None:
            if not isinstance(self.spacer_index, str):
                raise UsageError(f"--spacer-index must be a material or a number as text, got "
                            f"{self.spacer_index!r}")
            try:
                parse_index(self.spacer_index, "--spacer-index")
            except ValueError as exc:
                raise UsageError(str(exc)) from None
        if self.file is not None and (self.spacer_mm is not None or self.spacer_index is not None):
            raise UsageError("--stack describes every slab; do not combine it with "
                        "--spacer-mm/--spacer-index")

    @property
    def given(self) -> bool:
        """``True`` if any stack option was given."""
        return any(v is not None for v in (self.spacer_mm, self.spacer_index, self.file))

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace) -> StackSpec:
        """The stack options of a parsed command line."""
        return cls(spacer_mm=_read(ns, "spacer_mm"), spacer_index=_read(ns, "spacer_index"),
                   file=_read(ns, "stack"))


@dataclass(frozen=True)
class DisplaySpec(_Options):
    """The layer stack; ``None`` fields take their defaults once the input is known.

    Attributes
    ----------
    layers
        Number of layers (default 5, or the scene's) (``--layers``).
    thickness_mm
        Back to front layer (mm; default 12) (``--thickness``).
    resolution
        Layer pixels, rows, cols, or ``"native"``: the printer's pixels over the layer size
        (default: the light field's; with a printer twice the light field's sampling of the
        layer plane, at most the printer's pixels) (``--resolution``).
    layer_size_mm
        Layer height, width (mm; default: the image plane size) (``--layer-size``).
    min_transmission
        Darkest printable transmittance (default 0.01, or the printer's) (``--min-
        transmission``).
    image_plane_mm
        Z of the light field's image plane in air coordinates (default: the stack's apparent
        mid-plane) (``--image-plane-mm``).
    stack
        The slabs between the layers (``--spacer-mm``, ``--spacer-index``, ``--stack``).
    """

    layers: int | None = field(default=None, metadata=_o("--layers"))
    thickness_mm: float | None = field(default=None, metadata=_o("--thickness"))
    resolution: tuple[int, int] | str | None = field(default=None, metadata=_o("--resolution"))
    layer_size_mm: Pair | None = field(default=None, metadata=_o("--layer-size"))
    min_transmission: float | None = field(default=None, metadata=_o("--min-transmission"))
    image_plane_mm: float | None = field(default=None, metadata=_o("--image-plane-mm"))
    stack: StackSpec = field(default_factory=StackSpec)

    def __post_init__(self) -> None:
        _int_at_least("--layers", self.layers, 1)
        _number("--thickness", self.thickness_mm, at_least=0.0)
        if self.resolution != NATIVE_RESOLUTION:
            if isinstance(self.resolution, str):
                raise UsageError(f"--resolution must be two integers (vertical first) or "
                                 f"{NATIVE_RESOLUTION!r}, got {self.resolution!r}")
            _pair_of("--resolution", self.resolution, int, "integers")
            for px in self.resolution or ():
                _int_at_least("--resolution", px, 1)
        _pair_of("--layer-size", self.layer_size_mm, (int, float), "numbers")
        for mm in self.layer_size_mm or ():
            _number("--layer-size", mm, positive=True)
        _number("--min-transmission", self.min_transmission, positive=True, below=1.0)
        _number("--image-plane-mm", self.image_plane_mm)
        if not isinstance(self.stack, StackSpec):
            raise UsageError(f"stack must be a StackSpec, got {self.stack!r}")

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace) -> DisplaySpec:
        """The display options of a parsed command line."""
        return cls(layers=_read(ns, "layers"), thickness_mm=_read(ns, "thickness"),
                   resolution=_resolution(_read(ns, "resolution")),
                   layer_size_mm=_pair("--layer-size", _read(ns, "layer_size")),
                   min_transmission=_read(ns, "min_transmission"),
                   image_plane_mm=_read(ns, "image_plane_mm"),
                   stack=StackSpec.from_namespace(ns))


@dataclass(frozen=True)
class PrinterSpec(_Options):
    """The printer the masks are made for, and the as-printed model of the views written.

    Attributes
    ----------
    profile
        Printer profile: a TOML file or a built-in name; None: no printer (no ink spread folded
        in) (``--printer``).
    view_samples
        Rays per view pixel and axis of the as-printed simulation (``--view-samples``).
    """

    profile: str | None = field(default=None, metadata=_o("--printer"))
    view_samples: int = field(default=DEFAULT_VIEW_SAMPLES, metadata=_o("--view-samples"))

    def __post_init__(self) -> None:
        if self.profile is not None and (not isinstance(self.profile, str) or not self.profile):
            raise UsageError(f"--printer must name a profile, got {self.profile!r}")
        _int_at_least("--view-samples", self.view_samples, 1, none_ok=False)

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace) -> PrinterSpec:
        """The printer options of a parsed command line."""
        return cls(profile=_read(ns, "printer"),
                   view_samples=_read(ns, "view_samples", DEFAULT_VIEW_SAMPLES))


@dataclass(frozen=True)
class TilingSpec(_Options):
    """Where the solve may tile the layers, and where tiles run.

    Attributes
    ----------
    memory_budget_mb
        Memory the solve may use (MB; default half the available); over it: tiles (``--memory-
        budget``).
    tile_px
        Force square tiles of this many layer pixels (``--tile``).
    overlap
        Tile overlap, a fraction of the tile in [0, 1) (``--overlap``).
    workers
        Tiles solved at once in worker processes (``--workers``).
    scheduler
        Dask.distributed scheduler (tcp://HOST:PORT) whose workers solve the tiles, or
        ``local[:N]``: a local dask cluster of N worker processes (``--scheduler``).
    """

    memory_budget_mb: float | None = field(default=None, metadata=_o("--memory-budget"))
    tile_px: int | None = field(default=None, metadata=_o("--tile"))
    overlap: float = field(default=0.5, metadata=_o("--overlap"))
    workers: int = field(default=1, metadata=_o("--workers"))
    scheduler: str | None = field(default=None, metadata=_o("--scheduler"))

    def __post_init__(self) -> None:
        _number("--memory-budget", self.memory_budget_mb, positive=True)
        _int_at_least("--tile", self.tile_px, 1)
        _number("--overlap", self.overlap, none_ok=False, at_least=0.0, below=1.0)
        _int_at_least("--workers", self.workers, 1, none_ok=False)
        if self.scheduler is not None and self.scheduler.startswith("local:"):
            count = self.scheduler[len("local:"):]
            if not count.isdigit() or int(count) < 1:
                raise UsageError(f"--scheduler {self.scheduler}: local:N needs a worker count "
                                 "N >= 1 (or local: --workers processes, at least 2)")

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace) -> TilingSpec:
        """The plan and tiling options of a parsed command line (defaults where the command
        has none)."""
        return cls(memory_budget_mb=_read(ns, "memory_budget"), tile_px=_read(ns, "tile"),
                   overlap=_read(ns, "overlap", 0.5), workers=_read(ns, "workers", 1),
                   scheduler=_read(ns, "scheduler"))


@dataclass(frozen=True)
class SolveSpec(_Options):
    """How to solve: the solver, its stopping rules, its model of the rays, and tiling.

    :meth:`settings` gives the :class:`layered3d.pipeline.SolveSettings` the pipeline runs.

    Attributes
    ----------
    solver
        Solver; None where the command compares several (compare-solvers --solvers)
        (``--solver``).
    iterations
        Iterations (None: compare-solvers without --iterations, stopped by its time budget)
        (``--iterations``).
    relaxation
        Relaxation λ or step (None: the solver's default) (``--relaxation``).
    tolerance
        Stop once the layers' relative change falls below this (``--tolerance``).
    time_budget_s
        Stop after this many seconds (``--time-budget``).
    target_psnr_db
        Stop at this PSNR (dB) (``--target-psnr``).
    subsets
        Os-sart: number of view subsets (``--subsets``).
    ordering
        Os-sart: subset ordering (``--ordering``).
    warm_start
        Transmittance: log-domain iterations first (``--warm-start``).
    transmittance_method
        Transmittance: fista or lbfgsb (``--transmittance-method``).
    interpolation
        Ray–layer weights of the solver's model (None: bilinear, and the print model chosen by
        a probe) (``--interp``).
    projector
        Projector implementation (``--projector``).
    refraction
        Ray model of a refracting stack (``--refraction``).
    print_model
        Solve with the as-printed model: on, off, auto (None: auto unless --interp/--ray-
        samples) (``--print-model``).
    ray_samples
        K×K rays per view pixel, averaged (None: one) (``--ray-samples``).
    tiling
        Memory budget, tiles and where they run (``--memory-budget``, ``--tile``,
        ``--overlap``, ``--workers``, ``--scheduler``).
    """

    solver: str | None = field(default="sart", metadata=_o("--solver"))
    iterations: int | None = field(default=50, metadata=_o("--iterations"))
    relaxation: float | None = field(default=None, metadata=_o("--relaxation"))
    tolerance: float | None = field(default=None, metadata=_o("--tolerance"))
    time_budget_s: float | None = field(default=None, metadata=_o("--time-budget"))
    target_psnr_db: float | None = field(default=None, metadata=_o("--target-psnr"))
    subsets: int | None = field(default=None, metadata=_o("--subsets"))
    ordering: str | None = field(default=None, metadata=_o("--ordering"))
    warm_start: int | None = field(default=None, metadata=_o("--warm-start"))
    transmittance_method: str | None = field(default=None, metadata=_o("--transmittance-method"))
    interpolation: str | None = field(default=None, metadata=_o("--interp"))
    projector: str = field(default="matrix-free", metadata=_o("--projector"))
    refraction: str = field(default="auto", metadata=_o("--refraction"))
    print_model: str | None = field(default=None, metadata=_o("--print-model"))
    ray_samples: int | None = field(default=None, metadata=_o("--ray-samples"))
    tiling: TilingSpec = field(default_factory=TilingSpec)

    def __post_init__(self) -> None:
        _choice("--solver", self.solver, SOLVER_NAMES)
        _int_at_least("--iterations", self.iterations, 0)
        _number("--relaxation", self.relaxation)
        _number("--tolerance", self.tolerance, positive=True)
        _number("--time-budget", self.time_budget_s, positive=True)
        _number("--target-psnr", self.target_psnr_db)
        _int_at_least("--subsets", self.subsets, 1)
        _choice("--ordering", self.ordering, ORDERINGS)
        _int_at_least("--warm-start", self.warm_start, 0)
        _choice("--transmittance-method", self.transmittance_method, ("fista", "lbfgsb"))
        _choice("--interp", self.interpolation, INTERPOLATIONS)
        _choice("--projector", self.projector, PROJECTOR_KINDS, none_ok=False)
        _choice("--refraction", self.refraction, REFRACTION_CHOICES, none_ok=False)
        _choice("--print-model", self.print_model, PRINT_MODEL_CHOICES)
        _int_at_least("--ray-samples", self.ray_samples, 1)
        if not isinstance(self.tiling, TilingSpec):
            raise UsageError(f"tiling must be a TilingSpec, got {self.tiling!r}")
        if self.solver is not None:
            from optimize.solvers.registry import get_solver

            try:
                get_solver(self.solver).check_relaxation(self.relaxation)
            except ValueError as exc:
                raise UsageError(f"--relaxation: {exc}") from None
            self.settings()  # the combinations (box weights, …) as the pipeline checks them

    def print_model_choice(self) -> str:
        """``--print-model``, defaulting to ``auto`` unless the solver's model was given
        (``--interp``/``--ray-samples``: then ``off``, the model asked for)."""
        if self.print_model:
            return self.print_model
        given = self.interpolation is not None or self.ray_samples
        return "off" if given else "auto"

    def solver_options(self, solvers: list[str]) -> dict[str, dict]:
        """Per solver name, the solver-specific options given (``--subsets``, …).

        Raises :class:`UsageError` if an option belongs to none of ``solvers``.
        """
        out: dict[str, dict] = {name: {} for name in solvers}
        for name, (solver, key) in SOLVER_OPTIONS.items():
            value = getattr(self, name)
            if value is None:
                continue
            if solver not in solvers:
                flag = "--" + name.replace("_", "-")
                raise UsageError(f"{flag} applies to the {solver} solver only")
            out[solver][key] = value
        return out

    def settings(self) -> SolveSettings:
        """The pipeline's :class:`~layered3d.pipeline.SolveSettings` of :attr:`solver`.

        Raises :class:`UsageError` where the command names no solver, or the options do not
        go together.
        """
        from layered3d.pipeline import SolveSettings

        if self.solver is None or self.iterations is None:
            raise UsageError("a solve needs --solver and --iterations")
        options = self.solver_options([self.solver])[self.solver]
        try:
            return SolveSettings(solver=self.solver, iterations=self.iterations,
                                 relaxation=self.relaxation,
                                 interpolation=self.interpolation or "bilinear",  # type: ignore[arg-type]
                                 projector=self.projector, time_budget=self.time_budget_s,
                                 target_psnr=self.target_psnr_db, tolerance=self.tolerance,
                                 options=options, refraction=self.refraction,
                                 ray_samples=self.ray_samples or 1,
                                 print_model=self.print_model_choice())
        except ValueError as exc:
            raise UsageError(str(exc)) from None

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace) -> SolveSpec:
        """The solver and tiling options of a parsed command line."""
        return cls(solver=_read(ns, "solver"), iterations=_read(ns, "iterations"),
                   relaxation=_read(ns, "relaxation"), tolerance=_read(ns, "tolerance"),
                   time_budget_s=_read(ns, "time_budget"),
                   target_psnr_db=_read(ns, "target_psnr"), subsets=_read(ns, "subsets"),
                   ordering=_read(ns, "ordering"), warm_start=_read(ns, "warm_start"),
                   transmittance_method=_read(ns, "transmittance_method"),
                   interpolation=_read(ns, "interp"),
                   projector=_read(ns, "projector", "matrix-free"),
                   refraction=_read(ns, "refraction", "auto"),
                   print_model=_read(ns, "print_model"), ray_samples=_read(ns, "ray_samples"),
                   tiling=TilingSpec.from_namespace(ns))


@dataclass(frozen=True)
class AssemblySpec(_Options):
    """The stack as it was actually built (issue 18): the sheets' measured poses, and the
    layers already printed, kept while the others are solved anew.

    Attributes
    ----------
    poses
        Pose file: ``alignment.json`` of ``check-alignment`` or a hand-written file of sheets
        and their misalignment (``--poses``).
    fixed
        Layers kept as printed, e.g. ``1,2`` (1 = nearest the backlight; needs ``--from``)
        (``--fixed``).
    from_result
        Result folder the fixed layers' masks come from (``--from``).
    """

    poses: str | None = field(default=None, metadata=_o("--poses"))
    fixed: str | None = field(default=None, metadata=_o("--fixed"))
    from_result: str | None = field(default=None, metadata=_o("--from"))

    def __post_init__(self) -> None:
        for option, value in (("--poses", self.poses), ("--fixed", self.fixed),
                              ("--from", self.from_result)):
            if value is not None and (not isinstance(value, str) or not value):
                raise UsageError(f"{option} must be a non-empty string, got {value!r}")
        if (self.fixed is None) != (self.from_result is None):
            raise UsageError("--fixed and --from go together: --fixed 1,2 --from RESULT keeps "
                             "layers 1 and 2 as RESULT printed them")

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace) -> AssemblySpec:
        """The assembly options of a parsed command line."""
        return cls(poses=_read(ns, "poses"), fixed=_read(ns, "fixed"),
                   from_result=_read(ns, "from_result"))


@dataclass(frozen=True)
class OutputSpec(_Options):
    """Where the result goes and what is recorded with it.

    Attributes
    ----------
    out
        Result folder (``--out``).
    job
        The job as given (the options as written), recorded in ``result.json`` and ``job.toml``
        so that ``layered3d rerun`` repeats it; ``None`` records none. Provenance, not part of
        what runs: specs compare equal without it.
    """

    out: str | None = field(default=None, metadata=_o("--out"))
    job: Job | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if self.out is not None and (not isinstance(self.out, str) or not self.out):
            raise UsageError(f"--out must name a folder, got {self.out!r}")

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace) -> OutputSpec:
        """``--out`` and the recorded job (:func:`layered3d.cli.main` puts it in ``ns.job``)."""
        return cls(out=_read(ns, "out"), job=_read(ns, "job"))


@dataclass(frozen=True)
class JobSpec(_Options):
    """One solve job: what to read, the display, the printer, how to solve, where to write.

    Attributes
    ----------
    input
        The light field, its selection and geometry.
    display
        The layer stack.
    printer
        The printer profile and the as-printed model.
    solve
        The solver, its stopping rules and model, and tiling.
    output
        The result folder and the job recorded with it.
    assembly
        The stack as built: measured poses, layers kept as printed (``--poses``, ``--fixed``,
        ``--from``).
    command
        The command the options belong to: optimize, plan or compare-solvers (their defaults
        differ: compare-solvers has no ``--solver``, and no ``--iterations`` default).
    """

    input: InputSpec
    display: DisplaySpec = field(default_factory=DisplaySpec)
    printer: PrinterSpec = field(default_factory=PrinterSpec)
    solve: SolveSpec = field(default_factory=SolveSpec)
    output: OutputSpec = field(default_factory=OutputSpec)
    command: str = "optimize"
    assembly: AssemblySpec = field(default_factory=AssemblySpec)

    def __post_init__(self) -> None:
        _choice("command", self.command, JOB_COMMANDS, none_ok=False)
        for name, kind in (("input", InputSpec), ("display", DisplaySpec),
                           ("printer", PrinterSpec), ("solve", SolveSpec),
                           ("output", OutputSpec), ("assembly", AssemblySpec)):
            if not isinstance(getattr(self, name), kind):
                raise UsageError(f"{name} must be a {kind.__name__}, got {getattr(self, name)!r}")

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace, command: str | None = None) -> JobSpec:
        """The spec of a parsed command line (``command``: default ``ns.command``)."""
        return cls(input=InputSpec.from_namespace(ns), display=DisplaySpec.from_namespace(ns),
                   printer=PrinterSpec.from_namespace(ns), solve=SolveSpec.from_namespace(ns),
                   output=OutputSpec.from_namespace(ns),
                   command=command or _read(ns, "command") or "optimize",
                   assembly=AssemblySpec.from_namespace(ns))

    @classmethod
    def from_options(cls, options: Mapping[str, object], command: str = "optimize",
                     where: str = "options", job: Job | None = None) -> JobSpec:
        """The spec of ``options`` (job-file keys → values: ``{"input": "sample:glass",
        "layers": 3, "image-plane-mm": 0}``), converted and checked exactly as the command
        line's values are. ``job`` is recorded with the result (default: ``command`` with
        these options). Paths are used as given (a job file's are made absolute by
        :func:`layered3d.jobfile.prepare_job`).

        Raises :class:`UsageError` naming ``where`` and the key for an unknown key or a value
        the option refuses.
        """
        from layered3d.cli import build_parser, command_parser  # (the commands import this)

        _choice("command", command, JOB_COMMANDS, none_ok=False)
        parser = command_parser(build_parser(only=command), command)
        if parser is None:  # pragma: no cover - every JOB_COMMANDS entry is registered
            raise UsageError(f"layered3d has no command {command!r}")
        ns = options_namespace(parser, options, where, command)
        ns.job = job if job is not None else Job(command, dict(options))
        return cls.from_namespace(ns, command)
