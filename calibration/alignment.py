"""Camera-based alignment check of an assembled stack: photos in, per-layer misalignment out.

:func:`check_alignment` detects every sheet's fiducials in each photo (sub-pixel ArUco corners
on the linearised photo), estimates each camera pose from the reference sheet, fits every
other sheet's offset, rotation and scale with parallax modelled — and refraction in the
stack's spacers and cover, when the layout has a stack — (see
:mod:`calibration.alignment_fit`), combines all photos into one estimate with its uncertainty
and says what to do in plain words. Layers that are not found are reported as such; the
others still get results.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calibration.alignment_fit import (
    MIN_MARKERS,
    JointFit,
    PhotoObservation,
    assign_markers,
    fit_misalignments,
)
from calibration.camera import CameraModel
from calibration.errors import FiducialError
from calibration.geometry import Misalignment
from calibration.markers import detect_markers
from calibration.photo import decode
from calibration.stack_layout import StackLayout
from optimize.stack import Stack


@dataclass(frozen=True)
class Tolerance:
    """Verdict limits: offset (mm, each axis), rotation (degrees), scale (percent)."""

    offset_mm: float = 0.1
    rotation_deg: float = 0.1
    scale_pct: float = 0.2

    def __post_init__(self) -> None:
        for name in ("offset_mm", "rotation_deg", "scale_pct"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v > 0):
                raise ValueError(f"tolerance {name} must be a number > 0, got {v!r}")


@dataclass(frozen=True)
class SheetResult:
    """What the check says about one sheet.

    ``status`` is ``"reference"``, ``"ok"``, ``"out of tolerance"`` or ``"not found"``.
    """

    sheet: int
    name: str
    status: str
    misalignment: Misalignment | None
    sigma: Misalignment | None
    spread: Misalignment | None
    markers_found: int
    markers_total: int
    advice: str


@dataclass(frozen=True)
class AlignmentReport:
    """Result of :func:`check_alignment`."""

    reference: int
    sheets: tuple[SheetResult, ...]
    fit: JointFit
    per_photo: tuple[JointFit | None, ...]
    observations: tuple[PhotoObservation, ...]
    photos: tuple[str, ...]
    notes: tuple[str, ...]
    tolerance: Tolerance
    camera: CameraModel
    detections: tuple[dict[int, np.ndarray], ...] = field(repr=False)
    stack: Stack | None = None

    def corrections(self) -> list[str]:
        """One line per sheet in plain words."""
        return [s.advice for s in self.sheets]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready content of ``alignment.json``."""
        def mis(m: Misalignment | None) -> dict[str, float] | None:
            if m is None:
                return None
            return {"dx_mm": _r(m.dx_mm), "dy_mm": _r(m.dy_mm),
                    "rotation_deg": _r(m.rotation_deg), "scale_pct": _r(100 * m.scale)}

        photos = []
        for k, name in enumerate(self.photos):
            entry: dict[str, Any] = {"photo": name}
            if name in self.fit.photos:
                j = self.fit.photos.index(name)
                pose = self.fit.poses[j]
                c = pose.centre_stack()
                entry.update({
                    "used": True,
                    "rms_px": _r(self.fit.photo_rms_px[j]),
                    "camera_position_mm": [_r(v) for v in c],
                    "rvec": [_r(v, 8) for v in np.ravel(pose.rvec)],
                    "tvec_mm": [_r(v) for v in np.ravel(pose.tvec)],
                })
            else:
                entry["used"] = False
            single = self.per_photo[k]
            if single is not None:
                entry["per_sheet"] = {str(s): mis(m) for s, m in single.misalignment.items()}
            obs = self.observations[k] if k < len(self.observations) else None
            if obs is not None:
                entry["markers_found"] = {str(s): len(v) for s, v in obs.by_sheet.items()}
                entry["unknown_ids"] = list(obs.unknown_ids)
            photos.append(entry)
        return {
            "format": "layered3d-alignment", "version": 1,
            "units": {"offset": "mm (x right, y down, as the viewer sees the stack)",
                      "rotation": "degrees, positive = clockwise as the viewer sees it",
                      "scale": "percent, positive = printed too large"},
            "reference_sheet": self.reference,
            "tolerance": {"offset_mm": self.tolerance.offset_mm,
                          "rotation_deg": self.tolerance.rotation_deg,
                          "scale_pct": self.tolerance.scale_pct},
            "camera": {"source": self.camera.source, "approximate": self.camera.approximate,
                       "image_size_px": list(self.camera.image_size)},
            "rms_px": _r(self.fit.rms_px),
            "stack": None if self.stack is None else self.stack.to_dict(),
            "refraction": self.stack is not None and not self.stack.is_air,
            "sheets": [{
                "sheet": s.sheet, "name": s.name, "status": s.status,
                "misalignment": mis(s.misalignment), "uncertainty": mis(s.sigma),
                "photo_spread": mis(s.spread),
                "markers_found": s.markers_found, "markers_total": s.markers_total,
                "correction": s.advice,
            } for s in self.sheets],
            "photos": photos,
            "notes": list(self.notes),
        }


def _r(x: float, nd: int = 5) -> float:
    v = float(x)
    if not np.isfinite(v):
        raise ValueError(f"non-finite value {v} in the alignment result")
    return round(v, nd)


def detect_in_photo(image: np.ndarray, encoding: str = "srgb") -> dict[int, np.ndarray]:
    """Markers in a photo, detected on its linearised values (the camera's tone curve would
    otherwise shift blurred edges and bias the corners)."""
    lin = decode(image, encoding)
    top = float(np.percentile(lin, 99.5))
    return detect_markers(lin / top if top > 0 else lin)


def plain_words(name: str, m: Misalignment, tol: Tolerance, sigma: Misalignment | None) -> str:
    """The correction to make, e.g. ``"layer 3: move 0.21 mm left, rotate 0.08° clockwise"``.

    The misalignment is where the sheet *is*; the correction moves it back.
    """
    parts = []
    if abs(m.dx_mm) >= tol.offset_mm / 2:
        parts.append(f"move {abs(m.dx_mm):.2f} mm {'left' if m.dx_mm > 0 else 'right'}")
    if abs(m.dy_mm) >= tol.offset_mm / 2:
        parts.append(f"move {abs(m.dy_mm):.2f} mm {'up' if m.dy_mm > 0 else 'down'}")
    if abs(m.rotation_deg) >= tol.rotation_deg / 2:
        way = "counter-clockwise" if m.rotation_deg > 0 else "clockwise"
        parts.append(f"rotate {abs(m.rotation_deg):.2f}° {way}")
    scale = ""
    if abs(100 * m.scale) >= tol.scale_pct:
        scale = (f"; printed {abs(100 * m.scale):.2f} % too {'large' if m.scale > 0 else 'small'}"
                 " (check the printer's scaling with the scale bar; moving cannot fix it)")
    if within(m, tol):
        parts = [f"within tolerance (x {m.dx_mm:+.3f} mm, y {m.dy_mm:+.3f} mm, "
                 f"{m.rotation_deg:+.3f}°)"]
        scale = ""
    elif not parts:
        parts = ["offset and rotation within tolerance"]
    text = f"{name}: " + ", ".join(parts) + scale
    if sigma is not None and max(sigma.dx_mm, sigma.dy_mm) > tol.offset_mm / 2:
        text += f" (uncertain: ±{max(sigma.dx_mm, sigma.dy_mm):.2f} mm; add photos)"
    return text


def within(m: Misalignment, tol: Tolerance) -> bool:
    """True when offset, rotation and scale are all inside the tolerance."""
    return (abs(m.dx_mm) <= tol.offset_mm and abs(m.dy_mm) <= tol.offset_mm
            and abs(m.rotation_deg) <= tol.rotation_deg and abs(100 * m.scale) <= tol.scale_pct)


def check_alignment(
    photos: Sequence[tuple[str, np.ndarray]],
    camera: CameraModel,
    layout: StackLayout,
    *,
    encoding: str = "srgb",
    reference: int = 0,
    tolerance: Tolerance | None = None,
    progress: Callable[[str], None] | None = None,
) -> AlignmentReport:
    """Measure each sheet's misalignment from photos of the lit stack.

    Parameters
    ----------
    photos
        ``(name, pixels)`` pairs: uint8/uint16 grey or RGB, as read by
        :func:`calibration.photo.read_photo`.
    camera
        Intrinsics; every photo must have the size they were calibrated for.
    layout
        The stack's fiducial layout (the sidecar of the printed PDF), with the display's stack
        (:attr:`StackLayout.stack`): through glass or acrylic spacers every ray is traced with
        Snell's law, for the poses and for every sheet's fit.
    encoding
        How the photos encode light (``srgb``, ``linear``, ``gamma:G``).
    reference
        Sheet whose position defines "aligned" (default 0, nearest the backlight). When it is
        not found, the sheet with the most markers is used instead (said in ``notes``).
    tolerance
        Verdict limits.
    progress
        Called with a short message per step.

    Raises
    ------
    FiducialError
        No usable markers in any photo, or ids that do not belong to this stack.
    CameraModelError
        A photo whose size does not fit the intrinsics.
    """
    tol = tolerance or Tolerance()
    say = progress or (lambda _msg: None)
    if not photos:
        raise ValueError("check_alignment needs at least one photo")
    if not 0 <= reference < len(layout.sheets):
        raise ValueError(f"reference sheet {reference} is not in the stack "
                         f"(sheets 0–{len(layout.sheets) - 1})")
    notes: list[str] = []
    if camera.approximate:
        notes.append(f"camera intrinsics are approximate ({camera.note or camera.source}); "
                     "calibrate the camera for exact results")
    observations: list[PhotoObservation] = []
    detections = []
    for name, img in photos:
        camera.check_image(img.shape, name)
        say(f"detecting fiducials in {name}")
        det = detect_in_photo(img, encoding)
        detections.append(det)
        obs = assign_markers(layout, det, name)
        if obs.unknown_ids:
            notes.append(f"{name}: ignored {len(obs.unknown_ids)} markers that are not in the "
                         f"sidecar (ids {list(obs.unknown_ids)[:8]})")
        observations.append(obs)
    ref = reference
    if not any(o.count(ref) >= MIN_MARKERS for o in observations):
        counts = {s.sheet: sum(o.count(s.sheet) for o in observations) for s in layout.sheets}
        best = max(counts, key=lambda s: counts[s])
        if counts[best] < MIN_MARKERS:
            raise FiducialError(
                f"{', '.join(n for n, _ in photos)}: fewer than {MIN_MARKERS} markers of any "
                "one layer found; cannot estimate the camera pose. Photograph the whole stack "
                "with its border, sharp and well exposed.")
        notes.append(f"reference {layout.sheet(ref).name} not found (fewer than {MIN_MARKERS} "
                     f"markers in every photo); offsets are relative to "
                     f"{layout.sheet(best).name} instead")
        ref = best
    used = [o for o in observations if o.count(ref) >= MIN_MARKERS]
    for o in observations:
        if o.count(ref) < MIN_MARKERS:
            notes.append(f"{o.name}: not used (only {o.count(ref)} markers of the reference "
                         f"{layout.sheet(ref).name} found)")
    distinct = {s.sheet: len({mid for o in used for mid in o.by_sheet.get(s.sheet, {})})
                for s in layout.sheets}
    fit_sheets = [s for s, n in distinct.items() if s != ref and n >= MIN_MARKERS]
    say(f"fitting {len(fit_sheets)} sheets over {len(used)} photos")
    fit = fit_misalignments(camera, layout, used, ref, fit_sheets)
    for lo in fit.left_out:
        what = ("occluded" if lo.reason == "occluded" else "an outlier, partly covered or "
                "mis-detected")
        notes.append(f"{lo.photo}: marker {lo.marker} of {layout.sheet(lo.sheet).name} left out "
                     f"({what}: {lo.detail})")
    per_photo: list[JointFit | None] = []
    for o in observations:
        own = [s for s in fit_sheets if o.count(s) >= MIN_MARKERS]
        per_photo.append(fit_misalignments(camera, layout, [o], ref, own)
                         if o in used and len(used) > 1 else None)
    sheets = []
    for s in layout.sheets:
        total = len(s.markers)
        found = distinct.get(s.sheet, 0)
        if s.sheet == ref:
            sheets.append(SheetResult(s.sheet, s.name, "reference", Misalignment(),
                                      Misalignment(), None, found, total,
                                      f"{s.name}: reference (the others are measured against "
                                      "it)"))
            continue
        if s.sheet not in fit.misalignment:
            sheets.append(SheetResult(
                s.sheet, s.name, "not found", None, None, None, found, total,
                f"{s.name}: not measured: {found} of its {total} markers found (needs "
                f"{MIN_MARKERS}); check that nothing covers its border and it is lit"))
            continue
        m, sd = fit.misalignment[s.sheet], fit.sigma[s.sheet]
        singles = [p.misalignment[s.sheet] for p in per_photo
                   if p is not None and s.sheet in p.misalignment]
        spread = None
        if len(singles) >= 2:
            spread = Misalignment.from_vector(np.std([v.vector() for v in singles], axis=0,
                                                     ddof=1))
        ok = within(m, tol)
        sheets.append(SheetResult(s.sheet, s.name, "ok" if ok else "out of tolerance", m, sd,
                                  spread, found, total, plain_words(s.name, m, tol, sd)))
    return AlignmentReport(ref, tuple(sheets), fit, tuple(per_photo), tuple(observations),
                           tuple(n for n, _ in photos), tuple(notes), tol, camera,
                           tuple(detections), layout.stack)
