"""Synthetic stacks and photos with known answers (tests, examples, self-checks).

A stack: an optimizer result folder (smooth random masks) and its mask PDF + fiducial sidecar
written by :mod:`fab.mask_pdf`; a photo: :func:`calibration.render.render_view` of the printed
sheets with known misalignments, then :func:`calibration.render.camera_effects`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from calibration.camera import CameraModel, pinhole
from calibration.geometry import Misalignment, Pose
from calibration.photo import write_photo
from calibration.printed import PrintedStack, rasterise_mask_pdf
from calibration.render import (
    PlaneTexture,
    add_marker_coverage,
    camera_effects,
    render_view,
    stack_textures,
    texture_resolution,
)
from calibration.stack_layout import StackLayout, load_layout
from fab.mask_pdf import write_mask_pdf
from fab.profile import load_profile
from fab.result_dir import load_result
from optimize.display import Display
from optimize.lightfield import PerspectiveGeometry
from optimize.resultdir import ResultRecord, write_layers, write_result_json
from optimize.stack import Stack


def smooth_masks(n: int, rows: int, cols: int, rng: np.random.Generator,
                 low: float = 0.25, channels: int = 1) -> np.ndarray:
    """``(n, rows, cols, C)`` float32 masks: smooth random texture in ``[low, 1]``."""
    out = np.empty((n, rows, cols, channels), np.float32)
    for i in range(n):
        for c in range(channels):
            a = cv2.GaussianBlur(rng.random((rows, cols)).astype(np.float32), (0, 0), 2.0)
            a = (a - a.min()) / max(float(a.max() - a.min()), 1e-6)
            out[i, :, :, c] = low + (1 - low) * a
    return out


def write_stack_result(directory: str | os.PathLike[str], masks: np.ndarray,
                       layer_size_mm: tuple[float, float], thickness_mm: float,
                       camera_distance_mm: float = 400.0, stack: Stack | None = None) -> Path:
    """Write an optimizer result folder for ``masks`` (evenly spaced layers, or the layers of
    ``stack``: its gaps must add up to ``thickness_mm``)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    n, rows, cols, ch = masks.shape
    display = Display(n, rows, cols, layer_size_mm[0], layer_size_mm[1], thickness_mm,
                      min_transmission=float(max(1e-3, min(0.5, masks.min()))), stack=stack)
    geom = PerspectiveGeometry(20.0, 20.0, camera_distance_mm)
    write_layers(d / "layers.npz", masks)
    write_result_json(d / "result.json", ResultRecord(
        display, geometry=geom.to_dict(), views=(3, 3), resolution=(rows, cols), channels=ch,
        input="synthetic", scene="synthetic-stack", solver={"name": "none"},
        created="2024-01-01T00:00:00"))
    return d


@dataclass(frozen=True)
class PrintedStackFiles:
    """A synthetic stack as printed: result folder, mask PDF, sidecar, layout and rasters."""

    result: Path
    pdf: Path
    sidecar: Path
    layout: StackLayout
    printed: PrintedStack


def write_printed_stack(directory: str | os.PathLike[str], masks: np.ndarray,
                        layer_size_mm: tuple[float, float], thickness_mm: float, *,
                        stack: Stack | None = None, profile: str = "generic-inkjet",
                        sheet: str = "A3", px_per_mm: float = 20.0) -> PrintedStackFiles:
    """Write a result folder for ``masks``, its mask PDF and sidecar (``layered3d pdf``'s
    :func:`fab.mask_pdf.write_mask_pdf`), and rasterise every sheet as printed
    (:func:`calibration.printed.rasterise_mask_pdf`) for :func:`stack_photo`.

    ``px_per_mm`` should be about the photos' (supersampled) resolution on the stack
    (:func:`calibration.render.texture_resolution`); 20 suits 2600 px focal length at 300 mm.
    """
    d = Path(directory)
    result = write_stack_result(d / "result", masks, layer_size_mm, thickness_mm, stack=stack)
    prof = load_profile(profile)
    pdf = result / "masks.pdf"
    write_mask_pdf(load_result(result), prof, pdf, sheet=sheet)
    sidecar = result / "masks.fiducials.json"
    return PrintedStackFiles(result, pdf, sidecar, load_layout(sidecar),
                             rasterise_mask_pdf(pdf, sidecar, px_per_mm, prof))


def synthetic_camera(width: int = 1280, height: int = 960, focal_px: float = 2600.0) -> CameraModel:
    """A distortion-free camera for synthetic photos."""
    return pinhole(focal_px, (width, height), source="synthetic camera")


def orbit_poses(layout: StackLayout, distance_mm: float,
                angles_deg: Sequence[tuple[float, float]], roll_deg: float = 0.0) -> list[Pose]:
    """Cameras ``distance_mm`` from the mask centre, tilted by ``(about y, about x)`` degrees
    (horizontal angle first: positive = camera to the right; vertical: positive = above)."""
    c = layout.mask_centre_mm
    poses = []
    for ax, ay in angles_deg:
        a, b = np.radians(ax), np.radians(ay)
        d = np.array([np.sin(a) * np.cos(b), -np.sin(b), np.cos(a) * np.cos(b)])
        centre = np.array([c[0], c[1], 0.0]) + distance_mm * d
        poses.append(Pose.looking_at(centre, np.array([c[0], c[1], 0.0]), roll_deg))
    return poses


def stack_photo(layout: StackLayout, masks: np.ndarray | PrintedStack | None,
                camera: CameraModel, pose: Pose,
                misalignments: dict[int, Misalignment] | None, rng: np.random.Generator,
                *, supersample: int = 2, occlude_sheets: Sequence[int] = (),
                **effects: float | str) -> np.ndarray:
    """A synthetic photo of a lit stack (uint8 sRGB unless ``encoding``/``bits`` say otherwise).

    Parameters
    ----------
    masks
        The sheets: a :class:`~calibration.printed.PrintedStack` (every sheet as printed,
        rasterised from the mask PDF: labels, crosses and scale bar included), or the layers'
        transmittances ``(N, H, W, C)`` drawn with the sidecar's markers only, or ``None``
        (clear masks, markers only).
    occlude_sheets
        Sheets whose markers are covered (rendered without markers): a layer that cannot be
        found.
    effects
        Passed to :func:`calibration.render.camera_effects` (``blur_px``, ``noise``, ...).

    The photo is rendered through the layout's stack (:attr:`StackLayout.refraction`): with
    glass spacers every pixel's ray is refracted on its way to each sheet.
    """
    if isinstance(masks, PrintedStack):
        planes = masks.textures(layout, misalignments, tuple(occlude_sheets))
    else:
        ppm = texture_resolution(camera, pose, supersample, tuple(layout.mask_centre_mm))
        bare = layout
        if occlude_sheets:
            bare = replace(layout, sheets=tuple(replace(s, markers={})
                                                if s.sheet in occlude_sheets else s
                                                for s in layout.sheets))
        planes = stack_textures(bare, masks, ppm, misalignments)
    linear = render_view(camera, pose, planes, supersample=supersample,
                         refraction=layout.refraction)
    return camera_effects(linear, rng, **effects)  # type: ignore[arg-type]


#: Viewpoints of :func:`photograph_printed_stack`: straight on, 18° right and 5° above, 10° left
#: and 8° below (as :func:`orbit_poses` takes them).
ORBIT_VIEWS: tuple[tuple[float, float], ...] = ((0.0, 0.0), (18.0, 5.0), (-10.0, -8.0))


def mounted_only(printed: PrintedStack, sheets: Collection[int]) -> PrintedStack:
    """``printed`` with only ``sheets`` in the stack (sidecar indices); every other sheet is
    clear (not mounted yet: no mask, no markers)."""
    keep = set(sheets)
    return replace(printed, sheets=tuple(
        s if s.sheet in keep else replace(s, image=np.ones_like(s.image)) for s in printed.sheets))


@dataclass(frozen=True)
class StackPhotos:
    """Synthetic photos written by :func:`photograph_printed_stack`."""

    photos: tuple[Path, ...]
    camera: Path


def photograph_printed_stack(directory: str | os.PathLike[str], pdf: str | os.PathLike[str],
                             sidecar: str | os.PathLike[str],
                             misalignments: Mapping[int, Misalignment], *,
                             profile: str = "generic-inkjet",
                             mounted: Collection[int] | None = None,
                             views: Sequence[tuple[float, float]] = ORBIT_VIEWS,
                             distance_mm: float = 300.0, px_per_mm: float = 20.0,
                             seed: int = 0) -> StackPhotos:
    """Photograph the sheets of a mask PDF (``layered3d pdf``'s, with its sidecar) stacked with
    ``misalignments`` (sidecar sheet → where it really lies), as ``check-alignment`` takes
    them: ``photoK.png`` (uint8 sRGB, 1280×960, blur, noise, vignetting) and ``camera.json``
    (:func:`synthetic_camera`) in ``directory``.

    Parameters
    ----------
    profile
        The printer profile the PDF was written for (its tone curves turn printed values into
        transmittance).
    mounted
        The sheets in the stack (default: all); the others are left out (clear).
    views
        Camera angles for :func:`orbit_poses`, ``distance_mm`` from the mask centre.
    seed
        Seed of the camera noise.
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    layout = load_layout(sidecar)
    printed = rasterise_mask_pdf(pdf, sidecar, px_per_mm, load_profile(profile))
    if mounted is not None:
        printed = mounted_only(printed, mounted)
    camera = synthetic_camera()
    camera.save(out / "camera.json")
    rng = np.random.default_rng(seed)
    photos = []
    for k, pose in enumerate(orbit_poses(layout, distance_mm, views)):
        path = out / f"photo{k}.png"
        write_photo(path, stack_photo(layout, printed, camera, pose, dict(misalignments), rng))
        photos.append(path)
    return StackPhotos(tuple(photos), out / "camera.json")


def printed_target(meta: dict, transmittance_for: Callable[[float], float],
                   psf_sigma_px: float, px_per_mm: float, film: float = 0.92,
                   ink: float | None = None) -> PlaneTexture:
    """The calibration target as printed: a transmittance texture of the whole page.

    Parameters
    ----------
    meta
        The target sidecar (:func:`fab.target.write_target`).
    transmittance_for
        The printer's true tone curve: printed value → transmittance relative to the film.
    psf_sigma_px
        True Gaussian ink spread in printer pixels (applied to absorbance).
    film
        Transmittance of the unprinted film.
    ink
        Transmittance of full ink (default ``transmittance_for(0)``).
    """
    from fab.fiducials import marker_bits
    from fab.target import knife_edge

    pw, ph = meta["page_size_mm"]
    cols, rows = round(pw * px_per_mm), round(ph * px_per_mm)
    absorb = np.zeros((rows, cols), np.float64)
    a_ink = -np.log(ink if ink is not None else transmittance_for(0.0))
    for p in meta["patches"]:
        if p["channel"] != "gray":
            continue
        x, y, w, h = (v * px_per_mm for v in p["rect_mm"])
        cover = np.zeros((rows, cols), np.float64)
        add_marker_coverage(cover, np.ones((1, 1), bool), x, y, max(w, h))
        absorb += cover * -np.log(transmittance_for(float(p["value"])))
    pitch = 25.4 / float(meta["profile"]["dpi"])
    for s in meta["spread_patterns"]:
        if s["name"] != "knife_edge":
            continue
        x, y, w, _ = s["rect_mm"]
        n = round(w / pitch)
        bits = knife_edge(n) < 128
        cover = np.zeros((rows, cols), np.float64)
        add_marker_coverage(cover, bits, x * px_per_mm, y * px_per_mm, w * px_per_mm)
        absorb += cover * a_ink
    for m in meta["markers"]:
        c = np.asarray(m["corners_mm"])
        cover = np.zeros((rows, cols), np.float64)
        add_marker_coverage(cover, marker_bits(int(m["id"])), c[0, 0] * px_per_mm,
                            c[0, 1] * px_per_mm, (c[1, 0] - c[0, 0]) * px_per_mm)
        absorb += cover * a_ink
    if psf_sigma_px > 0:
        absorb = cv2.GaussianBlur(absorb, (0, 0), psf_sigma_px * pitch * px_per_mm)
    img = (film * np.exp(-absorb)).astype(np.float32)[..., None]
    return PlaneTexture(img, (0.0, 0.0), px_per_mm, 0.0, outside=1.0)


def target_photos(meta: dict, transmittance_for: Callable[[float], float], psf_sigma_px: float,
                  camera: CameraModel, pose: Pose, rng: np.random.Generator,
                  **effects: float | str) -> tuple[np.ndarray, np.ndarray]:
    """Synthetic photos of the printed target over the backlight and of the bare backlight."""
    ppm = texture_resolution(camera, pose, 2, (meta["page_size_mm"][0] / 2,
                                               meta["page_size_mm"][1] / 2))
    tex = printed_target(meta, transmittance_for, psf_sigma_px, ppm)
    lit = render_view(camera, pose, [tex], supersample=2)
    flat = np.ones_like(lit)
    return (camera_effects(lit, rng, **effects),  # type: ignore[arg-type]
            camera_effects(flat, rng, **effects))  # type: ignore[arg-type]
