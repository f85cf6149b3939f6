"""Marker keep-out zones: where a sheet may print nothing but its mask and its own markers.

Seen through the assembled stack, everything printed on one sheet moves against the other
sheets' markers by parallax. A label, a cross or a scale bar that crosses another layer's marker
in a photo hides it from the detector or biases its corners. So for every marker of sheet ``k``
and every other sheet ``j``, the *zone* on sheet ``j`` is the region that any line of sight
through the marker — grown by a detection margin, the quiet zone ArUco needs around it — crosses
on ``j``'s plane, for every viewing direction within a cone of ``view_angle_deg`` about the
normal (any azimuth). A line of sight at air angle ``θ`` moves sideways by
``d · tan(asin(sin θ / n))`` across a slab of thickness ``d`` and index ``n`` (Snell), summed over
the slabs between the two sheets; the cone makes that a disc, so the zone is the marker square
grown by ``margin + parallax[j][k]`` (a rounded square). Labels, crosses, the orientation mark,
the scale bar and the caption of sheet ``j`` stay out of every zone on sheet ``j`` (and of its
own markers' margin).

Coordinates are the layer frame (mm, origin at the mask's top-left as the viewer sees it,
x right, y down).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fab.errors import LayoutError
from fab.fiducials import MARKER_CELLS, FiducialLayout
from optimize.stack import Stack

#: Steepest line of sight (degrees from the sheet normal, in air) the layout keeps clear.
DEFAULT_VIEW_ANGLE_DEG = 30.0

Rect = tuple[float, float, float, float]  # x0, y0, x1, y1 (layer frame, mm)


def lateral_shift_mm(slabs: Sequence[tuple[float, float]], view_angle_deg: float) -> float:
    """Sideways travel of a line of sight at air angle ``view_angle_deg`` across ``slabs``.

    Parameters
    ----------
    slabs
        ``(thickness_mm, index)`` of every slab crossed (air: index 1).
    view_angle_deg
        Angle of the line of sight in air, from the normal.

    Returns
    -------
    float
        ``Σ d · tan(asin(sin θ / n))`` in mm.
    """
    s = math.sin(math.radians(view_angle_deg))
    return float(sum(d * math.tan(math.asin(s / n)) for d, n in slabs))


def layer_parallax_mm(layer_z_mm: Sequence[float], stack: Stack | None,
                      view_angle_deg: float) -> np.ndarray:
    """``(N, N)`` lateral shift between every pair of layers for lines of sight up to
    ``view_angle_deg`` (the spacers of ``stack`` refract; ``None``: air between the depths)."""
    z = [float(v) for v in layer_z_mm]
    n = len(z)
    if stack is not None and stack.layers != n:
        raise LayoutError(f"the stack holds {stack.layers} layers but the display has {n}")
    gaps = ([(g.thickness_mm, g.index) for g in stack.gaps] if stack is not None
            else [(abs(z[i + 1] - z[i]), 1.0) for i in range(n - 1)])
    out = np.zeros((n, n))
    for a in range(n):
        for b in range(a + 1, n):
            out[a, b] = out[b, a] = lateral_shift_mm(gaps[a:b], view_angle_deg)
    return out


def _rect_distance(a: Rect, b: Rect) -> float:
    """Euclidean distance between two axis-aligned rectangles (0 when they touch or overlap)."""
    dx = max(0.0, a[0] - b[2], b[0] - a[2])
    dy = max(0.0, a[1] - b[3], b[1] - a[3])
    return math.hypot(dx, dy)


@dataclass(frozen=True)
class KeepOut:
    """The marker zones of a stack's fiducial layout.

    Attributes
    ----------
    view_angle_deg
        Steepest line of sight kept clear (air, from the normal, any azimuth).
    margin_mm
        Detection margin around every marker (its quiet zone).
    parallax_mm
        ``(S, S)`` lateral shift between every pair of printed sheets (``S`` = sheets; the
        sheets of one layer lie at the same depth).
    slots
        ``(x0, y0, x1, y1, owner)`` of every marker square.
    """

    view_angle_deg: float
    margin_mm: float
    parallax_mm: np.ndarray
    slots: tuple[tuple[float, float, float, float, int], ...]

    @classmethod
    def build(cls, layout: FiducialLayout, sheet_layers: Sequence[int],
              layer_z_mm: Sequence[float], stack: Stack | None,
              view_angle_deg: float = DEFAULT_VIEW_ANGLE_DEG,
              margin_mm: float | None = None) -> KeepOut:
        """Zones of ``layout`` for sheets on layers ``sheet_layers`` at ``layer_z_mm``.

        ``margin_mm`` defaults to one marker cell (the white quiet zone ArUco's detector needs
        around a marker's black border).

        Raises
        ------
        LayoutError
            For an angle outside [0, 90) degrees or a negative margin.
        """
        a = float(view_angle_deg)
        if not (math.isfinite(a) and 0.0 <= a < 90.0):
            raise LayoutError(f"view angle must be in [0, 90) degrees, got {view_angle_deg!r}")
        q = layout.marker_mm / MARKER_CELLS if margin_mm is None else float(margin_mm)
        if not (math.isfinite(q) and q >= 0):
            raise LayoutError(f"detection margin must be >= 0 mm, got {margin_mm!r}")
        per_layer = layer_parallax_mm(layer_z_mm, stack, a)
        idx = np.asarray(sheet_layers, dtype=np.int64)
        slots = tuple((s.x, s.y, s.x + s.side, s.y + s.side, int(o))
                      for s, o in zip(layout.slots, layout.owner))
        return cls(a, q, per_layer[np.ix_(idx, idx)], slots)

    def radius(self, on_sheet: int, owner: int) -> float:
        """How far sheet ``on_sheet`` keeps clear of a marker of sheet ``owner`` (mm)."""
        return self.margin_mm + float(self.parallax_mm[on_sheet, owner])

    def slot_radius(self, owner: int) -> float:
        """The largest :meth:`radius` over every sheet, for a marker of ``owner``: what a
        drawing printed at the same place on every sheet keeps clear of it."""
        return self.margin_mm + float(np.max(self.parallax_mm[:, owner]))

    def clearance(self, rect: Rect, sheet: int | None = None) -> float:
        """Smallest distance from ``rect`` to a zone's edge (negative: inside a zone).

        ``sheet``: the sheet that prints ``rect``; ``None``: a drawing on every sheet.
        """
        best = math.inf
        for x0, y0, x1, y1, owner in self.slots:
            r = self.slot_radius(owner) if sheet is None else self.radius(sheet, owner)
            best = min(best, _rect_distance(rect, (x0, y0, x1, y1)) - r)
        return best

    def extent(self) -> Rect:
        """Bounding box of every zone (the slots grown by :meth:`slot_radius`)."""
        if not self.slots:
            return (0.0, 0.0, 0.0, 0.0)
        r = [self.slot_radius(o) for *_, o in self.slots]
        return (min(s[0] - g for s, g in zip(self.slots, r)),
                min(s[1] - g for s, g in zip(self.slots, r)),
                max(s[2] + g for s, g in zip(self.slots, r)),
                max(s[3] + g for s, g in zip(self.slots, r)))

    def to_dict(self, layer_of_sheet: Sequence[int]) -> dict[str, object]:
        """JSON-ready description for the sidecar."""
        n_layers = max(layer_of_sheet) + 1 if len(layer_of_sheet) else 0
        first = [list(layer_of_sheet).index(k) for k in range(n_layers)]
        return {
            "view_angle_deg": round(self.view_angle_deg, 6),
            "detection_margin_mm": round(self.margin_mm, 6),
            "parallax_mm": [[round(float(self.parallax_mm[a, b]), 6) for b in first]
                            for a in first],
            "rule": "a sheet of layer j prints nothing but its mask and markers within "
                    "detection_margin_mm + parallax_mm[j][k] of a marker of another sheet on "
                    "layer k (parallax: lines of sight up to view_angle_deg from the normal, "
                    "refracted by the spacers between the two layers)",
            "extent_mm": [round(v, 6) for v in self.extent()],
        }
