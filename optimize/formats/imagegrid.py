"""A grid of image files, one view per file: the reader behind the folder, Stanford and HCI
formats (each of which only decides which file is which view)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from functools import cached_property
from pathlib import Path

import numpy as np

from optimize.formats.imagefile import bit_depth, decode_image, probe_image, to_linear


class ImageGridSource:
    """Views ``paths[i][j]`` read on demand; headers of all files are checked on creation.

    Raises ``ValueError`` naming the file if a header cannot be read or the sizes differ.
    Grey views in a folder with colour views are repeated to RGB.
    """

    def __init__(self, paths: list[list[Path]], linear: bool = False, workers: int = 4) -> None:
        self.paths = paths
        self.linear = linear
        self.workers = workers
        self.views = (len(paths), len(paths[0]))
        first = paths[0][0]
        head = probe_image(first)
        colour = head.channels == 3
        for row in paths:
            for p in row:
                h = head if p == first else probe_image(p)
                if (h.height, h.width) != (head.height, head.width):
                    raise ValueError(
                        f"{p}: image is {h.width}×{h.height} px but {first.name} is "
                        f"{head.width}×{head.height} px (all views must have one size)")
                colour = colour or h.channels == 3
        self.resolution = (head.height, head.width)
        self.channels = 3 if colour else 1

    @cached_property
    def stored_format(self) -> str:
        """Sample format of the first file (``8-bit``, ``16-bit``, ``float32``)."""
        return bit_depth(decode_image(self.paths[0][0]).dtype)

    def _view(self, i: int, j: int, rows: slice, cols: slice) -> np.ndarray:
        p = self.paths[i][j]
        img = decode_image(p)
        if img.shape[:2] != self.resolution:
            raise ValueError(f"{p}: decoded size {img.shape[1]}×{img.shape[0]} px differs from "
                             f"the header's {self.resolution[1]}×{self.resolution[0]} px")
        v = to_linear(img[rows, cols], self.linear, name=str(p))
        if v.shape[2] != self.channels:
            v = np.repeat(v, self.channels, axis=2)
        return v

    def read(self, u_idx: np.ndarray, v_idx: np.ndarray, rows: slice, cols: slice) -> np.ndarray:
        """Decode the selected files (in parallel) and keep the window of each."""
        h = len(range(*rows.indices(self.resolution[0])))
        w = len(range(*cols.indices(self.resolution[1])))
        out = np.empty((len(u_idx), len(v_idx), h, w, self.channels), np.float32)
        jobs = [(a, b, int(i), int(j)) for a, i in enumerate(u_idx) for b, j in enumerate(v_idx)]

        def one(job: tuple[int, int, int, int]) -> None:
            a, b, i, j = job
            out[a, b] = self._view(i, j, rows, cols)

        if self.workers > 1 and len(jobs) > 1:
            with ThreadPoolExecutor(max_workers=self.workers) as pool:
                list(pool.map(one, jobs))
        else:
            for job in jobs:
                one(job)
        return out
