"""Which markers another layer hides in a photo: lines of sight through the stack.

A marker of sheet ``k`` is seen along the lines of sight from the camera centre through its
square. Where those lines cross another sheet ``j``, that sheet's mask or its own markers may
lie across them (parallax moves them against each other): the marker is then detected with
biased corners or not at all. :func:`occluded_markers` traces, for one camera position, the
marker square grown by a detection margin (the quiet zone the detector needs) to every other
sheet's plane — straight in air, or refracted through the stack's slabs
(:class:`calibration.geometry.Slabs`) — and reports the markers whose lines of sight meet
another sheet's mask or markers. :func:`sight_angles_deg` gives the air angle of the line of
sight to each marker (the mask PDF keeps its labels clear of the markers only up to the angle
recorded in the sidecar).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from calibration.geometry import Misalignment
from calibration.stack_layout import StackLayout

#: Lines of sight through a marker grown by this fraction of a marker cell that meet another
#: sheet's mask or markers make the marker *occluded*: the fit and the registration leave it
#: out (a mask edge that close moves the sub-pixel corners; measured on synthetic photos, a
#: quarter cell leaves out what biases the fit and keeps the rest).
OCCLUSION_MARGIN_CELLS = 0.25


def occlusion_margin_mm(layout: StackLayout) -> float:
    """:data:`OCCLUSION_MARGIN_CELLS` of the layout's marker cell, in mm."""
    return OCCLUSION_MARGIN_CELLS * layout.marker_size_mm / 6.0


def _crossings(camera: np.ndarray, points: np.ndarray, z_from: float, z_to: float,
               layout: StackLayout) -> np.ndarray:
    """Where the lines of sight from ``camera`` (stack frame) to ``points`` ``(M, 2)`` at depth
    ``z_from`` cross depth ``z_to`` (``(M, 2)``, stack frame)."""
    d = points - camera[:2]
    dist = np.hypot(d[:, 0], d[:, 1])
    refraction = layout.refraction
    if refraction is None:
        travel = dist * (camera[2] - z_to) / (camera[2] - z_from)
    else:
        t = refraction.air_tangent(dist, z_from, camera[2])
        travel = refraction.lateral_travel(t, z_to, camera[2])
    unit = np.divide(d, dist[:, None], out=np.zeros_like(d), where=dist[:, None] > 0)
    return camera[:2] + unit * travel[:, None]


def _overlaps(box: np.ndarray, rect: tuple[float, float, float, float]) -> bool:
    return bool(box[0] < rect[2] and box[2] > rect[0] and box[1] < rect[3] and box[3] > rect[1])


def occluded_markers(camera_stack: np.ndarray, layout: StackLayout,
                     misalignments: Mapping[int, Misalignment] | None = None,
                     margin_mm: float | None = None) -> dict[tuple[int, int], str]:
    """Markers that another sheet's mask or markers lie across, seen from ``camera_stack``.

    Parameters
    ----------
    camera_stack
        Camera centre in the stack frame (:meth:`calibration.geometry.Pose.centre_stack`).
    layout
        The stack (depths, marker squares, mask size, refracting slabs).
    misalignments
        Where each sheet really lies (default: aligned).
    margin_mm
        Detection margin around every marker (default: the sidecar's, else one marker cell).

    Returns
    -------
    dict
        ``(sheet, id) -> what hides it`` (e.g. ``"layer 3's mask"``).
    """
    c = np.asarray(camera_stack, np.float64).reshape(3)
    mis = dict(misalignments or {})
    centre = layout.mask_centre_mm
    q = layout.detection_margin_mm if margin_mm is None else float(margin_mm)
    h, w = layout.layer_size_mm
    mask_rect = (0.0, 0.0, float(w), float(h))
    squares = {s.sheet: [(float(m[:, 0].min()), float(m[:, 1].min()), float(m[:, 0].max()),
                          float(m[:, 1].max())) for m in s.markers.values()]
               for s in layout.sheets}
    inverse = {s.sheet: np.linalg.inv(mis[s.sheet].matrix(centre)) if s.sheet in mis
               else np.eye(3) for s in layout.sheets}
    out: dict[tuple[int, int], str] = {}
    for s in layout.sheets:
        m_k = mis.get(s.sheet)
        for mid, corners in s.markers.items():
            lo, hi = corners.min(axis=0) - q, corners.max(axis=0) + q
            grown = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
            pts = grown if m_k is None else m_k.apply(grown, centre)
            for o in layout.sheets:
                if o.sheet == s.sheet:
                    continue
                x = _crossings(c, pts, s.z_mm, o.z_mm, layout)
                printed = x @ inverse[o.sheet][:2, :2].T + inverse[o.sheet][:2, 2]
                box = np.concatenate([printed.min(axis=0), printed.max(axis=0)])
                if _overlaps(box, mask_rect):
                    out[(s.sheet, mid)] = f"{o.name}'s mask"
                    break
                if any(_overlaps(box, r) for r in squares[o.sheet]):
                    out[(s.sheet, mid)] = f"{o.name}'s markers"
                    break
    return out


def sight_angles_deg(camera_stack: np.ndarray, layout: StackLayout) -> dict[tuple[int, int], float]:
    """Air angle (degrees from the normal) of the line of sight to every marker's centre."""
    c = np.asarray(camera_stack, np.float64).reshape(3)
    refraction = layout.refraction
    out = {}
    for s in layout.sheets:
        for mid, corners in s.markers.items():
            p = corners.mean(axis=0)
            dist = float(np.hypot(*(p - c[:2])))
            if refraction is None:
                t = dist / (c[2] - s.z_mm)
            else:
                t = float(refraction.air_tangent(np.array([dist]), s.z_mm, c[2])[0])
            out[(s.sheet, mid)] = float(np.degrees(np.arctan(t)))
    return out
