"""Per-layer misalignment from fiducial detections: camera poses and a joint least-squares fit.

For every photo the camera pose comes from the reference sheet's markers (``solvePnP``, IPPE
then Levenberg–Marquardt; through a refracting stack, refined on the reprojection error of the
refraction model, see :func:`initial_pose`). Then one least-squares problem holds every photo's pose and every
other sheet's misalignment (offset, rotation, scale, shared by all photos) and, per photo, the
detector's corner bias (sub-pixel corners of a blurred marker land a fraction of a pixel outward
or inward of the true corner, the same for every marker); the residuals are detected minus
predicted marker corners (:func:`calibration.geometry.predict_fiducials`, which
knows each sheet's depth, so parallax is modelled, not mistaken for misalignment; with a
refracting stack in the layout it traces every ray through the cover and spacers). The
reference sheet is fixed (misalignment zero): the others are measured relative to it.
Uncertainties come from the Jacobian at the solution, scaled by the residual variance.

Markers another sheet's mask or markers lie across in a photo (:mod:`calibration.occlusion`,
traced from the fitted pose) and outliers (robust sigma, worst first) are left out and the fit
redone; :attr:`JointFit.left_out` says which and why.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.optimize import least_squares

from calibration.camera import CameraModel
from calibration.errors import FiducialError
from calibration.geometry import Misalignment, Pose, predict_fiducials, world_points
from calibration.occlusion import occluded_markers, occlusion_margin_mm
from calibration.stack_layout import StackLayout

#: Each sheet needs this many distinct markers to fit its offset, rotation and scale.
MIN_MARKERS = 2
#: A marker whose worst corner misses the fit by more than ``OUTLIER_SIGMAS`` robust standard
#: deviations of the corner residuals (1.4826 × their median absolute value), and by more than
#: :data:`OUTLIER_MIN_PX`, is mis-detected: it is left out and the fit redone, worst first.
OUTLIER_SIGMAS = 5.0
OUTLIER_MIN_PX = 0.5
#: At most this fraction of the markers (and at least 5) are left out as outliers per fit.
MAX_OUTLIER_FRACTION = 0.2


#: Relative forward-difference step of the fit's Jacobian (scipy's ``2-point`` default).
_FD_STEP = float(np.sqrt(np.finfo(np.float64).eps))


@dataclass(frozen=True)
class PhotoObservation:
    """Markers found in one photo, split by sheet.

    Attributes
    ----------
    name
        The photo (for messages).
    by_sheet
        ``sheet -> {id: (4, 2) detected corners (px)}``.
    unknown_ids
        Detected ids that the stack's layout does not list.
    """

    name: str
    by_sheet: dict[int, dict[int, np.ndarray]]
    unknown_ids: tuple[int, ...] = ()

    def count(self, sheet: int) -> int:
        """Markers of ``sheet`` in this photo."""
        return len(self.by_sheet.get(sheet, {}))


def assign_markers(layout: StackLayout, detected: Mapping[int, np.ndarray],
                   name: str) -> PhotoObservation:
    """Split detected markers by sheet; raise when none belongs to this stack.

    Raises
    ------
    FiducialError
        No markers at all, or only ids the layout does not list (a different stack).
    """
    owner = layout.owner_of()
    ids = sorted(owner)
    listed = f"ids {ids[0]}–{ids[-1]}" if ids else "no ids"
    if not detected:
        raise FiducialError(
            f"{name}: no fiducial markers found (the stack's sidecar {layout.source} lists "
            f"{len(ids)} {layout.dictionary} markers, {listed}). Check that the backlight is "
            "on, the photo is sharp and not over-exposed, and the border around the masks "
            "is in the frame.")
    by_sheet: dict[int, dict[int, np.ndarray]] = {}
    unknown = []
    for mid, c in detected.items():
        s = owner.get(int(mid))
        if s is None:
            unknown.append(int(mid))
        else:
            by_sheet.setdefault(s, {})[int(mid)] = np.asarray(c, np.float64).reshape(4, 2)
    if not by_sheet:
        raise FiducialError(
            f"{name}: found {len(unknown)} markers (ids {sorted(unknown)[:12]}) but none of "
            f"them belongs to this stack ({layout.source}: {listed}). Is this a photo of a "
            "different stack, or the sidecar of another print? Pass the sidecar written with "
            "the PDF you printed (--fiducials).")
    return PhotoObservation(name, by_sheet, tuple(sorted(unknown)))


def initial_pose(camera: CameraModel, layout: StackLayout, obs: PhotoObservation,
                 sheet: int) -> Pose:
    """Pose from one sheet's markers alone (it is assumed aligned).

    ``solvePnP`` (IPPE, then Levenberg–Marquardt) on the markers at the sheet's depth. When the
    stack refracts (:attr:`StackLayout.refraction`: the sheet may lie behind a cover and
    spacers), ``solvePnP`` starts from the sheet's paraxial apparent depth and the pose is then
    refined by least squares on the reprojection error through the exact refraction model
    (:func:`calibration.geometry.predict_fiducials`).
    """
    s = layout.sheet(sheet)
    refraction = layout.refraction
    ids = sorted(obs.by_sheet[sheet])
    pts = np.concatenate([s.markers[i] for i in ids])
    z_start = s.z_mm if refraction is None else refraction.optical_z(s.z_mm)
    obj = world_points(pts, z_start)
    img = np.concatenate([obs.by_sheet[sheet][i] for i in ids])
    ok, rvec, tvec = cv2.solvePnP(obj, img, camera.matrix, camera.distortion,
                                  flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise FiducialError(f"{obs.name}: solvePnP failed on {s.name}'s {len(ids)} markers")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.matrix, camera.distortion, rvec, tvec)
    pose = Pose(rvec.ravel(), tvec.ravel())
    front = s.z_mm if refraction is None else refraction.front_mm
    if pose.centre_stack()[2] <= front:
        raise FiducialError(f"{obs.name}: the pose from {s.name} puts the camera behind the "
                            "stack; the markers are probably mis-detected")
    if refraction is not None:
        def reprojection(v: np.ndarray) -> np.ndarray:
            return (predict_fiducials(camera, Pose.from_vector(v), pts, s.z_mm,
                                      refraction=refraction) - img).ravel()

        sol = least_squares(reprojection, pose.vector(), method="lm")
        pose = Pose.from_vector(sol.x)
        if pose.centre_stack()[2] <= front:
            raise FiducialError(f"{obs.name}: the pose from {s.name} through the stack's "
                                "slabs puts the camera behind the stack; the markers are "
                                "probably mis-detected")
    return pose


@dataclass(frozen=True)
class LeftOut:
    """A detected marker the fit did not use.

    Attributes
    ----------
    photo, sheet, marker
        Where (photo name), whose (sheet index) and which (id).
    reason
        ``"occluded"`` (another sheet's mask or markers lie across its lines of sight) or
        ``"outlier"`` (its corners miss the fit by many robust sigmas).
    detail
        In words: what hides it, or by how much it missed.
    residual_px
        Its worst corner's residual in the fit that left it out (px).
    """

    photo: str
    sheet: int
    marker: int
    reason: str
    detail: str
    residual_px: float


@dataclass(frozen=True)
class JointFit:
    """Result of :func:`fit_misalignments`.

    Attributes
    ----------
    poses
        One pose per photo used (same order as ``photos``).
    misalignment, sigma
        ``sheet -> Misalignment`` and its standard errors (the reference sheet: zeros).
    rms_px
        RMS of the corner residuals (2-D distance); per photo in ``photo_rms_px``, per sheet in
        ``sheet_rms_px``.
    corner_bias_px
        Per photo, the detector's corner bias (px, positive outward from the marker centre).
    residuals_px
        ``(photo, sheet, id) -> (4, 2)`` residual (detected − predicted).
    left_out
        Markers the fit did not use (occluded, outliers).
    noise_px
        Robust standard deviation of one residual component (px).
    """

    reference: int
    photos: tuple[str, ...]
    poses: tuple[Pose, ...]
    misalignment: dict[int, Misalignment]
    sigma: dict[int, Misalignment]
    rms_px: float
    photo_rms_px: tuple[float, ...]
    corners: dict[int, int]
    residuals_px: dict[tuple[int, int, int], np.ndarray] = field(repr=False)
    left_out: tuple[LeftOut, ...] = ()
    corner_bias_px: tuple[float, ...] = ()
    sheet_rms_px: dict[int, float] = field(default_factory=dict)
    noise_px: float = 0.0


def _without(o: PhotoObservation, sheet: int, mid: int) -> PhotoObservation:
    kept = {sh: dict(v) for sh, v in o.by_sheet.items()}
    del kept[sheet][mid]
    return PhotoObservation(o.name, {sh: v for sh, v in kept.items() if v}, o.unknown_ids)


def without_left_out(o: PhotoObservation, left_out: Sequence[LeftOut]) -> PhotoObservation:
    """``o`` without the markers ``left_out`` lists for its photo."""
    gone = {(lo.sheet, lo.marker) for lo in left_out if lo.photo == o.name}
    kept = {sh: {m: c for m, c in v.items() if (sh, m) not in gone}
            for sh, v in o.by_sheet.items()}
    return PhotoObservation(o.name, {sh: v for sh, v in kept.items() if v}, o.unknown_ids)


def _can_drop(obs: Sequence[PhotoObservation], k: int, sheet: int, mid: int,
              reference: int) -> bool:
    """Whether leaving marker ``mid`` of ``sheet`` out of photo ``k`` keeps the fit possible:
    the reference keeps :data:`MIN_MARKERS` in that photo, another sheet over all photos."""
    if sheet == reference:
        return obs[k].count(sheet) > MIN_MARKERS
    others = {m for j, o in enumerate(obs) for m in o.by_sheet.get(sheet, {})
              if not (j == k and m == mid)}
    return len(others) >= MIN_MARKERS


def robust_sigma(residuals: Sequence[np.ndarray]) -> float:
    """1.4826 × the median absolute residual component: the standard deviation of Gaussian
    corner noise, unmoved by a few outliers."""
    r = np.concatenate([np.abs(np.ravel(v)) for v in residuals]) if residuals else np.zeros(1)
    return float(1.4826 * np.median(r))


def fit_misalignments(camera: CameraModel, layout: StackLayout,
                      observations: Sequence[PhotoObservation], reference: int,
                      sheets: Sequence[int]) -> JointFit:
    """Fit every photo's pose and every sheet's misalignment jointly, leaving out occluded
    and outlier markers.

    1. One fit with every detected marker.
    2. *Occluded* markers — those whose lines of sight (the marker grown by
       :data:`calibration.occlusion.OCCLUSION_MARGIN_CELLS` of a cell) meet another sheet's
       mask or markers, traced from the fitted pose with the fitted misalignments — are left
       out and the fit redone.
    3. *Outliers*: while the worst marker's worst corner misses by more than
       :data:`OUTLIER_SIGMAS` robust sigmas (:func:`robust_sigma`) and
       :data:`OUTLIER_MIN_PX`, it is left out and the fit redone (at most
       :data:`MAX_OUTLIER_FRACTION` of the markers).

    A marker is only left out while its sheet keeps :data:`MIN_MARKERS` markers (the reference:
    in that photo).

    Parameters
    ----------
    camera
        Intrinsics (the same for all photos).
    layout
        The stack.
    observations
        Photos in which ``reference`` has at least :data:`MIN_MARKERS` markers.
    reference
        The sheet whose misalignment is fixed at zero.
    sheets
        The other sheets to fit (each with enough markers over all photos).
    """
    obs = list(observations)
    left: list[LeftOut] = []
    fit = fit_once(camera, layout, obs, reference, sheets)
    margin = occlusion_margin_mm(layout)
    dropped = False
    for k in range(len(obs)):
        hidden = occluded_markers(fit.poses[k].centre_stack(), layout, fit.misalignment, margin)
        for (sheet, mid), why in sorted(hidden.items()):
            if (k, sheet, mid) not in fit.residuals_px or not _can_drop(obs, k, sheet, mid,
                                                                        reference):
                continue  # not in this fit, or needed
            r = fit.residuals_px[(k, sheet, mid)]
            left.append(LeftOut(obs[k].name, sheet, mid, "occluded", f"behind {why}",
                                float(np.max(np.hypot(r[:, 0], r[:, 1])))))
            obs[k] = _without(obs[k], sheet, mid)
            dropped = True
    if dropped:
        fit = fit_once(camera, layout, obs, reference, sheets)
    budget = max(5, int(MAX_OUTLIER_FRACTION * len(fit.residuals_px)))
    outliers = 0
    while outliers < budget:
        sigma = robust_sigma(list(fit.residuals_px.values()))
        limit = max(OUTLIER_MIN_PX, OUTLIER_SIGMAS * sigma)
        worst = {key: float(np.max(np.hypot(r[:, 0], r[:, 1])))
                 for key, r in fit.residuals_px.items()}
        bad = None
        for key in sorted(worst, key=worst.__getitem__, reverse=True):
            if worst[key] <= limit:
                break
            if _can_drop(obs, *key, reference):
                bad = key
                break
        if bad is None:
            break
        k, sheet, mid = bad
        left.append(LeftOut(obs[k].name, sheet, mid, "outlier",
                            f"a corner off by {worst[bad]:.2f} px ({worst[bad] / sigma:.0f} "
                            f"robust sigmas of {sigma:.2f} px)", worst[bad]))
        obs[k] = _without(obs[k], sheet, mid)
        outliers += 1
        fit = fit_once(camera, layout, obs, reference, sheets)
    return replace(fit, left_out=tuple(left))


def fit_once(camera: CameraModel, layout: StackLayout,
              observations: Sequence[PhotoObservation], reference: int,
              sheets: Sequence[int]) -> JointFit:
    """One joint least-squares fit of :func:`fit_misalignments`: every marker of
    ``observations`` used, none left out."""
    centre = layout.mask_centre_mm
    refraction = layout.refraction
    poses0 = [initial_pose(camera, layout, o, reference) for o in observations]
    free = [s for s in sheets if s != reference]
    n_obs = len(observations)
    n_p = 7 * n_obs  # pose (6) and corner bias (1) per photo
    # every (photo, sheet, id) term
    terms = [(k, s, mid) for k, o in enumerate(observations) for s in [reference, *free]
             for mid in sorted(o.by_sheet.get(s, {}))]
    obs_px = np.concatenate([observations[k].by_sheet[s][mid].ravel() for k, s, mid in terms])
    x0 = np.concatenate([np.concatenate([np.append(p.vector(), 0.0) for p in poses0]),
                         np.zeros(4 * len(free))])
    # rotation in degrees and scale as a fraction are badly scaled against mm: fit in units
    # of 0.01 deg and 1e-4 (these scales only condition the problem)
    unit = np.concatenate([np.ones(n_p), np.tile([1.0, 1.0, 0.01, 1e-4], len(free))])

    def unpack(x: np.ndarray) -> tuple[list[Pose], np.ndarray, dict[int, Misalignment]]:
        v = x * unit
        poses = [Pose.from_vector(v[7 * k:7 * k + 6]) for k in range(n_obs)]
        bias = v[6:n_p:7]
        mis = {s: Misalignment.from_vector(v[n_p + 4 * j:n_p + 4 * j + 4])
               for j, s in enumerate(free)}
        return poses, bias, mis

    # group the terms by (photo, sheet), in order, for one projectPoints call each; the points
    # do not depend on the unknowns, so they are gathered once
    groups: list[tuple[int, int, list[int]]] = []
    for k, s, mid in terms:
        if not groups or groups[-1][:2] != (k, s):
            groups.append((k, s, []))
        groups[-1][2].append(mid)
    group_points = [(k, s, layout.sheet(s).z_mm,
                     np.concatenate([layout.sheet(s).markers[m] for m in mids]))
                    for k, s, mids in groups]

    # rows of every group in the residual vector and the unknowns it depends on: its photo's
    # pose and bias, and its sheet's misalignment
    spans, params = [], []
    pos = 0
    for k, s, _, pts in group_points:
        spans.append(slice(pos, pos + 2 * len(pts)))
        pos += 2 * len(pts)
        own = list(range(7 * k, 7 * k + 7))
        if s in free:
            j = free.index(s)
            own += list(range(n_p + 4 * j, n_p + 4 * j + 4))
        params.append(np.asarray(own))

    def predict_group(g: int, x: np.ndarray) -> np.ndarray:
        _, s, z_mm, pts = group_points[g]
        v = x[params[g]] * unit[params[g]]
        mis = Misalignment.from_vector(v[7:]) if s in free else None
        pred = predict_fiducials(camera, Pose.from_vector(v[:6]), pts, z_mm, mis, centre,
                                 refraction).reshape(-1, 4, 2)
        # the detector's corner bias: along each corner's direction from the marker centre
        out_dir = pred - pred.mean(axis=1, keepdims=True)
        out_dir /= np.maximum(np.linalg.norm(out_dir, axis=2, keepdims=True), 1e-12)
        return (pred + v[6] * out_dir).ravel()

    def residuals(x: np.ndarray) -> np.ndarray:
        out = np.empty_like(obs_px)
        for g, span in enumerate(spans):
            out[span] = predict_group(g, x)
        return out - obs_px

    def jacobian(x: np.ndarray) -> np.ndarray:
        """Forward differences, group by group over the unknowns each group depends on (the
        same steps as scipy's ``2-point``; the other entries are exactly zero)."""
        jac = np.zeros((obs_px.size, x.size))
        for g, span in enumerate(spans):
            base = predict_group(g, x)
            for i in params[g]:
                h = _FD_STEP * max(1.0, abs(float(x[i])))
                xh = x.copy()
                xh[i] += h
                jac[span, i] = (predict_group(g, xh) - base) / (xh[i] - x[i])
        return jac

    sol = least_squares(residuals, x0 / unit, jac=jacobian, method="lm", x_scale=1.0)
    r = sol.fun
    poses, bias, mis = unpack(sol.x)
    dof = max(1, r.size - sol.x.size)
    s2 = float(r @ r) / dof
    jtj = sol.jac.T @ sol.jac
    try:
        cov = np.linalg.inv(jtj) * s2
        sd = np.sqrt(np.clip(np.diag(cov), 0, None)) * unit
    except np.linalg.LinAlgError:
        sd = np.full(sol.x.size, np.inf)
    sigma = {s: Misalignment.from_vector(sd[n_p + 4 * j:n_p + 4 * j + 4])
             for j, s in enumerate(free)}
    mis[reference] = Misalignment()
    sigma[reference] = Misalignment()
    res_terms: dict[tuple[int, int, int], np.ndarray] = {}
    per_photo: list[list[float]] = [[] for _ in observations]
    per_sheet: dict[int, list[float]] = {}
    for n, key in enumerate(terms):
        rr = r[8 * n:8 * n + 8].reshape(4, 2)
        res_terms[key] = rr
        sq = (rr ** 2).sum(axis=1).tolist()
        per_photo[key[0]].extend(sq)
        per_sheet.setdefault(key[1], []).extend(sq)
    corners = {s: sum(1 for t in terms if t[1] == s) * 4 for s in [reference, *free]}
    return JointFit(
        reference=reference,
        photos=tuple(o.name for o in observations),
        poses=tuple(poses),
        misalignment=mis,
        sigma=sigma,
        rms_px=float(np.sqrt(np.mean(r ** 2) * 2)),
        photo_rms_px=tuple(float(np.sqrt(np.mean(v))) if v else 0.0 for v in per_photo),
        corners=corners,
        residuals_px=res_terms,
        corner_bias_px=tuple(float(b) for b in bias),
        sheet_rms_px={s: float(np.sqrt(np.mean(v))) for s, v in per_sheet.items()},
        noise_px=robust_sigma(list(res_terms.values())),
    )
