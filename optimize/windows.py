"""Window readers: "give me image rows ``rows`` and columns ``cols`` of every view".

Tiling reads only the part of the light field a tile's rays need. Anything callable as
``reader(rows: slice, cols: slice) -> ndarray (U, V, len(rows), len(cols), C)`` serves (a lazy
loader's ``read_window`` plugs in directly); here are two: an in-memory array and a ``.npy``
file read window by window (the file is mapped only while a window is copied out, so the
process keeps no more than the window resident).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

#: ``reader(rows, cols)`` → float32 ``(U, V, rows, cols, C)``.
WindowReader = Callable[[slice, slice], np.ndarray]


class ArrayWindow:
    """Windows of an in-memory ``(U, V, S, T, C)`` array (no copy until a window is taken)."""

    in_memory = True

    def __init__(self, data: np.ndarray) -> None:
        a = np.asarray(data)
        if a.ndim != 5:
            raise ValueError(f"light field must have shape (U, V, S, T, C), got {a.shape}")
        self.data = a
        self.shape: tuple[int, ...] = tuple(a.shape)

    def __call__(self, rows: slice, cols: slice) -> np.ndarray:
        return np.ascontiguousarray(self.data[:, :, rows, cols], dtype=np.float32)


class NpyWindow:
    """Windows of a ``(U, V, S, T, C)`` float ``.npy`` file; picklable (workers read their own)."""

    in_memory = False

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        mm = self._map()
        if mm.ndim != 5 or mm.shape[4] not in (1, 3) or not np.issubdtype(mm.dtype, np.floating):
            raise ValueError(f"{self.path}: expected a float array (U, V, S, T, C) with C = 1 or 3, "
                             f"got {mm.dtype} {mm.shape}")
        self.shape = tuple(mm.shape)
        del mm

    def _map(self) -> np.ndarray:
        try:
            return np.load(self.path, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise ValueError(f"{self.path}: cannot map as .npy ({exc})") from None

    def __call__(self, rows: slice, cols: slice) -> np.ndarray:
        mm = self._map()
        try:
            out = np.array(mm[:, :, rows, cols], dtype=np.float32)
        finally:
            del mm
        if not np.isfinite(out).all():
            raise ValueError(f"{self.path}: window rows {rows}, cols {cols} holds NaN or Inf")
        return np.clip(out, 0.0, 1.0, out=out)
