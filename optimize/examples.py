"""Small example datasets in each input layout, rendered by the project (``layered3d example``).

Each example is the sample scene (four textured cards and a background, :mod:`optimize.scenes`)
rendered with the geometry the README's command for that layout gives, and written as that
layout stores it: a plain folder of views, an HCI benchmark folder with ``parameters.cfg``, a
Stanford archive folder with camera positions in the names, a Looking Glass quilt, and a
``.npy`` array. So the README's import examples run as written, on realistic data.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from optimize.atomic import atomic_path, write_text
from optimize.colour import to_uint8_srgb
from optimize.display import Display
from optimize.formats.quilt import assemble_quilt, quilt_name
from optimize.lightfield import Geometry, ObliqueGeometry, PerspectiveGeometry
from optimize.scenes import render_cards, scene_cards

#: HCI camera model of the ``hci`` example (the benchmark's: 100 mm lens, 35 mm sensor,
#: 50 mm camera spacing, focus at 3.5 m).
HCI_PARAMETERS = {"focal_length_mm": 100.0, "sensor_size_mm": 35.0, "baseline_mm": 50.0,
                  "focus_distance_m": 3.5}


@dataclass(frozen=True)
class Example:
    """A written example.

    Attributes
    ----------
    name
        Its layout (a key of :data:`EXAMPLES`).
    input
        What to give a command as ``INPUT`` (the folder, or the quilt or array file).
    files
        Files written.
    description
        The scene, views and geometry in words.
    """

    name: str
    input: Path
    files: int
    description: str


def _render(geometry: Geometry, views: tuple[int, int], resolution: tuple[int, int],
            width_mm: float, thickness_mm: float) -> np.ndarray:
    s_count, t_count = resolution
    display = Display(layers=5, rows=s_count, cols=t_count, width_mm=width_mm,
                      height_mm=width_mm * s_count / t_count, thickness_mm=thickness_mm)
    cards, background = scene_cards(width_mm, thickness_mm)
    return render_cards(cards, background, geometry, display, views, resolution)


def _write_png(path: Path, linear: np.ndarray) -> None:
    import cv2  # here: `layered3d example --help` needs only the names of EXAMPLES (issue 17)

    rgb = to_uint8_srgb(linear)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(rgb[..., ::-1])):
            raise OSError(f"{path}: could not write the image")


def _write_views(folder: Path, data: np.ndarray, name: Callable[[int, int, int], str]) -> int:
    folder.mkdir(parents=True, exist_ok=True)
    u_count, v_count = data.shape[:2]
    for i in range(u_count):
        for j in range(v_count):
            _write_png(folder / name(i, j, i * v_count + j), data[i, j])
    return u_count * v_count


def _folder(out: Path) -> Example:
    # README: views/ --grid 9 9 --projection perspective --baseline 140 --camera-distance 200
    #         --layer-size 120 --layers 5 --thickness 16
    data = _render(PerspectiveGeometry(140.0, 140.0, 200.0), (9, 9), (96, 96), 120.0, 16.0)
    n = _write_views(out, data, lambda i, j, k: f"view_{k:03d}.png")
    return Example("folder", out, n, "9×9 views of 96×96 px, row-major view_000.png … "
                   "view_080.png; perspective, 140 mm baseline, cameras 200 mm from a 120 mm "
                   "image plane, cards spread over a 16 mm deep display")


def _hci(out: Path) -> Example:
    # README: data/boxes --layer-size 100 (geometry from parameters.cfg, scaled to the layers)
    n_cams, px = 9, 96
    p = HCI_PARAMETERS
    d_mm = p["focus_distance_m"] * 1000.0
    image_mm = p["sensor_size_mm"] * d_mm / p["focal_length_mm"]
    k = 100.0 / image_mm  # the loader scales the geometry to --layer-size 100, angles kept
    base = p["baseline_mm"] * (n_cams - 1)
    geometry = PerspectiveGeometry(base * k, base * k, d_mm * k, image_size_mm=(100.0, 100.0))
    data = _render(geometry, (n_cams, n_cams), (px, px), 100.0, 12.0)
    n = _write_views(out, data, lambda i, j, c: f"input_Cam{c:03d}.png")
    cfg = (f"[intrinsics]\nimage_resolution_x_px = {px}\nimage_resolution_y_px = {px}\n"
           f"focal_length_mm = {p['focal_length_mm']:g}\nsensor_size_mm = "
           f"{p['sensor_size_mm']:g}\nfstop = 100\n\n[extrinsics]\nnum_cams_x = {n_cams}\n"
           f"num_cams_y = {n_cams}\nbaseline_mm = {p['baseline_mm']:g}\nfocus_distance_m = "
           f"{p['focus_distance_m']:g}\ncenter_cam_x_m = 0\ncenter_cam_y_m = 0\n")
    write_text(out / "parameters.cfg", cfg)
    return Example("hci", out, n + 1, f"HCI benchmark layout: input_Cam000.png … "
                   f"input_Cam080.png (9×9 × {px}×{px} px) and parameters.cfg (100 mm lens, "
                   "35 mm sensor, 50 mm camera spacing, focus at 3.5 m)")


def _stanford(out: Path) -> Example:
    # README: lego/ --camera-distance 600 --layer-size 120 (positions from the names)
    n_cams, step = 9, 12.0
    y = [step * i for i in range(n_cams)]
    x = [step * j for j in range(n_cams)]
    cy = tuple(v - float(np.mean(y)) for v in y)
    cx = tuple(v - float(np.mean(x)) for v in x)
    geometry = PerspectiveGeometry(float(np.ptp(y)), float(np.ptp(x)), 600.0,
                                   camera_y_mm=cy, camera_x_mm=cx)
    data = _render(geometry, (n_cams, n_cams), (96, 96), 120.0, 12.0)
    n = _write_views(out, data, lambda i, j, _k: f"out_{i:02d}_{j:02d}_{y[i]:.6f}_{x[j]:.6f}.png")
    return Example("stanford", out, n, "Stanford archive layout: out_RR_CC_Y_X.png, 9×9 × "
                   f"96×96 px, cameras {step:g} mm apart (positions in the names), 600 mm from "
                   "a 120 mm image plane")


def _quilt(out: Path) -> Example:
    # README: info scene_qs8x6a0.75.png --projection oblique --fov 35
    cols, rows, height, width = 8, 6, 96, 72
    data = _render(ObliqueGeometry(0.0, 35.0), (1, cols * rows), (height, width), 60.0, 12.0)
    quilt = assemble_quilt(data[0], cols, rows)
    out.mkdir(parents=True, exist_ok=True)
    path = out / quilt_name("scene", cols, rows, width / height)
    _write_png(path, quilt)
    return Example("quilt", path, 1, f"Looking Glass quilt {path.name}: {cols * rows} views "
                   f"({cols}×{rows} tiles of {width}×{height} px, view 0 bottom left), "
                   "horizontal parallax over 35°")


def _array(out: Path) -> Example:
    # README: lf.npy --projection oblique --fov 10 --layer-size 60
    data = _render(ObliqueGeometry(10.0, 10.0), (5, 5), (96, 96), 60.0, 12.0)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "lf.npy"
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.save(fh, data)
    return Example("array", path, 1, "lf.npy: float32 (5, 5, 96, 96, 3) linear values; "
                   "oblique, 10° field of view, 60 mm image plane (no sidecar: give the "
                   "geometry as options)")


#: Example layouts: name → writer of that layout into a folder.
EXAMPLES: dict[str, Callable[[Path], Example]] = {
    "folder": _folder, "hci": _hci, "stanford": _stanford, "quilt": _quilt, "array": _array}


def write_example(name: str, out: str | os.PathLike) -> Example:
    """Write the example ``name`` (a key of :data:`EXAMPLES`) into the folder ``out``.

    ``folder``, ``hci`` and ``stanford`` fill ``out`` with the views (it is the input);
    ``quilt`` and ``array`` write one file into ``out``.

    Raises
    ------
    ValueError
        ``name`` is not an example.
    """
    if name not in EXAMPLES:
        raise ValueError(f"unknown example {name!r}; choose one of {', '.join(EXAMPLES)}")
    return EXAMPLES[name](Path(out))
