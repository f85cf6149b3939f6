"""ArUco fiducials: marker bit patterns and their slots in the border around a mask.

Every printed sheet of a stack gets its own markers (unique ids) in its own *slots*: squares
in rings around the mask, at the same place on every sheet. A sheet prints markers only in
its own slots and leaves every other slot clear, so in the assembled stack each marker is
seen through clear film on every other layer. Coordinates are in mm in the *layer frame*:
origin at the mask's top-left corner as the viewer sees it, x to the right, y down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from fab.errors import LayoutError

if TYPE_CHECKING:
    import cv2

#: The ArUco dictionary used for layer fiducials and calibration targets.
DICTIONARY_NAME = "DICT_4X4_250"
#: Cells along a marker side, the black border included (4×4 bits + 1-cell border).
MARKER_CELLS = 6


def dictionary() -> cv2.aruco.Dictionary:
    """The OpenCV dictionary of :data:`DICTIONARY_NAME`."""
    import cv2  # here: fab.keepout (the `pdf` command's --help) needs no OpenCV (issue 17)

    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, DICTIONARY_NAME))


@lru_cache(maxsize=512)
def _bits(marker_id: int) -> bytes:
    img = dictionary().generateImageMarker(int(marker_id), MARKER_CELLS)
    return (np.asarray(img) < 128).astype(np.uint8).tobytes()


def marker_bits(marker_id: int) -> np.ndarray:
    """``(6, 6)`` bool array, True where the marker is black (row 0 at the top)."""
    if not 0 <= marker_id < 250:
        raise LayoutError(f"marker id {marker_id} outside {DICTIONARY_NAME} (0..249)")
    return np.frombuffer(_bits(marker_id), dtype=np.uint8).reshape(MARKER_CELLS, -1).astype(bool)


def marker_cell_rects(
    marker_id: int, x: float, y: float, side: float
) -> list[tuple[float, float, float, float]]:
    """Black cells of a marker as rectangles ``(x, y, w, h)`` (y down), row runs merged."""
    bits = marker_bits(marker_id)
    c = side / MARKER_CELLS
    rects = []
    for r in range(MARKER_CELLS):
        row = bits[r]
        j = 0
        while j < MARKER_CELLS:
            if row[j]:
                k = j
                while k < MARKER_CELLS and row[k]:
                    k += 1
                rects.append((x + j * c, y + r * c, (k - j) * c, c))
                j = k
            else:
                j += 1
    return rects


@dataclass(frozen=True)
class Slot:
    """One marker square in the layer frame (mm): top-left ``(x, y)``, side ``side``."""

    index: int
    ring: int
    x: float
    y: float
    side: float

    def corners(self) -> list[tuple[float, float]]:
        """Corners in OpenCV's order as seen by the viewer: TL, TR, BR, BL."""
        s = self.side
        x, y = self.x, self.y
        return [(x, y), (x + s, y), (x + s, y + s), (x, y + s)]


@dataclass(frozen=True)
class FiducialLayout:
    """Marker and cross geometry around one mask, the same for every sheet of a stack.

    Attributes
    ----------
    slots
        All marker squares, in order around the rings (clockwise from the top-left).
    owner
        ``owner[i]`` is the sheet that prints slot ``i`` (marker id ``i``).
    crosses
        Centres of the four corner crosses (layer frame, mm) and their arm length.
    extent
        ``(x0, y0, x1, y1)`` of everything in this layout (mask, rings), layer frame, mm.
    """

    marker_mm: float
    gap_mm: float
    spacing_mm: float
    rings: int
    slots: tuple[Slot, ...]
    owner: tuple[int, ...]
    crosses: tuple[tuple[float, float], ...]
    cross_arm_mm: float
    extent: tuple[float, float, float, float]

    def slots_of(self, sheet: int) -> list[Slot]:
        """The slots (and so the marker ids) printed on ``sheet``."""
        return [s for s, o in zip(self.slots, self.owner) if o == sheet]


def _snap(x: float, pitch: float) -> float:
    return round(x / pitch) * pitch


def _floor(x: float, pitch: float) -> float:
    return math.floor(x / pitch + 1e-9) * pitch


def _ceil(x: float, pitch: float) -> float:
    return math.ceil(x / pitch - 1e-9) * pitch


def _side_positions(start: float, stop: float, m: float, s: float, pitch: float) -> list[float]:
    """Left edges of as many markers of side ``m``, at least ``s`` apart, as fit in [start, stop].

    The markers are spread evenly over the interval (one marker sits in its middle).
    """
    length = stop - start
    n = math.floor((length + s) / (m + s) + 1e-9)
    if n <= 0:
        return []
    if n == 1:
        return [_snap(start + (length - m) / 2, pitch)]
    step = (length - m) / (n - 1)  # >= m + s because n (m + s) <= length + s
    return [_snap(start + i * step, pitch) for i in range(n)]


def fiducial_layout(
    mask_w_mm: float,
    mask_h_mm: float,
    n_sheets: int,
    pitch_mm: float,
    *,
    marker_mm: float = 8.0,
    gap_mm: float = 2.0,
    min_markers: int = 4,
    max_rings: int = 4,
) -> FiducialLayout:
    """Place marker slots in rings around a ``mask_w_mm`` × ``mask_h_mm`` mask.

    Parameters
    ----------
    mask_w_mm, mask_h_mm
        Mask size in mm.
    n_sheets
        Sheets in the stack (layers × sheets per layer); each gets its own slots and ids.
    pitch_mm
        Printer pixel pitch; marker cells and positions snap to whole printer pixels.
    marker_mm
        Requested marker side (snapped to 6 whole printer pixels per cell, at least 1).
    gap_mm
        Clear gap between the mask edge and the first ring.
    min_markers
        Rings are added until every sheet owns at least this many markers.
    max_rings
        Give up (``LayoutError``) beyond this many rings.
    """
    if n_sheets < 1:
        raise LayoutError(f"need at least one sheet, got {n_sheets}")
    if marker_mm <= 0 or gap_mm < 0:
        raise LayoutError(f"marker size must be > 0 and gap >= 0 (got {marker_mm}, {gap_mm})")
    cell = max(1, round(marker_mm / MARKER_CELLS / pitch_mm)) * pitch_mm
    m = MARKER_CELLS * cell
    s = max(2 * cell, _snap(m / 3, pitch_mm))  # quiet zone between neighbouring markers
    gap = _snap(gap_mm, pitch_mm)
    w, h = mask_w_mm, mask_h_mm
    slots: list[Slot] = []
    rings = 0
    for ring in range(1, max_rings + 1):
        rings = ring
        o = gap + (ring - 1) * (m + s)  # distance from the mask edge to this ring
        y_top, y_bot = -o - m, h + o
        x_left, x_right = -o - m, w + o
        # ring 1 keeps its corner squares for the alignment crosses
        lo_x = -o + s if ring == 1 else -o - m
        hi_x = w + o - s if ring == 1 else w + o + m
        top = _side_positions(lo_x, hi_x, m, s, pitch_mm)
        lo_y, hi_y = -o + s, h + o - s
        side = _side_positions(lo_y, hi_y, m, s, pitch_mm)
        # snap away from the mask, so the clear gap never shrinks
        y_top, x_left = _floor(y_top, pitch_mm), _floor(x_left, pitch_mm)
        y_bot, x_right = _ceil(y_bot, pitch_mm), _ceil(x_right, pitch_mm)
        ring_slots = [(x, y_top) for x in top]
        ring_slots += [(x_right, y) for y in side]
        ring_slots += [(x, y_bot) for x in reversed(top)]
        ring_slots += [(x_left, y) for y in reversed(side)]
        for x, y in ring_slots:
            slots.append(Slot(len(slots), ring, x, y, m))
        if len(slots) >= min_markers * n_sheets:
            break
    if len(slots) < min(min_markers, 2) * n_sheets:
        raise LayoutError(
            f"{n_sheets} sheets need {min_markers * n_sheets} fiducials, only {len(slots)} fit "
            f"in {max_rings} rings around a {w:g} x {h:g} mm mask; use smaller markers"
        )
    per_sheet = min(len(slots), 250) // n_sheets  # ids must stay inside the dictionary
    if per_sheet < 2:
        raise LayoutError(
            f"{n_sheets} sheets are too many for {DICTIONARY_NAME}'s 250 fiducial ids"
        )
    slots = slots[: per_sheet * n_sheets]  # a prefix: slot i keeps index i
    owner = tuple(i % n_sheets for i in range(len(slots)))
    c = gap + m / 2
    crosses = ((-c, -c), (w + c, -c), (w + c, h + c), (-c, h + c))
    o = gap + (rings - 1) * (m + s) + m
    return FiducialLayout(
        marker_mm=m,
        gap_mm=gap,
        spacing_mm=s,
        rings=rings,
        slots=tuple(slots),
        owner=owner,
        crosses=crosses,
        cross_arm_mm=0.45 * m,
        extent=(-o, -o, w + o, h + o),
    )
