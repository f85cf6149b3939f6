"""Photo against simulation: the simulated view for the estimated pose, registered, compared.

The simulated view renders the optimised layers (and their printed fiducials) with each
sheet's fitted misalignment for the camera pose the alignment check estimated
(:func:`calibration.render.render_view`). The photo is registered to it in two steps: a
homography from the markers both show (detector biases cancel: the same detector runs on both)
— markers found in only one of the two, markers another sheet's mask or markers lie across
(:func:`calibration.occlusion.occluded_markers`) and outliers (a corner more than 5 robust
sigmas off, worst first) are left out and listed — then ECC refinement *started from that
homography* (ECC from the identity can converge to a wrong answer without complaint); an ECC
result that moves the markers by more than ``max_ecc_shift_px`` away from where the markers put
them is rejected. Exposure and vignetting
are normalised by a smooth (quadratic) gain field fitted over the display area; PSNR and SSIM
are measured there, and a per-pixel difference map is returned.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from calibration.camera import CameraModel
from calibration.errors import CalibrationError
from calibration.geometry import Misalignment, Pose, plane_homography, predict_fiducials
from calibration.markers import detect_markers
from calibration.occlusion import occluded_markers, occlusion_margin_mm
from calibration.render import render_view, stack_textures, texture_resolution
from calibration.stack_layout import StackLayout
from optimize.metrics import error_map, psnr


@dataclass(frozen=True)
class Comparison:
    """Result of :func:`compare_with_simulation` (images linear float32, ``(H, W, C)``)."""

    simulated: np.ndarray = field(repr=False)
    photo_registered: np.ndarray = field(repr=False)
    difference: np.ndarray = field(repr=False)
    region: np.ndarray = field(repr=False)
    psnr_db: float
    ssim: float
    markers_matched: int
    marker_rms_px: float
    ecc_used: bool
    ecc_correlation: float | None
    ecc_shift_px: float | None
    gain_mean: float
    notes: tuple[str, ...] = ()
    homography: np.ndarray = field(default_factory=lambda: np.eye(3), repr=False)
    markers_left_out: tuple[tuple[int, str], ...] = ()

    def summary(self) -> dict[str, object]:
        """JSON-ready numbers."""
        return {
            "psnr_db": round(self.psnr_db, 3), "ssim": round(self.ssim, 5),
            "markers_matched": self.markers_matched,
            "marker_rms_px": round(self.marker_rms_px, 4),
            "ecc_used": self.ecc_used,
            "ecc_correlation": None if self.ecc_correlation is None else
            round(self.ecc_correlation, 5),
            "ecc_shift_px": None if self.ecc_shift_px is None else round(self.ecc_shift_px, 4),
            "exposure_gain": round(self.gain_mean, 5),
            "homography_sim_to_photo": [[float(v) for v in row] for row in self.homography],
            "markers_left_out": [{"id": i, "reason": why} for i, why in self.markers_left_out],
            "notes": list(self.notes),
        }


def undistort_photo(linear: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Remove lens distortion (the simulated view is rendered distortion-free)."""
    if not camera.has_distortion:
        return linear
    out = cv2.undistort(np.ascontiguousarray(linear, np.float32), camera.matrix,
                        camera.distortion)
    return out[..., None] if out.ndim == 2 else out


def simulated_view(camera: CameraModel, pose: Pose, layout: StackLayout, masks: np.ndarray,
                   misalignments: Mapping[int, Misalignment] | None = None,
                   supersample: int = 2) -> np.ndarray:
    """The stack as the camera at ``pose`` sees it, linear, backlight = 1 (rendered through
    the layout's refracting slabs, if any)."""
    ppm = texture_resolution(camera, pose, supersample, tuple(layout.mask_centre_mm))
    planes = stack_textures(layout, masks, ppm, dict(misalignments or {}))
    return render_view(camera, pose, planes, supersample=supersample,
                       refraction=layout.refraction)


def display_region(camera: CameraModel, pose: Pose, layout: StackLayout,
                   misalignments: Mapping[int, Misalignment] | None = None,
                   erode_px: int = 4) -> np.ndarray:
    """``(H, W)`` bool: pixels where every sheet's mask area is seen (the display)."""
    w, h = camera.image_size
    region: np.ndarray = np.ones((h, w), np.uint8)
    hm, wm = layout.layer_size_mm
    refraction = layout.refraction
    if refraction is None:
        outline = np.array([[0, 0], [wm, 0], [wm, hm], [0, hm]], np.float64)
    else:  # through refracting slabs straight edges bow slightly: trace points along them
        a = np.linspace(0.0, 1.0, 17)[:-1, None]
        outline = np.concatenate([a * [wm, 0], [wm, 0] + a * [0, hm],
                                  [wm, hm] - a * [wm, 0], [0, hm] - a * [0, hm]])
    # the simulated view has no lens distortion
    flat = None if refraction is None else replace(camera, distortion=np.zeros(5))
    for s in layout.sheets:
        mis = (misalignments or {}).get(s.sheet)
        if flat is None:
            hom = plane_homography(camera, pose, s.z_mm, mis, layout.mask_centre_mm)
            quad = cv2.perspectiveTransform(outline.reshape(-1, 1, 2), hom).reshape(-1, 2)
        else:
            quad = predict_fiducials(flat, pose, outline, s.z_mm, mis, layout.mask_centre_mm,
                                     refraction)
        one = np.zeros((h, w), np.uint8)
        if refraction is None:
            cv2.fillConvexPoly(one, np.rint(quad).astype(np.int32), 1)
        else:
            cv2.fillPoly(one, [np.rint(quad).astype(np.int32).reshape(-1, 1, 2)], 1)
        region &= one
    if erode_px > 0:
        region = cv2.erode(region, np.ones((2 * erode_px + 1,) * 2, np.uint8))
    return region.astype(bool)


def ssim(a: np.ndarray, b: np.ndarray, region: np.ndarray | None = None,
         sigma: float = 1.5, peak: float = 1.0) -> float:
    """Mean structural similarity (Wang et al. 2004, Gaussian window σ 1.5) of two grey images,
    averaged over ``region`` (all pixels when ``None``)."""
    x = np.asarray(a, np.float64)
    y = np.asarray(b, np.float64)
    c1, c2 = (0.01 * peak) ** 2, (0.03 * peak) ** 2

    def blur(v: np.ndarray) -> np.ndarray:
        return cv2.GaussianBlur(v, (0, 0), sigma)

    mx, my = blur(x), blur(y)
    vx = blur(x * x) - mx * mx
    vy = blur(y * y) - my * my
    cxy = blur(x * y) - mx * my
    m = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    sel = m if region is None else m[region]
    if sel.size == 0:
        raise CalibrationError("SSIM over an empty region")
    return float(np.mean(sel))


def _grey(img: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(img.mean(axis=2) if img.ndim == 3 else img, np.float32)


def gain_basis(h: int, w: int, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """The quadratic basis of the smooth gain at pixels ``(ys, xs)`` of an ``h × w`` image:
    ``(1, u, v, u², uv, v²)`` with ``u, v`` in [−1, 1] from the centre, on a new last axis."""
    u = (xs - w / 2) / (w / 2)
    v = (ys - h / 2) / (h / 2)
    return np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=-1).astype(np.float64)


def fit_gain(photo: np.ndarray, sim: np.ndarray, region: np.ndarray) -> np.ndarray:
    """Smooth gain ``g(x, y)`` (quadratic in x, y) with ``photo ≈ g · sim`` over ``region``."""
    h, w = region.shape
    yy, xx = np.mgrid[0:h, 0:w]
    basis = gain_basis(h, w, yy, xx)
    ps, ss = _grey(photo).astype(np.float64), _grey(sim).astype(np.float64)
    sel = region & (ss > 1e-3)
    if sel.sum() < 50:
        raise CalibrationError("too few display pixels to normalise the exposure")
    a = basis[sel] * ss[sel][:, None]
    coef, *_ = np.linalg.lstsq(a, ps[sel], rcond=None)
    g = basis @ coef
    return np.clip(g, 1e-3, None).astype(np.float32)


def compare_with_simulation(
    photo_linear: np.ndarray,
    camera: CameraModel,
    pose: Pose,
    layout: StackLayout,
    masks: np.ndarray,
    misalignments: Mapping[int, Misalignment] | None = None,
    *,
    ecc_iterations: int = 60,
    max_ecc_shift_px: float = 3.0,
) -> Comparison:
    """Render the simulated view, register the photo to it, normalise exposure, compare.

    Parameters
    ----------
    photo_linear
        ``(H, W, C)`` linear photo (:func:`calibration.photo.decode`).
    camera, pose
        Intrinsics and the pose from the alignment check.
    layout, masks
        The stack's fiducials and the optimised layers ``(N, H, W, C)``.
    misalignments
        Fitted misalignment per sheet (so the simulation shows the stack as assembled).
    ecc_iterations, max_ecc_shift_px
        ECC refinement budget and the largest accepted move away from the markers' answer.

    Raises
    ------
    CalibrationError
        When fewer than 2 usable markers are seen in both images (no homography).
    """
    notes: list[str] = []
    camera.check_image(photo_linear.shape, "photo")
    photo = undistort_photo(np.asarray(photo_linear, np.float32), camera)
    sim = simulated_view(camera, pose, layout, masks, misalignments)
    if photo.shape[2] != sim.shape[2]:
        if photo.shape[2] == 3:
            photo = photo.mean(axis=2, keepdims=True)
        else:
            sim = sim.mean(axis=2, keepdims=True)
    top = float(np.percentile(photo, 99.5)) or 1.0
    det_p = detect_markers(photo / top)
    det_s = detect_markers(sim)
    hom, common, left_out = register_markers(det_s, det_p, layout, pose, misalignments)
    src = np.concatenate([det_s[i] for i in common])
    dst = np.concatenate([det_p[i] for i in common])
    proj = cv2.perspectiveTransform(src.reshape(-1, 1, 2), hom).reshape(-1, 2)
    marker_rms = float(np.sqrt(np.mean(np.sum((proj - dst) ** 2, axis=1))))
    region = display_region(camera, pose, layout, misalignments)
    warp = hom.astype(np.float32)
    ecc_used, rho, shift = False, None, None
    try:
        tmpl = _grey(sim)
        inp = _grey(photo / top)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(ecc_iterations), 1e-6)
        # OpenCV's stub wants an inputMask with gaussFiltSize; None (no mask) is accepted
        rho, ecc_warp = cv2.findTransformECC(  # type: ignore[call-overload]
            tmpl, inp, warp.copy(), cv2.MOTION_HOMOGRAPHY, crit, None, 5)
        moved = cv2.perspectiveTransform(src.reshape(-1, 1, 2), ecc_warp.astype(np.float64))
        shift = float(np.max(np.linalg.norm(moved.reshape(-1, 2) - proj, axis=1)))
        if shift <= max_ecc_shift_px:
            warp, ecc_used = ecc_warp, True
        else:
            notes.append(f"ECC moved the markers by {shift:.1f} px from the marker homography; "
                         "rejected (kept the marker registration)")
    except cv2.error as exc:
        notes.append(f"ECC did not converge ({str(exc).strip().splitlines()[-1][:80]}); "
                     "kept the marker registration")
    w, h = camera.image_size
    reg = cv2.warpPerspective(photo, warp.astype(np.float64), (w, h),
                              flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if reg.ndim == 2:
        reg = reg[..., None]
    gain = fit_gain(reg, sim, region)
    norm = np.clip(reg / gain[..., None], 0.0, 1.0).astype(np.float32)
    simc = np.clip(sim, 0.0, 1.0)
    diff = error_map(norm, simc)
    diff[~region] = 0.0
    value_psnr = psnr(norm[region], simc[region])
    value_ssim = ssim(_grey(norm), _grey(simc), region)
    return Comparison(simc, norm, diff.astype(np.float32), region, value_psnr, value_ssim,
                      len(common), marker_rms, ecc_used,
                      None if rho is None else float(rho), shift, float(gain[region].mean()),
                      tuple(notes), np.asarray(warp, np.float64), left_out)


#: A marker whose worst corner misses the marker homography by more than this many robust
#: sigmas (and :data:`REGISTRATION_MIN_PX`) is left out of the registration.
REGISTRATION_SIGMAS = 5.0
REGISTRATION_MIN_PX = 0.5


def register_markers(det_sim: Mapping[int, np.ndarray], det_photo: Mapping[int, np.ndarray],
                     layout: StackLayout, pose: Pose,
                     misalignments: Mapping[int, Misalignment] | None = None,
                     ) -> tuple[np.ndarray, list[int], tuple[tuple[int, str], ...]]:
    """Homography simulation → photo from the markers both show, occluded and outlier markers
    left out.

    Returns
    -------
    homography, used, left_out
        The ``(3, 3)`` homography, the marker ids it uses and ``(id, reason)`` of every marker
        of the stack that it does not use (not detected in the photo or the simulation,
        occluded by another sheet, or an outlier).

    Raises
    ------
    CalibrationError
        When fewer than 2 markers remain (no homography).
    """
    owner = layout.owner_of()
    left: list[tuple[int, str]] = []
    for i in sorted(set(det_sim) - set(det_photo)):
        if i in owner:
            left.append((i, "not detected in the photo (covered, out of frame or unreadable)"))
    for i in sorted(set(det_photo) - set(det_sim)):
        if i in owner:
            left.append((i, "not detected in the simulated view"))
    hidden = occluded_markers(pose.centre_stack(), layout, misalignments,
                              occlusion_margin_mm(layout))
    hidden_ids = {mid: why for (_, mid), why in hidden.items()}
    common = sorted(i for i in set(det_sim) & set(det_photo) if i in owner)
    if len(common) - len(set(common) & set(hidden_ids)) >= 4:  # enough left without them
        for i in common:
            if i in hidden_ids:
                left.append((i, f"occluded: behind {hidden_ids[i]}"))
        common = [i for i in common if i not in hidden_ids]
    if len(common) < 2:
        raise CalibrationError(
            f"only {len(common)} markers seen in both the photo and the simulated view; "
            "cannot register them (is the pose from the alignment check for this photo?)")

    def fit(ids: list[int]) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        src = np.concatenate([det_sim[i] for i in ids])
        dst = np.concatenate([det_photo[i] for i in ids])
        h, _ = cv2.findHomography(src, dst, 0)
        if h is None:
            raise CalibrationError("the marker homography between photo and simulation failed")
        return h, {i: cv2.perspectiveTransform(det_sim[i].reshape(-1, 1, 2), h).reshape(-1, 2)
                   - det_photo[i] for i in ids}

    hom, res = fit(common)
    while len(common) > 4:
        sigma = float(1.4826 * np.median(np.abs(np.concatenate([r.ravel()
                                                                for r in res.values()]))))
        worst = {i: float(np.max(np.hypot(r[:, 0], r[:, 1]))) for i, r in res.items()}
        bad = max(worst, key=worst.__getitem__)
        if worst[bad] <= max(REGISTRATION_MIN_PX, REGISTRATION_SIGMAS * sigma):
            break
        left.append((bad, f"outlier: a corner off by {worst[bad]:.2f} px"))
        common = [i for i in common if i != bad]
        hom, res = fit(common)
    return hom, common, tuple(sorted(left))
