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

:func:`predict_fiducials` is the one place that maps stack points at a depth to pixels.

Refraction
----------
A display holds its sheets between glass or acrylic plates (:class:`optimize.stack.Stack`).
:class:`Slabs` describes those plates as flat, parallel slabs in the stack frame. A point on a
sheet at depth ``z`` is seen along the ray that leaves the camera centre ``C`` in air, bends at
every slab interface (Snell: ``sin θ_k = sin θ / n_k``, the azimuth kept) and reaches the point.
With the air tangent ``t = tan θ`` the ray's lateral travel from ``C`` down to ``z`` is

    ``D(t) = t · Σ_k L_k / sqrt(n_k² + (n_k² − 1) t²)``

(``L_k`` the vertical path in medium ``k``, air included with ``n = 1``), increasing and concave
in ``t``: :meth:`Slabs.air_tangent` solves ``D(t) = |P − C|`` by Newton's method from the
paraxial start (below the root, so the iterates increase monotonically to it). The photo pixel
is then the projection (with lens distortion, ``cv2.projectPoints``) of the air ray's crossing
with the front surface of the stack. :meth:`Slabs.lateral_travel` is the forward trace the
renderer uses (pixel ray → sheet), an independent evaluation of the same optics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from calibration.camera import CameraModel
from optimize.stack import Stack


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


@dataclass(frozen=True)
class Slabs:
    """Flat refracting slabs parallel to the sheets, in the stack frame (``z`` toward the viewer).

    Attributes
    ----------
    z_low, z_high
        ``(K,)`` back and front faces of every slab (mm).
    index
        ``(K,)`` refractive index of every slab (≥ 1). Everything outside the slabs is air.
    """

    z_low: np.ndarray
    z_high: np.ndarray
    index: np.ndarray

    def __post_init__(self) -> None:
        lo = np.asarray(self.z_low, np.float64).reshape(-1)
        hi = np.asarray(self.z_high, np.float64).reshape(-1)
        n = np.asarray(self.index, np.float64).reshape(-1)
        if not (lo.shape == hi.shape == n.shape) or lo.size == 0:
            raise ValueError("slabs need z_low, z_high and index of one equal, non-zero length")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
            raise ValueError(f"slab faces must be finite with z_high >= z_low, got "
                             f"{lo.tolist()} .. {hi.tolist()}")
        if not (np.all(np.isfinite(n)) and np.all(n >= 1.0)):
            raise ValueError(f"slab indices must be finite numbers >= 1, got {n.tolist()}")
        order = np.argsort(lo)
        lo, hi, n = lo[order], hi[order], n[order]
        if np.any(lo[1:] < hi[:-1] - 1e-9):
            raise ValueError("slabs must not overlap")
        object.__setattr__(self, "z_low", lo)
        object.__setattr__(self, "z_high", hi)
        object.__setattr__(self, "index", n)

    @classmethod
    def from_stack(cls, stack: Stack | None, depths_mm: tuple[float, ...]) -> Slabs | None:
        """The refracting slabs of ``stack`` with its layers at ``depths_mm`` (back to front).

        ``None`` without a stack or when every slab is air (no refraction: straight rays).
        The back slab is left out (no ray from the camera reaches it).
        """
        if stack is None or stack.is_air:
            return None
        lo, hi, n = stack.slabs_z(tuple(float(z) for z in depths_mm))
        return cls(lo, hi, n)

    @property
    def front_mm(self) -> float:
        """``z`` of the front surface (the camera must be in front of it)."""
        return float(self.z_high.max())

    @property
    def is_air(self) -> bool:
        """``True`` when every slab has index 1."""
        return bool(np.all(self.index == 1.0))

    def path_lengths(self, z_mm: float, camera_z_mm: float) -> tuple[np.ndarray, np.ndarray]:
        """Vertical path per medium between depth ``z_mm`` and the camera at ``camera_z_mm``.

        Returns ``(lengths, index)``, each ``(K + 1,)``: the slabs, then air (index 1) for the
        rest of the way.

        Raises
        ------
        ValueError
            If the camera is not in air in front of the stack, or ``z_mm`` is not behind it.
        """
        z, cz = float(z_mm), float(camera_z_mm)
        if not cz > self.front_mm:
            raise ValueError(f"the camera (z = {cz:g} mm) must be in air in front of the stack "
                             f"(front surface at z = {self.front_mm:g} mm)")
        if z > self.front_mm:
            raise ValueError(f"depth {z:g} mm lies in front of the stack's front surface "
                             f"({self.front_mm:g} mm); sheets lie inside the stack")
        inside = np.clip(self.z_high - np.maximum(self.z_low, z), 0.0, None)
        air = (cz - z) - float(inside.sum())
        return np.append(inside, air), np.append(self.index, 1.0)

    def optical_z(self, z_mm: float) -> float:
        """Paraxial apparent depth of ``z_mm`` (each slab an air gap of ``d / n``)."""
        inside = np.clip(self.z_high - np.maximum(self.z_low, float(z_mm)), 0.0, None)
        return float(z_mm) + float(np.sum(inside * (1.0 - 1.0 / self.index)))

    def media_lengths(self, z_mm: float, camera_z_mm: float) -> dict[float, float]:
        """Vertical path (mm) from the camera plane down to depth ``z_mm`` per refractive index
        (slabs of one index merged; air is ``1.0``)."""
        lengths, n = self.path_lengths(z_mm, camera_z_mm)
        out: dict[float, float] = {}
        for length, nn in zip(lengths.tolist(), n.tolist()):
            if length > 0:
                out[nn] = out.get(nn, 0.0) + length
        return out

    def travel_per_tangent(self, tangent: np.ndarray, z_mm: float,
                           camera_z_mm: float) -> np.ndarray:
        """``D(t) / t = Σ_k L_k / sqrt(n_k² + (n_k² − 1) t²)`` for air tangents ``t`` (any
        shape), from the camera plane down to depth ``z_mm``."""
        t2 = np.square(np.asarray(tangent, np.float64))
        out = np.zeros_like(t2)
        for nn, length in self.media_lengths(z_mm, camera_z_mm).items():
            out += length / np.sqrt(nn * nn + (nn * nn - 1.0) * t2)
        return out

    def lateral_travel(self, tangent: np.ndarray, z_mm: float, camera_z_mm: float) -> np.ndarray:
        """Forward trace: lateral distance (mm) a ray of air tangent ``t`` covers from the camera
        plane down to depth ``z_mm``, ``D(t) = t · Σ_k L_k / sqrt(n_k² + (n_k² − 1) t²)``."""
        t = np.asarray(tangent, np.float64)
        return t * self.travel_per_tangent(t, z_mm, camera_z_mm)

    def air_tangent(self, lateral_mm: np.ndarray, z_mm: float, camera_z_mm: float,
                    tol_mm: float = 1e-10, max_iter: int = 100) -> np.ndarray:
        """Air tangent ``t ≥ 0`` of the ray from the camera that reaches a point ``lateral_mm``
        away (horizontally) at depth ``z_mm``: the root of ``D(t) = lateral_mm``.

        Newton's method from the paraxial tangent ``lateral / Σ L_k / n_k``, which lies below
        the root of the concave, increasing ``D``, so the iterates increase monotonically;
        stops when ``|D(t) − lateral| ≤ tol_mm`` for every point.

        Raises
        ------
        ArithmeticError
            If Newton's method does not reach ``tol_mm`` in ``max_iter`` steps (it does for
            any finite input: the step count is a guard, not a limit met in practice).
        """
        lengths, n = self.path_lengths(z_mm, camera_z_mm)
        c = np.abs(np.asarray(lateral_mm, np.float64))
        n2 = n * n
        t = c / float(np.sum(lengths / n))
        for _ in range(max_iter):
            q = n2 + (n2 - 1.0) * (t * t)[..., None]
            phi = t * np.sum(lengths / np.sqrt(q), axis=-1) - c
            dphi = np.sum(lengths * n2 / (q * np.sqrt(q)), axis=-1)
            step = phi / dphi
            if np.all(np.abs(phi) <= tol_mm) or np.all(np.abs(step) <= 1e-15 * np.maximum(t, 1.0)):
                return t
            t = t - step
        raise ArithmeticError(f"refraction solve did not converge to {tol_mm:g} mm in "
                              f"{max_iter} Newton steps")

    def entry_points(self, camera_stack: np.ndarray, points_mm: np.ndarray,
                     z_mm: float) -> np.ndarray:
        """Where the rays from the camera to the points (``(M, 2)`` at depth ``z_mm``) enter
        the stack: ``(M, 2)`` layer-frame positions on the front surface (the air ray's
        crossing with it)."""
        c = np.asarray(camera_stack, np.float64).reshape(3)
        p = np.asarray(points_mm, np.float64).reshape(-1, 2)
        d = p - c[:2]
        dist = np.hypot(d[:, 0], d[:, 1])
        t = self.air_tangent(dist, z_mm, c[2])
        reach = t * (c[2] - self.front_mm)  # lateral travel in the air in front of the stack
        unit = np.divide(d, dist[:, None], out=np.zeros_like(d), where=dist[:, None] > 0)
        return c[:2] + unit * reach[:, None]


def predict_fiducials(camera: CameraModel, pose: Pose, points_mm: np.ndarray, z_mm: float,
                      misalignment: Misalignment | None = None,
                      centre_mm: np.ndarray | None = None,
                      refraction: Slabs | None = None) -> np.ndarray:
    """Where printed points of a sheet at depth ``z_mm`` appear in the photo.

    This is the one model of the optics: a pinhole with the camera's lens distortion, and,
    with ``refraction``, the exact (Snell) ray through the stack's slabs (see the module).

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
    refraction
        The stack's refracting slabs (:attr:`calibration.stack_layout.StackLayout.refraction`);
        ``None`` or all air: straight rays (exactly the model without a stack).

    Returns
    -------
    np.ndarray
        ``(M, 2)`` float64 pixel positions (OpenCV convention).

    Raises
    ------
    ValueError
        With ``refraction``, if the pose puts the camera behind the stack's front surface.
    """
    p = np.asarray(points_mm, np.float64).reshape(-1, 2)
    if misalignment is not None:
        p = misalignment.apply(p, centre_mm if centre_mm is not None else np.zeros(2))
    if refraction is None or refraction.is_air:
        w = world_points(p, z_mm)
    else:
        w = world_points(refraction.entry_points(pose.centre_stack(), p, z_mm),
                         refraction.front_mm)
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
