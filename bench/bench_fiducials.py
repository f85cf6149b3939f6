"""Fiducials through the printed sheets (issue 13, part 4; not a test).

Synthetic photos of stacks whose sheets are rasterised from the mask PDF itself
(:func:`calibration.printed.rasterise_mask_pdf`: labels, orientation mark, scale bar, corner
crosses and caption included) against photos of the same stacks drawn with the markers and
masks only, with the same camera noise. Per photo, for the markers no other sheet's mask or
markers cover (*clear*) and the others (*covered*, :func:`calibration.occlusion.occluded_markers`
from the true pose): markers lost (found without the printed labels, not with them) and how
far the printed content moves the clear ones (worst corner, px); per
stack: what ``check_alignment`` reports for an aligned stack (each photo alone and all
together) and how well it recovers known misalignments.

Run: ``python bench/bench_fiducials.py [--px-per-mm 22] [--seed 7]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from calibration.alignment import check_alignment, detect_in_photo  # noqa: E402
from calibration.geometry import Misalignment  # noqa: E402
from calibration.occlusion import occluded_markers, occlusion_margin_mm  # noqa: E402
from calibration.printed import rasterise_mask_pdf  # noqa: E402
from calibration.stack_layout import load_layout  # noqa: E402
from calibration.synthetic import (  # noqa: E402
    orbit_poses,
    smooth_masks,
    stack_photo,
    synthetic_camera,
    write_stack_result,
)
from fab.mask_pdf import write_mask_pdf  # noqa: E402
from fab.profile import load_profile  # noqa: E402
from fab.result_dir import load_result  # noqa: E402
from optimize.stack import Slab, Stack  # noqa: E402

TRUE = {1: Misalignment(0.20, -0.10, 0.30, 0.002),
        2: Misalignment(-0.40, 0.30, -0.50, -0.003),
        3: Misalignment(0.05, 0.50, 0.10, 0.001)}

#: name, layer size (h, w) mm, thickness mm, stack, camera distance, views
STACKS = [
    ("tests' stack: 4 layers 36x48 mm, 9 mm air", (36.0, 48.0), 9.0, None, 300.0,
     [(0.0, 0.0), (20.0, 0.0), (-8.0, 10.0), (22.0, 0.0)]),
    ("issue's stack: 4 layers 36x48 mm, 12 mm air", (36.0, 48.0), 12.0, None, 300.0,
     [(0.0, 0.0), (15.0, 0.0), (-15.0, 0.0), (0.0, 15.0), (10.0, -10.0)]),
    ("thesis glass: 4 mm gaps n 1.52, 2 mm cover", (36.0, 48.0), 12.0,
     Stack.uniform(4, 4.0, "glass", cover=Slab(2.0, 1.52), back=Slab(2.0, 1.52)), 300.0,
     [(0.0, 0.0), (20.0, 0.0), (-8.0, 10.0)]),
]


def offsets(report, truth):
    e = [s.misalignment.vector() - truth.get(s.sheet, Misalignment()).vector()
         for s in report.sheets if s.status not in ("reference", "not found")
         and s.misalignment is not None]
    if not e:
        return float("nan"), float("nan")
    e = np.array(e)
    return float(np.max(np.hypot(e[:, 0], e[:, 1]))), float(np.max(np.abs(e[:, 2])))


def run_stack(root, name, size, thickness, stack, dist, views, ppm, seed):
    rng = np.random.default_rng(seed)
    masks = smooth_masks(4, 72, 96, rng)
    res = write_stack_result(root / "result", masks, size, thickness, stack=stack)
    prof = load_profile("generic-inkjet")
    write_mask_pdf(load_result(res), prof, root / "masks.pdf", sheet="A3")
    layout = load_layout(root / "masks.fiducials.json")
    printed = rasterise_mask_pdf(root / "masks.pdf", root / "masks.fiducials.json", ppm, prof)
    cam = synthetic_camera()
    poses = orbit_poses(layout, dist, views)
    total = sum(len(s.markers) for s in layout.sheets)
    print(f"\n## {name}: {total} markers, block "
          f"{printed.sheets[0].image.shape[1] / ppm:.0f} x {printed.sheets[0].image.shape[0] / ppm:.0f} mm")
    print("| view | markers only: found (clear + covered) | as printed: lost clear / lost "
          "covered | clear markers moved by the printed content: worst px / > 0.25 px |")
    print("|---|---|---|---|")
    aligned, plain = [], []
    known = set(layout.owner_of())
    for view, pose in zip(views, poses):
        seed_k = int(rng.integers(1 << 30))
        bare_img = stack_photo(layout, masks, cam, pose, None, np.random.default_rng(seed_k))
        plain.append((f"{view}", bare_img))
        bare = detect_in_photo(bare_img)
        real_img = stack_photo(layout, printed, cam, pose, None, np.random.default_rng(seed_k))
        aligned.append((f"{view}", real_img))
        real = detect_in_photo(real_img)
        # covered: another sheet's mask or markers lie across the marker's lines of sight
        covered = {mid for _, mid in occluded_markers(pose.centre_stack(), layout, None,
                                                      occlusion_margin_mm(layout))}
        eb = set(bare) & known
        clear, hidden = eb - covered, eb & covered
        shift = [float(np.max(np.hypot(*(real[i] - bare[i]).T))) for i in clear & set(real)]
        print(f"| {view} | {len(eb)} ({len(clear)} + {len(hidden)}) | {len(clear - set(real))} / "
              f"{len(hidden - set(real))} | {max(shift):.2f} / {sum(v > 0.25 for v in shift)} |")
    for what, photos in (("markers only", plain), ("as printed", aligned)):
        worst = [offsets(check_alignment([photo], cam, layout), {})[0] for photo in photos]
        joint = check_alignment(photos, cam, layout)
        print(f"aligned stack, {what}: worst offset per photo alone "
              f"{', '.join(f'{w:.4f}' for w in worst)} mm; all photos together "
              f"{offsets(joint, {})[0]:.4f} mm (rms {joint.fit.rms_px:.3f} px, "
              f"{len(joint.fit.left_out)} markers left out)")
    shifted = [(f"{v}", stack_photo(layout, printed, cam, p, TRUE, rng))
               for v, p in zip(views[:3], poses[:3])]
    rep = check_alignment(shifted, cam, layout)
    off, rot = offsets(rep, TRUE)
    print(f"misaligned (0.05-0.5 mm, <= 0.5 deg), 3 photos as printed: offset error {off:.4f} mm, "
          f"rotation error {rot:.4f} deg (rms {rep.fit.rms_px:.3f} px)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px-per-mm", type=float, default=22.0)
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()
    t0 = time.time()
    for k, (name, size, thick, stack, dist, views) in enumerate(STACKS):
        with tempfile.TemporaryDirectory() as d:
            run_stack(Path(d), name, size, thick, stack, dist, views, a.px_per_mm, a.seed + k)
    print(f"\n({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
