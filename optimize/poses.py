"""In-plane poses of the sheets of an assembled stack: where each printed layer really lies.

A real stack is never placed perfectly. ``layered3d check-alignment`` measures every sheet's
misalignment against the reference sheet (``alignment.json``, :mod:`calibration.alignment`):
an offset ``(dx, dy)`` mm, a rotation about the mask centre and a scale error. A
:class:`LayerPose` holds the same four numbers in the same conventions
(:class:`calibration.geometry.Misalignment`):

* ``dx_mm`` to the right and ``dy_mm`` downward as the viewer sees the stack (the display's
  ``x`` and ``y``: ``y`` in image-row order), the sheet's displacement;
* ``rotation_deg`` about the mask centre, positive = **clockwise as the viewer sees it**
  (with ``y`` downward that is the rotation matrix ``[[cos, −sin], [sin, cos]]`` on ``(x, y)``);
* ``scale`` relative (``0.001`` = printed 0.1 % too large; ``scale_pct`` in files).

The misplaced sheet puts its printed point ``p`` (centred mm) at ``d + (1 + s) R(θ) p`` on the
display, so a ray crossing the layer at display position ``X`` reads the printed point
``R(−θ) (X − d) / (1 + s)`` (:func:`sheet_positions`); the projectors turn that into the
sheet's pixel coordinates (:func:`pixel_affines`). Layers are numbered from 1 at the backlight
in everything people read and type (``--fixed 1,2``); the pose file's ``sheet`` index is the
sidecar's and ``alignment.json``'s (0 = the sheet nearest the backlight).

:func:`load_poses` reads ``alignment.json`` as check-alignment writes it, or a hand-written
file holding only ``sheets`` (each ``{"sheet": i, "misalignment": {"dx_mm": …, "dy_mm": …,
"rotation_deg": …, "scale_pct": …}}``), through the suite's strict reader
(:mod:`optimize.sidecar`), and checks it against the display.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from optimize.sidecar import (
    Field,
    Float,
    Int,
    List,
    Schema,
    SidecarError,
    Str,
    Table,
    load,
    read_document,
)
from optimize.validation import require_finite

if TYPE_CHECKING:
    from optimize.display import Display

#: A posed sheet's corners may move at most this fraction of the layer's width (height) off
#: the display's corners: beyond it the pose is not a placement error a re-solve can absorb
#: (a sheet that leaves the display; mostly a unit mistake in a hand-written file).
LEAVE_FRACTION = 0.1
#: Largest layer-size difference (mm) between a pose file's stack and the display.
SIZE_TOLERANCE_MM = 0.01


class PoseError(ValueError):
    """A pose file or a set of poses that does not fit the display."""


@dataclass(frozen=True)
class LayerPose:
    """Where one printed layer lies on the display (see the module docstring).

    Attributes
    ----------
    dx_mm, dy_mm
        Offset of the sheet, ``x`` right and ``y`` down as the viewer sees the stack (mm).
    rotation_deg
        Rotation about the mask centre, positive = clockwise as the viewer sees it.
    scale
        Relative scale error (``0.001`` = 0.1 % too large), > −1.
    """

    dx_mm: float = 0.0
    dy_mm: float = 0.0
    rotation_deg: float = 0.0
    scale: float = 0.0

    def __post_init__(self) -> None:
        for name in ("dx_mm", "dy_mm", "rotation_deg", "scale"):
            object.__setattr__(self, name, require_finite(f"pose {name}", getattr(self, name)))
        if self.scale <= -0.5:
            raise PoseError(f"pose scale must be > -50 %, got {100 * self.scale:g} %")

    @property
    def identity(self) -> bool:
        """``True`` if the sheet lies exactly where it was designed to."""
        return self.dx_mm == 0 and self.dy_mm == 0 and self.rotation_deg == 0 and self.scale == 0

    @property
    def rotated(self) -> bool:
        """``True`` if the sheet is rotated (the layer is no longer separable per axis)."""
        return self.rotation_deg != 0

    def to_dict(self) -> dict[str, float]:
        """The pose as ``alignment.json``'s ``misalignment`` table."""
        return {"dx_mm": self.dx_mm, "dy_mm": self.dy_mm, "rotation_deg": self.rotation_deg,
                "scale_pct": 100.0 * self.scale}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LayerPose:
        """Inverse of :meth:`to_dict` (a checked table)."""
        return cls(float(d.get("dx_mm", 0.0)), float(d.get("dy_mm", 0.0)),
                   float(d.get("rotation_deg", 0.0)), float(d.get("scale_pct", 0.0)) / 100.0)

    def describe(self) -> str:
        """``"x +0.400 mm, y -0.250 mm, rotation +0.300°, scale +0.000 %"``."""
        return (f"x {self.dx_mm:+.3f} mm, y {self.dy_mm:+.3f} mm, rotation "
                f"{self.rotation_deg:+.3f}°, scale {100 * self.scale:+.3f} %")

    def inverse_matrix(self) -> np.ndarray:
        """``(2, 3)`` map from display mm ``(x, y)`` (centred) to the sheet's printed mm."""
        a = math.radians(self.rotation_deg)
        c, s = math.cos(a), math.sin(a)
        k = 1.0 / (1.0 + self.scale)
        r = k * np.array([[c, s], [-s, c]])  # R(−θ) / (1 + s) on (x, y)
        return np.concatenate([r, (-r @ np.array([self.dx_mm, self.dy_mm]))[:, None]], axis=1)


def normalised(poses: Sequence[LayerPose] | None, layers: int) -> tuple[LayerPose, ...] | None:
    """``poses`` as a tuple of ``layers`` poses, or ``None`` where every one is the identity
    (a display without poses: every projector takes exactly today's path)."""
    if poses is None:
        return None
    out = tuple(poses)
    if len(out) != layers:
        raise PoseError(f"{len(out)} poses given for a display of {layers} layers")
    for p in out:
        if not isinstance(p, LayerPose):
            raise PoseError(f"poses must be LayerPose values, got {p!r}")
    return None if all(p.identity for p in out) else out


def sheet_positions(poses: Sequence[LayerPose], y: np.ndarray, x: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The printed positions ``(y, x)`` mm read at display positions ``(y, x)`` on every layer
    (the last axis of ``y`` and ``x`` is the layer; float64)."""
    yy = np.asarray(y, dtype=np.float64)
    xx = np.asarray(x, dtype=np.float64)
    oy = np.empty(np.broadcast_shapes(yy.shape, xx.shape))
    ox = np.empty_like(oy)
    for n, p in enumerate(poses):
        m = p.inverse_matrix()
        ox[..., n] = m[0, 0] * xx[..., n] + m[0, 1] * yy[..., n] + m[0, 2]
        oy[..., n] = m[1, 0] * xx[..., n] + m[1, 1] * yy[..., n] + m[1, 2]
    return oy, ox


def axis_poses(poses: Sequence[LayerPose]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per layer ``(dy, dx, 1 / (1 + s))``, rotations left out: the printed position read at
    display position ``y`` is ``(y − dy) / (1 + s)`` (and so for ``x``), each ``(N,)``; exact
    for unrotated poses (a rotated layer needs the 2-D kernels)."""
    return (np.array([p.dy_mm for p in poses]), np.array([p.dx_mm for p in poses]),
            np.array([1.0 / (1.0 + p.scale) for p in poses]))


def pixel_affines(display: Display) -> np.ndarray:
    """Per layer the map from the display's continuous pixel coordinates ``(py, px)`` (pixel
    ``p``'s centre at ``p``) to the sheet's: ``(N, 6)`` float64 rows ``(a_yy, a_yx, b_y, a_xy,
    a_xx, b_x)``, ``py' = a_yy py + a_yx px + b_y`` (identity rows without poses)."""
    out = np.tile(np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]), (display.layers, 1))
    if display.poses is None:
        return out
    hy, hx = display.pixel_pitch_mm
    # pixel → centred mm: y = (py + 0.5) hy − H/2; mm → pixel: py = (y + H/2) / hy − 0.5
    to_mm = np.array([[0.0, hx, 0.5 * hx - display.width_mm / 2],  # x from (py, px, 1)
                      [hy, 0.0, 0.5 * hy - display.height_mm / 2],  # y
                      [0.0, 0.0, 1.0]])
    to_px = np.array([[0.0, 1.0 / hy, display.height_mm / (2 * hy) - 0.5],  # py from (x, y, 1)
                      [1.0 / hx, 0.0, display.width_mm / (2 * hx) - 0.5],  # px
                      [0.0, 0.0, 1.0]])
    for n, p in enumerate(display.poses):
        m = np.eye(3)
        m[:2] = p.inverse_matrix()
        full = to_px @ m @ to_mm  # (py, px, 1) → (py', px', 1)
        out[n] = [full[0, 0], full[0, 1], full[0, 2], full[1, 0], full[1, 1], full[1, 2]]
    return out


def check_on_display(display: Display, poses: Sequence[LayerPose], source: str = "poses") -> None:
    """Refuse a pose that moves its sheet off the display: a corner of the posed sheet more
    than :data:`LEAVE_FRACTION` of the layer's width (height) from the display's corner."""
    w, h = display.width_mm, display.height_mm
    corners = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
    for n, p in enumerate(poses):
        a = math.radians(p.rotation_deg)
        r = (1.0 + p.scale) * np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        moved = corners @ r.T + [p.dx_mm, p.dy_mm]
        off = np.abs(moved - corners)
        frac = float(max(off[:, 0].max() / w, off[:, 1].max() / h))
        if frac > LEAVE_FRACTION:
            raise PoseError(
                f"{source}: layer {n + 1}'s pose ({p.describe()}) moves a corner of the sheet "
                f"{float(np.hypot(*off.max(axis=0))):.3g} mm ({100 * frac:.0f} % of the layer) "
                f"off the display ({w:g} × {h:g} mm); more than {100 * LEAVE_FRACTION:.0f} % is "
                "not a placement error a re-solve can absorb (check the units: mm, degrees, "
                "percent)")


# ---------------------------------------------------------------------------- files

_MISALIGNMENT = Schema({"dx_mm": Float(default=0.0), "dy_mm": Float(default=0.0),
                        "rotation_deg": Float(default=0.0), "scale_pct": Float(default=0.0)},
                       what="misalignment")

_SHEET = Schema({
    "sheet": Int(min=0, required=True),
    "misalignment": Table(schema=_MISALIGNMENT, nullable=True, required=True),
    "name": Str(),
    "status": Str(),
    # written by check-alignment, not used here
    "uncertainty": Field(nullable=True), "photo_spread": Field(nullable=True),
    "markers_found": Field(), "markers_total": Field(), "correction": Field(),
}, what="sheet entry")

_STACK_RECORD = Schema({"layers": Int(min=1, required=True),
                        "layer_size_mm": List(item=Float(min=0, min_open=True), length=2,
                                              required=True)},
                       what="display record")

#: ``alignment.json`` (:meth:`calibration.alignment.AlignmentReport.to_dict` and the keys the
#: command adds) or a hand-written file of ``sheets`` only; every other key is refused.
POSE_SCHEMA = Schema({
    "sheets": List(item=Table(schema=_SHEET), min_length=1, required=True),
    "display": Table(schema=_STACK_RECORD),
    # the rest of check-alignment's report: accepted as written, not used
    **{k: Field(nullable=True) for k in (
        "units", "reference_sheet", "tolerance", "camera", "rms_px", "fit_quality",
        "warnings", "stack", "refraction", "photos", "notes", "result", "fiducials",
        "stack_source", "comparison", "compared_sheets", "printer_response")},
}, what="pose file (alignment.json)", format="layered3d-alignment", format_required=False,
    version=1, error=PoseError,
    hint="write it with `layered3d check-alignment`, or by hand as {\"sheets\": [{\"sheet\": "
    "1, \"misalignment\": {\"dx_mm\": 0.4, \"dy_mm\": -0.25, \"rotation_deg\": 0.3, "
    "\"scale_pct\": 0}}]}")

_NAME = re.compile(r"^layer (\d+)(?: sheet ([a-z]))?$")


@dataclass(frozen=True)
class PoseFile:
    """A checked pose file.

    Attributes
    ----------
    poses
        One :class:`LayerPose` per layer of the display (identity where the file has none).
    measured
        The layers (0-based) the file gives a pose for.
    notes
        What people should know (layers not measured, copies averaged).
    source
        The file.
    """

    poses: tuple[LayerPose, ...]
    measured: tuple[int, ...]
    notes: tuple[str, ...]
    source: str


def _layer_of(entry: dict[str, Any], source: str, where: str) -> int:
    """The layer (0-based) of a sheet entry: from its ``name`` (``"layer 2"``, ``"layer 2
    sheet b"``) where it has one, checked against its index, else the index itself."""
    index = int(entry["sheet"])
    name = entry.get("name")
    if name is None:
        return index
    m = _NAME.match(name)
    if m is None:
        raise PoseError(f"{source}: '{where}.name' must read 'layer K' or 'layer K sheet X', "
                        f"got {name!r}")
    layer = int(m.group(1)) - 1
    if m.group(2) is None and layer != index:
        raise PoseError(f"{source}: '{where}' is sheet {index} but named {name!r}: sheet "
                        f"indices count from 0 at the backlight (as in alignment.json), so "
                        f"layer {layer + 1} is sheet {layer}")
    return layer


def load_poses(source: str | os.PathLike[str] | dict[str, Any], display: Display,
               name: str = "<memory>") -> PoseFile:
    """Read and check a pose file for ``display``.

    Parameters
    ----------
    source
        ``alignment.json`` from ``layered3d check-alignment``, a hand-written JSON or TOML
        file holding ``sheets``, or such a table already parsed (named ``name``).
    display
        The display the poses are for (layer count and size are checked).

    Raises
    ------
    PoseError
        Naming the file and the cause: not a pose file, unknown keys, non-finite numbers, a
        sheet the display does not have, a file of another stack (layer count or size), a
        sheet reported unreliable, copies of one layer at different poses, a pose that moves
        its sheet off the display.
    """
    src = str(source) if isinstance(source, str | os.PathLike) else name
    try:
        data = load(source if not isinstance(source, dict) else dict(source), POSE_SCHEMA,
                    name=name)
    except SidecarError as exc:  # the reader's syntax errors (a missing file is an OSError)
        raise PoseError(str(exc)) from None
    record = data.get("display")
    if record is not None:
        _check_record(record, display, src)
    elif data.get("fiducials") and isinstance(data["fiducials"], str):
        _check_sidecar(Path(data["fiducials"]), display, src)
    from_report = data.get("format") == "layered3d-alignment"
    by_layer: dict[int, list[tuple[int, LayerPose]]] = {}
    notes: list[str] = []
    seen: set[int] = set()
    for k, entry in enumerate(data["sheets"]):
        where = f"sheets[{k}]"
        index = int(entry["sheet"])
        if index in seen:
            raise PoseError(f"{src}: sheet {index} is listed twice")
        seen.add(index)
        layer = _layer_of(entry, src, where)
        if layer >= display.layers:
            raise PoseError(f"{src}: '{where}' gives a pose for layer {layer + 1} (sheet "
                            f"{index}) but the display has {display.layers} layers (sheets "
                            f"count from 0 at the backlight): a pose file of another stack?")
        status = entry.get("status")
        if status == "unreliable":
            raise PoseError(f"{src}: layer {layer + 1} (sheet {index}) is reported unreliable "
                            "(the stack model did not fit its markers); measure it again "
                            "before re-solving around it")
        mis = entry["misalignment"]
        if mis is None:
            notes.append(f"layer {layer + 1} (sheet {index}) was not measured "
                         f"({status or 'no misalignment'}): taken as placed exactly")
            continue
        try:
            pose = LayerPose.from_dict(mis)
        except ValueError as exc:
            raise PoseError(f"{src}: '{where}.misalignment': {exc}") from None
        by_layer.setdefault(layer, []).append((index, pose))
    if from_report:
        layers_in_file = {_layer_of(e, src, f"sheets[{k}]") for k, e in enumerate(data["sheets"])}
        if len(layers_in_file) != display.layers:
            raise PoseError(f"{src}: the alignment report describes a stack of "
                            f"{len(layers_in_file)} layers but the display has {display.layers}: "
                            "a pose file of another stack")
    poses = [LayerPose()] * display.layers
    for layer, found in sorted(by_layer.items()):
        poses[layer] = _one_pose(found, layer, src, notes)
    check_on_display(display, poses, src)
    return PoseFile(tuple(poses), tuple(sorted(by_layer)), tuple(notes), src)


def _one_pose(found: list[tuple[int, LayerPose]], layer: int, source: str,
              notes: list[str]) -> LayerPose:
    """The pose of a layer from its sheets: one, or the mean of two copies that agree (double
    printing) within 0.05 mm and 0.05°."""
    if len(found) == 1:
        return found[0][1]
    v = np.array([[p.dx_mm, p.dy_mm, p.rotation_deg, p.scale] for _, p in found])
    spread = v.max(axis=0) - v.min(axis=0)
    if spread[0] > 0.05 or spread[1] > 0.05 or spread[2] > 0.05:
        sheets = ", ".join(str(i) for i, _ in found)
        raise PoseError(f"{source}: the copies of layer {layer + 1} (sheets {sheets}) lie at "
                        f"different poses ({'; '.join(p.describe() for _, p in found)}); the "
                        "model holds one pose per layer: align the copies to each other first")
    mean = v.mean(axis=0)
    notes.append(f"layer {layer + 1}: the pose of its {len(found)} copies averaged")
    return LayerPose(*(float(x) for x in mean))


def _check_record(record: dict[str, Any], display: Display, source: str) -> None:
    layers = int(record["layers"])
    h, w = (float(v) for v in record["layer_size_mm"])
    if layers != display.layers:
        raise PoseError(f"{source}: measured on a stack of {layers} layers but the display has "
                        f"{display.layers}: a pose file of another stack")
    if max(abs(h - display.height_mm), abs(w - display.width_mm)) > SIZE_TOLERANCE_MM:
        raise PoseError(f"{source}: measured on {w:g} × {h:g} mm layers (width × height) but "
                        f"the display's are {display.width_mm:g} × {display.height_mm:g} mm: "
                        "a pose file of another stack")


def _check_sidecar(path: Path, display: Display, source: str) -> None:
    """Compare the layer size of the fiducial sidecar an older ``alignment.json`` names, where
    that file can still be read."""
    try:
        meta = read_document(path)
        h, w = (float(v) for v in meta["layer_size_mm"])
    except (OSError, ValueError, KeyError, TypeError):
        return  # moved or renamed since: the sheet checks below still apply
    _check_record({"layers": display.layers, "layer_size_mm": [h, w]}, display, source)


def parse_layers(text: str, layers: int, option: str = "--fixed") -> tuple[int, ...]:
    """Layers named as people count them (``"1,2"``, ``"1-3"``, 1 = nearest the backlight)
    as sorted 0-based indices; ``ValueError`` naming ``option`` for anything else."""
    out: set[int] = set()
    for part in str(text).split(","):
        p = part.strip()
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", p)
        if m is None:
            raise ValueError(f"{option}: {text!r} must list layers as 1,2 or 1-3 (1 = nearest "
                             "the backlight)")
        lo = int(m.group(1))
        hi = int(m.group(2) or lo)
        if lo < 1 or hi > layers or hi < lo:
            raise ValueError(f"{option}: {p!r} names layers outside 1–{layers} (the display has "
                             f"{layers} layers, 1 = nearest the backlight)")
        out.update(range(lo - 1, hi))
    return tuple(sorted(out))
