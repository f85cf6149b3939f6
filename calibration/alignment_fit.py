"""Per-layer misalignment from fiducial detections: camera poses and a joint least-squares fit.

For every photo the camera pose comes from the reference sheet's markers (``solvePnP``, IPPE
then Levenberg–Marquardt; through a refracting stack, refined on the reprojection error of the
refraction model, see :func:`initial_pose`). Then one least-squares problem holds every photo's pose and every
other sheet's misalignment (offset, rotation, scale, shared by all photos); the residuals are
detected minus predicted marker corners (:func:`calibration.geometry.predict_fiducials`, which
knows each sheet's depth, so parallax is modelled, not mistaken for misalignment; with a
refracting stack in the layout it traces every ray through the cover and spacers). The
reference sheet is fixed (misalignment zero): the others are measured relative to it.
Uncertainties come from the Jacobian at the solution, scaled by the residual variance.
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
from calibration.stack_layout import StackLayout

#: Each sheet needs this many distinct markers to fit its offset, rotation and scale.
MIN_MARKERS = 2
#: A marker whose worst corner misses the fit by more than this many pixels, and by more than
#: :data:`OUTLIER_FACTOR` times the median marker's, is mis-detected (partly covered by
#: another layer's mask or marker, seen through the parallax): it is left out and the fit redone.
OUTLIER_MIN_PX = 2.0
OUTLIER_FACTOR = 6.0
#: At most this many markers are left out per fit.
MAX_REJECTED = 5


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
class JointFit:
    """Result of :func:`fit_misalignments`.

    Attributes
    ----------
    poses
        One pose per photo used (same order as ``photos``).
    misalignment, sigma
        ``sheet -> Misalignment`` and its standard errors (the reference sheet: zeros).
    rms_px
        RMS of the corner residuals; per photo in ``photo_rms_px``.
    residuals_px
        ``(photo, sheet, id) -> (4, 2)`` residual (detected − predicted).
    rejected
        Markers left out as mis-detected: ``(photo name, sheet, id, worst corner residual px
        in the fit that found it)``.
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
    rejected: tuple[tuple[str, int, int, float], ...] = ()


def fit_misalignments(camera: CameraModel, layout: StackLayout,
                      observations: Sequence[PhotoObservation], reference: int,
                      sheets: Sequence[int]) -> JointFit:
    """Fit every photo's pose and every sheet's misalignment jointly, leaving out outliers.

    After each fit the marker with the worst corner residual is left out and the fit redone
    when it misses by more than :data:`OUTLIER_MIN_PX` and :data:`OUTLIER_FACTOR` times the
    median marker's worst corner (a marker partly covered by another layer's mask or marker
    is found, but with a corner off by pixels), as long as its sheet keeps
    :data:`MIN_MARKERS` markers (the reference: in that photo) and at most
    :data:`MAX_REJECTED` markers are left out.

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
    rejected: list[tuple[str, int, int, float]] = []
    while True:
        fit = _fit_once(camera, layout, obs, reference, sheets)
        if len(rejected) >= MAX_REJECTED:
            break
        worst = {key: float(np.max(np.hypot(r[:, 0], r[:, 1])))
                 for key, r in fit.residuals_px.items()}
        limit = max(OUTLIER_MIN_PX, OUTLIER_FACTOR * float(np.median(list(worst.values()))))
        bad = None
        for key in sorted(worst, key=worst.__getitem__, reverse=True):
            if worst[key] <= limit:
                break
            k, sheet, mid = key
            if sheet == reference:
                keeps = obs[k].count(sheet) > MIN_MARKERS
            else:
                keeps = len({m for o in obs for m in o.by_sheet.get(sheet, {}) if m != mid}) \
                    >= MIN_MARKERS
            if keeps:
                bad = key
                break
        if bad is None:
            break
        k, sheet, mid = bad
        rejected.append((obs[k].name, sheet, mid, worst[bad]))
        kept = {sh: dict(v) for sh, v in obs[k].by_sheet.items()}
        del kept[sheet][mid]
        obs[k] = PhotoObservation(obs[k].name, {sh: v for sh, v in kept.items() if v},
                                  obs[k].unknown_ids)
    return replace(fit, rejected=tuple(rejected))


def _fit_once(camera: CameraModel, layout: StackLayout,
              observations: Sequence[PhotoObservation], reference: int,
              sheets: Sequence[int]) -> JointFit:
    """One joint least-squares fit of :func:`fit_misalignments` (every marker used)."""
    centre = layout.mask_centre_mm
    refraction = layout.refraction
    poses0 = [initial_pose(camera, layout, o, reference) for o in observations]
    free = [s for s in sheets if s != reference]
    n_p = 6 * len(observations)
    # every (photo, sheet, id) term
    terms = [(k, s, mid) for k, o in enumerate(observations) for s in [reference, *free]
             for mid in sorted(o.by_sheet.get(s, {}))]
    obs_px = np.concatenate([observations[k].by_sheet[s][mid].ravel() for k, s, mid in terms])
    x0 = np.concatenate([np.concatenate([p.vector() for p in poses0]), np.zeros(4 * len(free))])
    # rotation in degrees and scale as a fraction are badly scaled against mm: fit in units
    # of 0.01 deg and 1e-4 (these scales only condition the problem)
    unit = np.concatenate([np.ones(n_p), np.tile([1.0, 1.0, 0.01, 1e-4], len(free))])

    def unpack(x: np.ndarray) -> tuple[list[Pose], dict[int, Misalignment]]:
        v = x * unit
        poses = [Pose.from_vector(v[6 * k:6 * k + 6]) for k in range(len(observations))]
        mis = {s: Misalignment.from_vector(v[n_p + 4 * j:n_p + 4 * j + 4])
               for j, s in enumerate(free)}
        return poses, mis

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

    def residuals(x: np.ndarray) -> np.ndarray:
        poses, mis = unpack(x)
        out = np.empty_like(obs_px)
        pos = 0
        for k, s, z_mm, pts in group_points:
            pred = predict_fiducials(camera, poses[k], pts, z_mm, mis.get(s), centre, refraction)
            out[pos:pos + pred.size] = pred.ravel()
            pos += pred.size
        return out - obs_px

    sol = least_squares(residuals, x0 / unit, method="lm", x_scale=1.0)
    r = sol.fun
    poses, mis = unpack(sol.x)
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
    for n, key in enumerate(terms):
        rr = r[8 * n:8 * n + 8].reshape(4, 2)
        res_terms[key] = rr
        per_photo[key[0]].extend((rr ** 2).sum(axis=1).tolist())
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
    )
