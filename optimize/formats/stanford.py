"""Stanford (New) Light Field Archive: ``out_RR_CC_Y_X[_].png``, typically 17×17.

``RR`` is the view row and ``CC`` the view column — taken from the name, not from the sort
order. ``Y`` and ``X`` (when present) are the camera position on the gantry; they become the
perspective geometry's camera positions (centred on their mean, one position per view row
from the mean ``Y`` of that row, one per column from the mean ``X``). The archive does not
state their unit; they are taken as millimetres. The camera-to-image-plane distance is not in
the names, so ``--camera-distance`` (and ``--image-size``) must still be given.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from optimize.formats.folder import arrange, image_files
from optimize.formats.imagegrid import ImageGridSource
from optimize.formats.lazy import GeometryHint, LazyLightField

_NUM = r"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?"
NAME = re.compile(rf"^out_(\d+)_(\d+)(?:_({_NUM})_({_NUM}))?_?\.[A-Za-z]+$")


def matches(name: str) -> bool:
    """Whether a file name follows the Stanford scheme."""
    return NAME.match(name) is not None


def open_stanford(folder: Path, linear: bool = False, invert_u: bool = False,
                  invert_v: bool = False, transpose: bool = False) -> LazyLightField:
    """Open a Stanford-archive folder; every image file must follow the naming scheme."""
    files = image_files(folder)
    views: dict[tuple[int, int], tuple[Path, tuple[float, float] | None]] = {}
    for p in files:
        m = NAME.match(p.name)
        if m is None:
            raise ValueError(f"{p}: file name does not follow the Stanford naming "
                             "out_RR_CC_Y_X.png of the other files in the folder")
        key = (int(m.group(1)), int(m.group(2)))
        if key in views:
            raise ValueError(f"{p}: view row {key[0]}, column {key[1]} also given by "
                             f"{views[key][0].name}")
        pos = (float(m.group(3)), float(m.group(4))) if m.group(3) is not None else None
        views[key] = (p, pos)
    rows = 1 + max(k[0] for k in views)
    cols = 1 + max(k[1] for k in views)
    for i in range(rows):
        for j in range(cols):
            if (i, j) not in views:
                raise ValueError(f"{folder}: missing view out_{i:02d}_{j:02d}_*.png (the names "
                                 f"span a {rows}×{cols} grid, {len(views)} of {rows * cols} "
                                 "present)")
    paths = [[views[(i, j)][0] for j in range(cols)] for i in range(rows)]
    hint = None
    warnings: list[str] = []
    positions = {k: v[1] for k, v in views.items() if v[1] is not None}
    if len(positions) == len(views):
        y = np.array([[positions[(i, j)][0] for j in range(cols)] for i in range(rows)])
        x = np.array([[positions[(i, j)][1] for j in range(cols)] for i in range(rows)])
        if transpose:
            y, x = y.T, x.T
        if invert_u:
            y, x = y[::-1], x[::-1]
        if invert_v:
            y, x = y[:, ::-1], x[:, ::-1]
        cy, cx = y.mean(axis=1), x.mean(axis=0)
        spread = max(float(np.abs(y - cy[:, None]).max()), float(np.abs(x - cx[None, :]).max()))
        step = max(float(np.ptp(cy)), float(np.ptp(cx)), 1e-12) / max(rows - 1, cols - 1, 1)
        if spread > 0.05 * step:
            warnings.append(f"camera positions deviate up to {spread:.3g} from a regular grid "
                            f"({100 * spread / step:.0f}% of the camera spacing)")
        cy, cx = cy - cy.mean(), cx - cx.mean()
        hint = GeometryHint({"projection": "perspective",
                             "baseline_mm": [float(np.ptp(cy)), float(np.ptp(cx))],
                             "camera_y_mm": cy.tolist(), "camera_x_mm": cx.tolist()},
                            source="Stanford file names (camera positions, taken as mm)")
    paths = arrange(paths, invert_u, invert_v, transpose)
    return LazyLightField(ImageGridSource(paths, linear), name=str(folder), format="stanford",
                          hint=hint, details={"files": len(files)}, warnings=tuple(warnings))
