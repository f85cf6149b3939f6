"""Generic image folder: views sorted by file name, row-major into a given grid ``(U, V)``."""

from __future__ import annotations

from pathlib import Path

from optimize.formats.imagefile import IMAGE_SUFFIXES
from optimize.formats.imagegrid import ImageGridSource
from optimize.formats.lazy import LazyLightField


def image_files(folder: Path) -> list[Path]:
    """Image files directly in ``folder``, sorted by name (hidden files skipped)."""
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES
                  and p.is_file() and not p.name.startswith("."))


def arrange(grid: list[list[Path]], invert_u: bool = False, invert_v: bool = False,
            transpose: bool = False) -> list[list[Path]]:
    """Reorder a grid of files: transpose first, then reverse rows (u) and/or columns (v)."""
    g = [list(r) for r in zip(*grid)] if transpose else [list(r) for r in grid]
    if invert_u:
        g = g[::-1]
    if invert_v:
        g = [r[::-1] for r in g]
    return g


def open_folder(folder: Path, grid: tuple[int, int], linear: bool = False, invert_u: bool = False,
                invert_v: bool = False, transpose: bool = False) -> LazyLightField:
    """Open ``folder`` as a ``grid = (U, V)`` of views, files in name order, row-major.

    With ``transpose`` the files run down the columns instead (file ``n`` is view
    ``(n % U, n // U)``); ``invert_u`` / ``invert_v`` reverse the view rows / columns (for
    camera arrays stored bottom-to-top or right-to-left). The grid must match the file count.
    """
    files = image_files(folder)
    u_count, v_count = grid
    if u_count < 1 or v_count < 1:
        raise ValueError(f"grid must be at least 1×1, got {u_count}×{v_count}")
    if not files:
        raise ValueError(f"{folder}: no images found (looked for {', '.join(IMAGE_SUFFIXES)})")
    if len(files) != u_count * v_count:
        raise ValueError(f"{folder}: found {len(files)} images but the grid {u_count}×{v_count} "
                         f"needs {u_count * v_count}")
    rows, cols = (v_count, u_count) if transpose else (u_count, v_count)
    paths = [files[r * cols:(r + 1) * cols] for r in range(rows)]
    paths = arrange(paths, invert_u, invert_v, transpose)
    source = ImageGridSource(paths, linear)
    return LazyLightField(source, name=str(folder), format="folder",
                          details={"files": len(files),
                                   "order": _order(invert_u, invert_v, transpose)})


def _order(invert_u: bool, invert_v: bool, transpose: bool) -> str:
    parts = ["column-major" if transpose else "row-major", "by file name"]
    if invert_u:
        parts.append("rows inverted")
    if invert_v:
        parts.append("columns inverted")
    return ", ".join(parts)
