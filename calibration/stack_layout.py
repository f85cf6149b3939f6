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

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from calibration.errors import FiducialError
from calibration.geometry import Slabs
from fab.fiducials import DICTIONARY_NAME
from fab.mask_pdf import FIDUCIAL_SCHEMA
from optimize.sidecar import read_document, validate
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
        """The sheet with index ``index`` (its ``sheet``: a layout may hold some sheets only,
        e.g. those mounted so far)."""
        if 0 <= index < len(self.sheets) and self.sheets[index].sheet == index:
            return self.sheets[index]
        for s in self.sheets:
            if s.sheet == index:
                return s
        raise KeyError(f"the stack has no sheet {index}")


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
    """Build a :class:`StackLayout` from sidecar JSON content (checked against
    :data:`fab.mask_pdf.FIDUCIAL_SCHEMA`, then for consistency)."""
    d = validate(data, FIDUCIAL_SCHEMA, source, FiducialError)
    h, w = d["layer_size_mm"]
    sheets = []
    seen: set[int] = set()
    for s in d["sheets"]:
        markers = {}
        for m in s["markers"]:
            mid = m["id"]
            if mid in seen:
                raise _fail(source, f"marker id {mid} appears on two sheets")
            seen.add(mid)
            markers[mid] = np.asarray(m["corners_mm"], dtype=np.float64)
        sheets.append(SheetMarkers(s["sheet"], s["layer"], s["copy"], s["label"], s["z_mm"],
                                   markers))
    if [s.sheet for s in sheets] != list(range(len(sheets))):
        raise _fail(source, "sheets must be numbered 0, 1, 2, ... in order")
    stack = None
    if d.get("stack") is not None:
        try:
            stack = Stack.from_dict(d["stack"], source, "stack")
        except ValueError as exc:
            raise FiducialError(str(exc)) from None
    keep = d.get("keep_out")
    return StackLayout(tuple(sheets), (h, w), d["marker_size_mm"], source, stack=stack,
                       keep_out_deg=None if keep is None else keep["view_angle_deg"],
                       margin_mm=None if keep is None else keep["detection_margin_mm"])


def load_layout(path: str | os.PathLike[str]) -> StackLayout:
    """Read a fiducial sidecar (``masks.fiducials.json``).

    Raises
    ------
    FileNotFoundError
        When there is no such file.
    FiducialError
        Naming the file and the key for a malformed or inconsistent sidecar.
    """
    return parse_layout(read_document(path, "json", FiducialError), str(path))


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
