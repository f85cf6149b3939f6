"""Fixture writers for the import tests: a small sample scene written in each format."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from optimize.colour import linear_to_srgb
from optimize.scenes import sample_scene

VIEWS = (3, 4)
RES = (12, 16)


def scene_data(name: str = "perspective-rgb", views=VIEWS, res=RES) -> np.ndarray:
    """Linear ``(U, V, S, T, C)`` float32 of a sample scene."""
    return sample_scene(name, views, res).light_field.data


def encode(linear: np.ndarray, bits: int = 8) -> np.ndarray:
    """Linear → sRGB integers of ``bits`` bits."""
    top = 255 if bits == 8 else 65535
    return np.round(linear_to_srgb(linear) * top).astype(np.uint8 if bits == 8 else np.uint16)


def write_image(path: Path, values: np.ndarray) -> None:
    """Write ``(H, W, C)`` RGB(A)/grey values with OpenCV (which keeps 16 bits)."""
    img = values[..., 0] if values.shape[2] == 1 else values
    if img.ndim == 3:
        img = img[..., [2, 1, 0, 3]] if img.shape[2] == 4 else img[..., ::-1]
    assert cv2.imwrite(str(path), np.ascontiguousarray(img)), path


def write_pfm(path: Path, linear: np.ndarray) -> None:
    """Write a PFM by hand: little-endian, rows stored bottom to top."""
    h, w, c = linear.shape
    with path.open("wb") as fh:
        fh.write(b"PF\n" if c == 3 else b"Pf\n")
        fh.write(f"{w} {h}\n-1.0\n".encode())
        fh.write(np.ascontiguousarray(linear[::-1], dtype="<f4").tobytes())


def write_folder(folder: Path, data: np.ndarray, name=lambda i, j, n: f"view_{n:03d}.png",
                 bits: int = 8) -> Path:
    """Write every view with ``name(i, j, n)`` (8/16-bit sRGB, or PFM/linear for .pfm)."""
    folder.mkdir(parents=True, exist_ok=True)
    u, v = data.shape[:2]
    for i in range(u):
        for j in range(v):
            p = folder / name(i, j, i * v + j)
            if p.suffix == ".pfm":
                write_pfm(p, data[i, j])
            else:
                write_image(p, encode(data[i, j], bits))
    return folder


HCI_CFG = """[intrinsics]
image_resolution_x_px = {w}
image_resolution_y_px = {h}
focal_length_mm = 100
sensor_size_mm = 35
fstop = 100

[extrinsics]
num_cams_x = {nx}
num_cams_y = {ny}
baseline_mm = 50
focus_distance_m = 3.5
center_cam_x_m = 0
center_cam_y_m = 0

[meta]
disp_min = -1.5
disp_max = 1.5
"""


def write_hci(folder: Path, data: np.ndarray, drop: str | None = None) -> Path:
    """An HCI benchmark folder (``input_CamNNN.png`` + ``parameters.cfg``)."""
    write_folder(folder, data, name=lambda i, j, n: f"input_Cam{n:03d}.png")
    u, v, s, t = data.shape[:4]
    cfg = HCI_CFG.format(w=t, h=s, nx=v, ny=u)
    if drop:
        cfg = "\n".join(line for line in cfg.splitlines() if not line.startswith(drop))
    (folder / "parameters.cfg").write_text(cfg)
    return folder


def stanford_name(i: int, j: int, _n: int) -> str:
    """Stanford names with camera positions y = 100 - 10 i, x = 200 + 12 j (trailing _ on odd)."""
    tail = "_" if (i + j) % 2 else ""
    return f"out_{i:02d}_{j:02d}_{100 - 10 * i:.6f}_{200 + 12 * j:.6f}{tail}.png"
