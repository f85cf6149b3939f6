"""The assembled stack as the calibration sees it: sheets, depths and fiducial corners.

Read from the fiducial sidecar that ``layered3d pdf`` writes (``masks.fiducials.json``, see
``fab/README.md``). Marker corners are in the *layer frame* (mm, origin at the mask's top-left
as the viewer sees it, x right, y down); ``z_mm`` grows toward the viewer.

A sidecar written for a display with a stack (glass or acrylic spacers, a cover plate) records
it under ``"stack"`` (:meth:`optimize.stack.Stack.to_dict`); :attr:`StackLayout.refraction`
turns it into the slabs the alignment check traces rays through. Older sidecars, and displays
without a stack, have none: straight rays, as in air.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from calibration.errors import FiducialError
from calibration.geometry import Slabs
from fab.fiducials import DICTIONARY_NAME
from fab.mask_pdf import SIDECAR_FORMAT
from optimize.stack import Stack


@dataclass(frozen=True)
class SheetMarkers:
    """One printed sheet of the stack and its markers.

    Attributes
    ----------
    sheet
        Index in the sidecar (0 = nearest the backlight).
    layer, copy
        Layer index (0-based) and copy (0, or 0/1 with double printing).
    label
        The label printed on the sheet (``"2/4"``, ``"2/4 b"``).
    z_mm
        Depth of the sheet.
    markers
        ``id -> (4, 2)`` corners in the layer frame (mm).
    """

    sheet: int
    layer: int
    copy: int
    label: str
    z_mm: float
    markers: dict[int, np.ndarray]

    @property
    def name(self) -> str:
        """Plain-words name, 1-based as printed: ``"layer 2"`` or ``"layer 2 sheet b"``."""
        parts = self.label.split()
        base = f"layer {self.layer + 1}"
        return base + (f" sheet {parts[1]}" if len(parts) > 1 else "")


@dataclass(frozen=True)
class StackLayout:
    """Every sheet of a stack with its fiducials, and the display's stack (``None``: air).

    ``keep_out_deg`` and ``margin_mm`` come from the sidecar's ``keep_out`` (see
    ``fab/README.md``): the print keeps its labels, crosses and scale bar out of every other
    sheet's marker zones for lines of sight up to ``keep_out_deg``, with a detection margin of
    ``margin_mm`` around each marker. ``None``: an older sidecar (no such promise; margin one
    marker cell).
    """

    sheets: tuple[SheetMarkers, ...]
    layer_size_mm: tuple[float, float]
    marker_size_mm: float
    source: str
    dictionary: str = DICTIONARY_NAME
    stack: Stack | None = None
    keep_out_deg: float | None = None
    margin_mm: float | None = None

    def __post_init__(self) -> None:
        if self.stack is not None:
            check_stack(self, self.stack, self.source)

    @property
    def detection_margin_mm(self) -> float:
        """Clear margin a marker needs around it to be detected unbiased (mm)."""
        return self.margin_mm if self.margin_mm is not None else self.marker_size_mm / 6.0

    @property
    def layer_depths_mm(self) -> tuple[float, ...]:
        """Depth of every layer, back to front (from its sheets)."""
        by_layer = {s.layer: s.z_mm for s in self.sheets}
        return tuple(by_layer[k] for k in sorted(by_layer))

    @property
    def refraction(self) -> Slabs | None:
        """The refracting slabs in front of and between the sheets (``None``: none, or all air)."""
        return Slabs.from_stack(self.stack, self.layer_depths_mm)

    def with_stack(self, stack: Stack | None) -> StackLayout:
        """The same layout with another stack (checked against the sheets' depths)."""
        return replace(self, stack=stack)

    @property
    def mask_centre_mm(self) -> np.ndarray:
        """Centre of the mask in the layer frame ``(x, y)``: the pivot of rotation and scale."""
        h, w = self.layer_size_mm
        return np.array([w / 2, h / 2])

    def owner_of(self) -> dict[int, int]:
        """``marker id -> sheet index``."""
        return {i: s.sheet for s in self.sheets for i in s.markers}

    def sheet(self, index: int) -> SheetMarkers:
        """The sheet with index ``index``."""
        return self.sheets[index]


def _fail(where: str, msg: str) -> FiducialError:
    return FiducialError(f"{where}: {msg}")


def check_stack(layout: StackLayout, stack: Stack, where: str) -> None:
    """Raise :class:`FiducialError` unless ``stack`` holds the layout's layers at its depths.

    The stack must hold as many layers as the sheets use, and each gap must be the distance
    between the depths of its two layers (to 1 µm; the sidecar rounds depths to 1 nm).
    """
    layers = sorted({s.layer for s in layout.sheets})
    if layers != list(range(len(layers))):
        raise _fail(where, f"sheets use layers {[k + 1 for k in layers]}, not 1..N")
    if stack.layers != len(layers):
        raise _fail(where, f"the stack holds {stack.layers} layers ({len(stack.gaps)} gaps) but "
                           f"the fiducial layout has {len(layers)}")
    for s in layout.sheets:
        same = [o.z_mm for o in layout.sheets if o.layer == s.layer]
        if max(same) - min(same) > 1e-6:
            raise _fail(where, f"the sheets of layer {s.layer + 1} lie at different depths")
    z = np.asarray([next(o.z_mm for o in layout.sheets if o.layer == k) for k in layers])
    for k, g in enumerate(stack.gaps):
        if abs((z[k + 1] - z[k]) - g.thickness_mm) > 1e-3:
            raise _fail(where, f"stack gap {k + 1} (layer {k + 1} to {k + 2}) is "
                               f"{g.thickness_mm:g} mm but the sheets lie "
                               f"{z[k + 1] - z[k]:g} mm apart")


def parse_layout(data: object, source: str = "<memory>") -> StackLayout:
    """Build a :class:`StackLayout` from sidecar JSON content (validated)."""
    if not isinstance(data, dict) or data.get("format") != SIDECAR_FORMAT:
        raise _fail(source, f"not a fiducial sidecar (format must be {SIDECAR_FORMAT!r}; "
                            "`layered3d pdf` writes it next to the PDF)")
    if data.get("dictionary") != DICTIONARY_NAME:
        raise _fail(source, f"dictionary {data.get('dictionary')!r} is not {DICTIONARY_NAME}")
    try:
        h, w = (float(v) for v in data["layer_size_mm"])
        msize = float(data["marker_size_mm"])
        raw = data["sheets"]
    except (KeyError, TypeError, ValueError) as exc:
        raise _fail(source, f"missing or malformed key {exc}") from None
    if not all(np.isfinite(v) and v > 0 for v in (h, w, msize)):
        raise _fail(source, f"layer_size_mm {[h, w]} and marker_size_mm {msize:g} must be "
                            "finite and > 0")
    sheets = []
    seen: set[int] = set()
    for k, s in enumerate(raw):
        try:
            markers = {}
            for m in s["markers"]:
                mid = int(m["id"])
                c = np.asarray(m["corners_mm"], dtype=np.float64)
                if c.shape != (4, 2) or not np.all(np.isfinite(c)):
                    raise _fail(source, f"sheets[{k}] marker {mid}: corners_mm must be 4 x 2")
                if mid in seen:
                    raise _fail(source, f"marker id {mid} appears on two sheets")
                seen.add(mid)
                markers[mid] = c
            sheets.append(SheetMarkers(int(s.get("sheet", k)), int(s["layer"]),
                                       int(s.get("copy", 0)), str(s.get("label", "")),
                                       float(s["z_mm"]), markers))
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, FiducialError):
                raise
            raise _fail(source, f"sheets[{k}]: missing or malformed key {exc}") from None
    if not sheets:
        raise _fail(source, "lists no sheets")
    if [s.sheet for s in sheets] != list(range(len(sheets))):
        raise _fail(source, "sheets must be numbered 0, 1, 2, ... in order")
    stack = None
    if data.get("stack") is not None:
        try:
            stack = Stack.from_dict(data["stack"])
        except ValueError as exc:
            raise _fail(source, f"stack: {exc}") from None
    keep_deg = margin = None
    if data.get("keep_out") is not None:
        try:
            keep = data["keep_out"]
            keep_deg = float(keep["view_angle_deg"])
            margin = float(keep["detection_margin_mm"])
        except (KeyError, TypeError, ValueError) as exc:
            raise _fail(source, f"keep_out: missing or malformed key {exc}") from None
        if not (np.isfinite(keep_deg) and 0 <= keep_deg < 90 and np.isfinite(margin)
                and margin >= 0):
            raise _fail(source, f"keep_out: view_angle_deg must be in [0, 90) and "
                                f"detection_margin_mm >= 0, got {keep_deg:g} and {margin:g}")
    return StackLayout(tuple(sheets), (h, w), msize, source, stack=stack, keep_out_deg=keep_deg,
                       margin_mm=margin)


def load_layout(path: str | os.PathLike[str]) -> StackLayout:
    """Read a fiducial sidecar (``masks.fiducials.json``)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise _fail(str(p), f"not valid JSON ({exc})") from None
    return parse_layout(data, str(p))


def find_sidecar(result_dir: str | os.PathLike[str]) -> Path:
    """The fiducial sidecar next to a result: ``masks.fiducials.json`` or the only
    ``*.fiducials.json`` in ``result_dir``.

    Raises
    ------
    FileNotFoundError
        Naming the folder and saying how to pass the sidecar.
    """
    d = Path(result_dir)
    default = d / "masks.fiducials.json"
    if default.is_file():
        return default
    found = sorted(d.glob("*.fiducials.json"))
    if len(found) == 1:
        return found[0]
    what = "none" if not found else ", ".join(p.name for p in found)
    raise FileNotFoundError(
        f"{d}: no single fiducial sidecar (*.fiducials.json) found ({what}); pass the one "
        "`layered3d pdf` wrote next to the printed PDF with --fiducials")
