"""Write the sample scene as a large ``.npy`` light field, one view at a time (never whole).

``python bench/bigdata_scene.py --views 9 --size 2048 --out /tmp/lf2048.npy`` writes a
9×9 × 2048² RGB float32 ``.npy`` (4.1 GB) and its geometry sidecar (``lf2048.json``): the
built-in perspective sample scene (four textured cards and a background, 60 × 60 mm display,
5 layers over 12 mm, cameras 300 mm from the image plane over a 50 mm baseline), rendered
view by view, so the writer holds one view (~100 MB at 2048²) however large the file is.
Run it with ``layered3d optimize FILE --layer-size 60 --thickness 12 …``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from optimize.atomic import atomic_path, write_json  # noqa: E402
from optimize.display import Display  # noqa: E402
from optimize.lightfield import PerspectiveGeometry, select_views  # noqa: E402
from optimize.scenes import render_cards, scene_cards  # noqa: E402

#: The sample scene's camera grid (``sample:perspective-rgb``).
GEOMETRY = PerspectiveGeometry(baseline_y_mm=50.0, baseline_x_mm=50.0, camera_distance_mm=300.0)
LAYER_SIZE_MM = 60.0
THICKNESS_MM = 12.0


def write_scene(path: str | os.PathLike, views: int, size: int,
                progress: bool = True) -> Path:
    """Render the ``views × views`` × ``size²`` RGB sample scene into the ``.npy`` ``path``
    view by view (header first, then each view's bytes in C order) and its sidecar; returns
    the path. Written atomically (a temporary file renamed at the end)."""
    out = Path(path)
    shape = (views, views, size, size, 3)
    display = Display(layers=5, rows=size, cols=size, height_mm=LAYER_SIZE_MM,
                      width_mm=LAYER_SIZE_MM, thickness_mm=THICKNESS_MM, min_transmission=0.01)
    cards, background = scene_cards(LAYER_SIZE_MM, THICKNESS_MM)
    t0 = time.perf_counter()
    with atomic_path(out) as tmp, open(tmp, "wb") as fh:
        np.lib.format.write_array_header_1_0(
            fh, {"descr": np.lib.format.dtype_to_descr(np.dtype(np.float32)),
                 "fortran_order": False, "shape": shape})
        for i in range(views):
            for j in range(views):
                geo = select_views(GEOMETRY, [i], [j], (views, views))
                view = render_cards(cards, background, geo, display, (1, 1), (size, size))[0, 0]
                fh.write(np.ascontiguousarray(view, dtype=np.float32).tobytes())
                del view
            if progress:
                print(f"  view row {i + 1}/{views} ({time.perf_counter() - t0:.0f} s)",
                      file=sys.stderr, flush=True)
    write_json(out.with_suffix(".json"), {
        "layered3d_light_field": 1, "shape": list(shape), "geometry": GEOMETRY.to_dict(),
        "source": f"bench/bigdata_scene.py --views {views} --size {size}"})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--views", type=int, default=9, help="views per axis (default 9)")
    ap.add_argument("--size", type=int, default=2048, help="pixels per side (default 2048)")
    ap.add_argument("--out", required=True, help=".npy file to write")
    a = ap.parse_args()
    path = write_scene(a.out, a.views, a.size)
    print(json.dumps({"path": str(path), "bytes": path.stat().st_size}))


if __name__ == "__main__":
    main()
