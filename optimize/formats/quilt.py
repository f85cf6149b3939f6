"""Looking Glass quilts: one image ``…_qs{cols}x{rows}a{aspect}.png`` holding ``cols × rows``
views as tiles, view 0 at the bottom left, then left to right and row by row upwards.

A quilt is a horizontal-parallax light field: it loads as one view row, ``V = cols × rows``
views from left to right. It carries no camera geometry (give ``--projection`` and its
parameters). ``aspect`` is the width / height of a displayed view.
"""

from __future__ import annotations

import math
import re
from functools import cached_property
from pathlib import Path

import numpy as np

from optimize.formats.imagefile import bit_depth, decode_image, probe_image, to_linear
from optimize.formats.lazy import LazyLightField

NAME = re.compile(r"_qs(\d+)x(\d+)a(\d+(?:\.\d+)?)$")


def parse_name(path: Path) -> tuple[int, int, float] | None:
    """``(cols, rows, aspect)`` from a quilt file name, or ``None`` if it is not one."""
    m = NAME.search(path.stem)
    if m is None:
        return None
    return int(m.group(1)), int(m.group(2)), float(m.group(3))


def quilt_name(stem: str, cols: int, rows: int, aspect: float) -> str:
    """File name ``{stem}_qs{cols}x{rows}a{aspect}.png`` (aspect to 4 significant digits)."""
    return f"{stem}_qs{cols}x{rows}a{aspect:.4g}.png"


def quilt_layout(count: int) -> tuple[int, int]:
    """``(cols, rows)`` with ``cols × rows = count``, as square as possible, cols ≥ rows."""
    rows = max(d for d in range(1, math.isqrt(count) + 1) if count % d == 0)
    return count // rows, rows


class QuiltSource:
    """Views cut from one quilt image (decoded once per read)."""

    def __init__(self, path: Path, cols: int, rows: int, linear: bool = False) -> None:
        if cols < 1 or rows < 1:
            raise ValueError(f"{path}: quilt must have at least 1×1 tiles, name says {cols}×{rows}")
        head = probe_image(path)
        if head.width % cols or head.height % rows:
            raise ValueError(f"{path}: a {head.width}×{head.height} px image does not split into "
                             f"{cols}×{rows} equal tiles (the name says qs{cols}x{rows})")
        self.path, self.cols, self.rows, self.linear = path, cols, rows, linear
        self.views = (1, cols * rows)
        self.resolution = (head.height // rows, head.width // cols)
        self.channels = head.channels

    @cached_property
    def stored_format(self) -> str:
        """Sample format of the quilt image."""
        return bit_depth(decode_image(self.path).dtype)

    def read(self, u_idx: np.ndarray, v_idx: np.ndarray, rows: slice, cols: slice) -> np.ndarray:
        """Cut the selected tiles' windows out of the decoded quilt."""
        img = decode_image(self.path)
        s, t = self.resolution
        if img.shape[:2] != (s * self.rows, t * self.cols):
            raise ValueError(f"{self.path}: decoded size differs from the header's")
        parts = []
        for k in v_idx:
            rb, c = divmod(int(k), self.cols)
            top = (self.rows - 1 - rb) * s
            tile = img[top:top + s, c * t:(c + 1) * t][rows, cols]
            v = to_linear(tile, self.linear, name=str(self.path))
            parts.append(v if v.shape[2] == self.channels else np.repeat(v, self.channels, axis=2))
        block = np.stack(parts)[None]
        return np.repeat(block, len(u_idx), axis=0) if len(u_idx) != 1 else block


def open_quilt(path: Path, linear: bool = False) -> LazyLightField:
    """Open a quilt image named ``…_qs{cols}x{rows}a{aspect}``."""
    parsed = parse_name(path)
    if parsed is None:
        raise ValueError(f"{path}: not a quilt name "
                         "(expected …_qs{cols}x{rows}a{aspect}.png)")
    cols, rows, aspect = parsed
    source = QuiltSource(path, cols, rows, linear)
    s, t = source.resolution
    warnings = []
    if aspect > 0 and abs(t / s - aspect) > 0.01 * aspect:
        warnings.append(f"tiles are {t}×{s} px (aspect {t / s:.3f}) but the name says aspect "
                        f"{aspect:g}: the display stretches them; give --image-size accordingly")
    return LazyLightField(source, name=str(path), format="quilt",
                          details={"tiles": f"{cols}×{rows}", "aspect": aspect},
                          warnings=tuple(warnings))


def assemble_quilt(views: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """Tile ``(N, S, T, C)`` views into a quilt ``(rows S, cols T, C)``, view 0 bottom left."""
    n, s, t, c = views.shape
    if n != cols * rows:
        raise ValueError(f"a {cols}×{rows} quilt holds {cols * rows} views, got {n}")
    out = np.empty((rows * s, cols * t, c), dtype=views.dtype)
    for k in range(n):
        rb, col = divmod(k, cols)
        top = (rows - 1 - rb) * s
        out[top:top + s, col * t:(col + 1) * t] = views[k]
    return out
