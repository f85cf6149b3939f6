"""Stack geometry for the camera: poses, per-layer misalignment, where fiducials appear.

Frames
------
Layer frame (mm): origin at the mask's top-left as the viewer sees it, ``x`` right, ``y`` down
(the fiducial sidecar's frame). The stack's ``z`` grows toward the viewer (layer 0 nearest the
backlight). That frame is left-handed, so OpenCV's (right-handed) *world* frame used for the
pose is ``(x, y, -z)``: a camera in front of the display looking at it has ``R ≈ I``.

Misalignment of a sheet: a point ``p`` printed at layer-frame position ``p`` lies at
``c + (1 + scale) R(rotation) (p - c) + offset`` in the stack, ``c`` the mask centre. With ``y``
down, a positive rotation turns ``x`` toward ``y``: **clockwise** as the viewer sees it.

:func:`predict_fiducials` is the one place that maps stack points at a depth to pixels; a
refraction model for glass spacers (issue 9) plugs in there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from calibration.camera import CameraModel


@dataclass(frozen=True)
class Pose:
    """Camera pose: ``X_cam = R X_world + t`` with OpenCV's Rodrigues ``rvec`` (world frame
    ``(x, y, -z)`` in mm, see the module docstring)."""

    rvec: np.ndarray
    tvec: np.ndarray

    @classmethod
    def from_vector(cls, v: np.ndarray) -> Pose:
        """From ``[rvec, tvec]`` (6,)."""
        v = np.asarray(v, dtype=np.float64)
        return cls(v[:3].copy(), v[3:6].copy())

    def vector(self) -> np.ndarray:
        """``[rvec, tvec]`` (6,)."""
        return np.concatenate([np.ravel(self.rvec), np.ravel(self.tvec)]).astype(np.float64)

    @property
    def rotation(self) -> np.ndarray:
        """``R`` (3, 3)."""
        return cv2.Rodrigues(np.asarray(self.rvec, np.float64).reshape(3, 1))[0]

    def centre_stack(self) -> np.ndarray:
        """Camera centre in the stack's frame ``(x, y, z)`` (layer-frame x, y; z toward viewer)."""
        c = -self.rotation.T @ np.ravel(self.tvec)
        return np.array([c[0], c[1], -c[2]])

    @classmethod
    def looking_at(cls, centre_stack: np.ndarray, target_stack: np.ndarray,
                   roll_deg: float = 0.0) -> Pose:
        """A camera at ``centre_stack`` (x, y, z stack frame) looking at ``target_stack``,
        image ``x`` roughly along the stack's ``x``."""
        c = np.array([centre_stack[0], centre_stack[1], -centre_stack[2]], float)
        t = np.array([target_stack[0], target_stack[1], -target_stack[2]], float)
        zc = t - c
        zc /= np.linalg.norm(zc)
        xc = np.cross([0.0, 1.0, 0.0], zc)  # world y is down, like the image
        xc /= np.linalg.norm(xc)
        yc = np.cross(zc, xc)
        r = np.stack([xc, yc, zc])
        a = math.radians(roll_deg)
        roll = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        r = roll @ r
        rvec = cv2.Rodrigues(r)[0].ravel()
        return cls(rvec, -r @ c)


@dataclass(frozen=True)
class Misalignment:
    """A sheet's placement error relative to the reference sheet.

    Attributes
    ----------
    dx_mm, dy_mm
        Offset, ``x`` right and ``y`` down (mm).
    rotation_deg
        Rotation about the mask centre, positive = clockwise as the viewer sees it.
    scale
        Relative scale error (``0.001`` = 0.1 % too large).
    """

    dx_mm: float = 0.0
    dy_mm: float = 0.0
    rotation_deg: float = 0.0
    scale: float = 0.0

    def vector(self) -> np.ndarray:
        """``[dx, dy, rotation_deg, scale]``."""
        return np.array([self.dx_mm, self.dy_mm, self.rotation_deg, self.scale], np.float64)

    @classmethod
    def from_vector(cls, v: np.ndarray) -> Misalignment:
        """Inverse of :meth:`vector`."""
        return cls(float(v[0]), float(v[1]), float(v[2]), float(v[3]))

    def matrix(self, centre: np.ndarray) -> np.ndarray:
        """``(3, 3)`` homogeneous map from printed layer-frame mm to stack mm."""
        a = math.radians(self.rotation_deg)
        s = 1.0 + self.scale
        r = s * np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        c = np.asarray(centre, np.float64)
        m = np.eye(3)
        m[:2, :2] = r
        m[:2, 2] = c - r @ c + [self.dx_mm, self.dy_mm]
        return m

    def apply(self, points_mm: np.ndarray, centre: np.ndarray) -> np.ndarray:
        """Stack positions of printed layer-frame points ``(M, 2)``."""
        m = self.matrix(centre)
        p = np.asarray(points_mm, np.float64).reshape(-1, 2)
        return p @ m[:2, :2].T + m[:2, 2]


def world_points(points_mm: np.ndarray, z_mm: float) -> np.ndarray:
    """Stack points ``(M, 2)`` at depth ``z_mm`` → OpenCV world points ``(M, 3)``."""
    p = np.asarray(points_mm, np.float64).reshape(-1, 2)
    return np.column_stack([p, np.full(len(p), -float(z_mm))])


def predict_fiducials(camera: CameraModel, pose: Pose, points_mm: np.ndarray, z_mm: float,
                      misalignment: Misalignment | None = None,
                      centre_mm: np.ndarray | None = None) -> np.ndarray:
    """Where printed points of a sheet at depth ``z_mm`` appear in the photo.

    This is the one model of the optics (straight rays through a pinhole with the camera's
    lens distortion); a refraction model for glass spacers belongs here.

    Parameters
    ----------
    camera, pose
        Intrinsics and pose.
    points_mm
        ``(M, 2)`` printed positions in the layer frame.
    z_mm
        The sheet's depth.
    misalignment, centre_mm
        The sheet's misalignment and its pivot (the mask centre); ``None``: none.

    Returns
    -------
    np.ndarray
        ``(M, 2)`` float64 pixel positions (OpenCV convention).
    """
    p = np.asarray(points_mm, np.float64).reshape(-1, 2)
    if misalignment is not None:
        p = misalignment.apply(p, centre_mm if centre_mm is not None else np.zeros(2))
    w = world_points(p, z_mm)
    img, _ = cv2.projectPoints(w, np.ravel(pose.rvec), np.ravel(pose.tvec), camera.matrix,
                               camera.distortion)
    return img.reshape(-1, 2)


def plane_homography(camera: CameraModel, pose: Pose, z_mm: float,
                     misalignment: Misalignment | None = None,
                     centre_mm: np.ndarray | None = None) -> np.ndarray:
    """``(3, 3)`` homography from printed layer-frame mm at depth ``z_mm`` to pixels
    (the distortion-free part of :func:`predict_fiducials`)."""
    r = pose.rotation
    t = np.ravel(pose.tvec)
    h = camera.matrix @ np.column_stack([r[:, 0], r[:, 1], -float(z_mm) * r[:, 2] + t])
    if misalignment is not None:
        h = h @ misalignment.matrix(centre_mm if centre_mm is not None else np.zeros(2))
    return h / h[2, 2]
