"""Refraction benchmark (issue 9, first step; not a test).

* Solve of a light field rendered through a glass stack with the exact (Snell) trace, solved
  back with the paraxial model and with the air model (PSNR of the solved layers seen through
  the real stack), from ``tests/test_refract_projector.py``.
* Speed: matrix-free SART iteration on the core benchmark's problem (perspective RGB, 5 layers)
  with the air display and with the same display held in glass (3 mm gaps, index 1.52).
* Paraxial error of the thesis build (ten 2 mm glass plates: 2 mm cover, 4 mm gaps) for that
  geometry.

Run: ``python bench/bench_refract.py [--views 9] [--size 512] [--iterations 10] [--record]``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_core import machine, per_iteration  # noqa: E402
from optimize.display import Display  # noqa: E402
from optimize.problem import prepare_problem  # noqa: E402
from optimize.projector import make_projector  # noqa: E402
from optimize.refraction import paraxial_error  # noqa: E402
from optimize.scenes import sample_scene  # noqa: E402
from optimize.solvers.base import StopRules  # noqa: E402
from optimize.solvers.sart import sart  # noqa: E402
from optimize.stack import Slab, Stack  # noqa: E402
from tests.test_refract_projector import refraction_solve_psnrs  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=9)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--record", action="store_true")
    args = ap.parse_args()

    t0 = time.perf_counter()
    solve = refraction_solve_psnrs()
    solve_s = time.perf_counter() - t0

    v, n = args.views, args.size
    scene = sample_scene("perspective-rgb", (v, v), (n, n))
    lf, air = scene.light_field, scene.display
    glass = replace(air, depths_mm=None,
                    stack=Stack.uniform(air.layers, air.thickness_mm / (air.layers - 1), "glass"))
    times = {}
    for name, disp in (("air", air), ("glass", glass)):
        proj = make_projector(lf.geometry, disp, lf.views, lf.resolution, "bilinear")
        problem = prepare_problem(proj, lf.data)
        sart(problem, rules=StopRules(2))
        times[name] = per_iteration(sart(problem, rules=StopRules(args.iterations)).history)
        del proj, problem
    thesis = Display(layers=5, rows=air.rows, cols=air.cols, height_mm=air.height_mm,
                     width_mm=air.width_mm, thickness_mm=16.0,
                     stack=Stack.uniform(5, 4.0, "glass", cover=Slab(2.0, "glass"),
                                         back=Slab(2.0, "glass")))
    err = paraxial_error(lf.geometry, thesis, lf.views, lf.resolution, sample=33)

    rows = [
        ("exact-rendered solve, paraxial model (dB, through the real stack)",
         f"{solve['paraxial']:.2f}"),
        ("exact-rendered solve, air model (dB, through the real stack)", f"{solve['air']:.2f}"),
        ("air model's own prediction (dB)", f"{solve['air_model']:.2f}"),
        ("paraxial error of that solve's geometry (layer px)", f"{solve['paraxial_error_px']:.3f}"),
        (f"matrix-free SART iteration, air ({v}×{v}×{n}² RGB) (s)", f"{times['air']:.3f}"),
        ("matrix-free SART iteration, glass stack (s)", f"{times['glass']:.3f}"),
        ("ratio glass / air", f"{times['glass'] / times['air']:.2f}"),
        ("thesis build, this geometry: paraxial error (mm / layer px)",
         f"{err.max_mm:.4f} / {err.max_px:.3f} (rays up to {err.max_angle_deg:.1f}°)"),
    ]
    width = max(len(r[0]) for r in rows)
    for k, val in rows:
        print(f"{k:<{width}}  {val}")
    print(f"(solve part: {solve_s:.1f} s)")
    if args.record:
        text = [f"\n\n## bench_refract — {dt.date.today().isoformat()}\n",
                f"Command: `python bench/bench_refract.py --views {v} --size {n} --iterations "
                f"{args.iterations} --record`  ",
                f"Machine: {machine()}  ",
                "Solve: 5×5 oblique views over ±15°, 24×24 px (1 mm), 3 layers, 4 mm glass gaps "
                "(n = 1.52) + 2 mm glass cover, light field rendered with the exact Snell trace "
                "(bilinear, explicit matrix), 150 SART iterations.\n",
                "| measure | value |", "|---|---|"]
        text += [f"| {k} | {val} |" for k, val in rows]
        with open(ROOT / "bench" / "RESULTS.md", "a", encoding="utf-8") as f:
            f.write("\n".join(text) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
