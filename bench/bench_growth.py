"""Cost growth (issue 17; a benchmark, not a test): SART time per iteration and peak memory
against rays × layers.

Each size runs in a fresh process: an RGB perspective light field rendered from random smooth
masks (:func:`optimize.scenes.smooth_layers`, 60 mm layers, 12 mm, cameras 300 mm away over a
50 mm baseline), layers as large as the views, solved untiled with the default matrix-free
projector and bilinear weights. A warm-up solve of a tiny problem of the same kind compiles
the kernels (so the timed solve reuses none of its arrays); then the peak-RSS mark is reset
(``/proc/self/clear_refs``) and a SART solve of ``k`` iterations is timed (the
solver clock per iteration, set-up excluded). The peak memory reported is what the problem
and the solve add above the process with the light field in it, and the plan's estimate of the
same (:func:`optimize.plan.solve_bytes`, less the light field). Same-run baseline per size:
one numpy pass over a light-field-sized array (``np.log`` into a preallocated array).

Sizes: 3×3 × 64² to 9×9 × 1024² with 5 layers, and 3, 5, 9 layers at 5×5 × 256²; the growth
exponents are least-squares slopes in log–log.

Run: ``python bench/bench_growth.py [--record]``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.bench_threads import machine  # noqa: E402

#: (views per axis, pixels per side, layers)
SIZES = [(3, 64, 5), (3, 128, 5), (5, 256, 5), (7, 512, 5), (9, 512, 5), (9, 1024, 5),
         (5, 256, 3), (5, 256, 9)]

CHILD = r"""
import json, statistics, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
from optimize.display import Display
from optimize.lightfield import PerspectiveGeometry
from optimize.memory import resident_memory
from optimize.plan import solve_bytes
from optimize.problem import prepare_problem
from optimize.projectors import make_projector
from optimize.scenes import smooth_layers
from optimize.solvers.base import StopRules
from optimize.solvers.sart import sart
views, size, layers, iterations = (int(a) for a in sys.argv[2:6])
geometry = PerspectiveGeometry(baseline_y_mm=50.0, baseline_x_mm=50.0, camera_distance_mm=300.0)
display = Display(layers=layers, rows=size, cols=size, height_mm=60.0, width_mm=60.0,
                  thickness_mm=12.0, min_transmission=0.01)
masks = smooth_layers(layers, size, size, 3, seed=0)
proj = make_projector(geometry, display, (views, views), (size, size))
lf = proj.emitted(-np.log(masks)).astype(np.float32)
del masks
tmp = np.empty_like(lf)
passes = []
for _ in range(3):
    t = time.perf_counter(); np.log(lf, out=tmp); passes.append(time.perf_counter() - t)
del tmp
# compile / load the kernels on a tiny problem of the same kind (the same signatures), so
# the timed solve's arrays are all new and its peak shows
tiny = Display(layers=layers, rows=16, cols=16, height_mm=60.0, width_mm=60.0,
               thickness_mm=12.0, min_transmission=0.01)
small = make_projector(geometry, tiny, (2, 2), (16, 16))
sart(prepare_problem(small, np.full((2, 2, 16, 16, 3), 0.5, np.float32)), rules=StopRules(2))
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")
base = resident_memory()
t0 = time.perf_counter()
problem = prepare_problem(proj, lf)
setup = time.perf_counter() - t0
result = sart(problem, rules=StopRules(iterations))
hwm = [int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith("VmHWM")][0]
secs = [h.seconds for h in result.history]
per_iteration = [b - a for a, b in zip(secs, secs[1:])]
estimate = solve_bytes((views, views), (size, size), 3, (layers, size, size)) - lf.nbytes
print(json.dumps({"views": views, "size": size, "layers": layers, "iterations": iterations,
                  "rays": proj.layout.n_rays, "crossings": proj.layout.n_rays * layers,
                  "s_per_iteration": statistics.median(per_iteration), "setup_s": setup,
                  "numpy_pass_s": min(passes), "lf_bytes": lf.nbytes, "growth": hwm - base,
                  "estimate": estimate, "psnr": result.final.psnr_db}))
"""


def run(views: int, size: int, layers: int) -> dict:
    """One size in a fresh process."""
    crossings = views * views * size * size * layers
    iterations = max(3, min(20, int(4e9 // crossings)))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    before = os.getloadavg()[0]
    out = subprocess.run([sys.executable, "-c", CHILD, str(ROOT), str(views), str(size),
                          str(layers), str(iterations)], env=env, capture_output=True, text=True,
                         timeout=3600, check=False)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-3000:])
    r = json.loads(out.stdout.strip().splitlines()[-1])
    r["load"] = before
    return r


def slope(x: list[float], y: list[float]) -> float:
    """Least-squares slope of log y against log x."""
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def table(rows: list[dict]) -> list[str]:
    """The results as markdown lines."""
    lines = ["| views | layer px | layers | rays | rays × layers | s / iteration | ns per "
             "ray–layer (RGB) | × numpy pass | peak added MB | plan's estimate MB | bytes per "
             "ray | load |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['views']}×{r['views']} | {r['size']}² | {r['layers']} | {r['rays']:,} | "
            f"{r['crossings']:,} | {r['s_per_iteration']:.4f} | "
            f"{r['s_per_iteration'] / r['crossings'] * 1e9:.2f} | "
            f"{r['s_per_iteration'] / r['numpy_pass_s']:.1f} | {r['growth'] / 2**20:.0f} | "
            f"{r['estimate'] / 2**20:.0f} | {r['growth'] / r['rays']:.1f} | {r['load']:.1f} |")
    five = [r for r in rows if r["layers"] == 5]
    t = slope([r["crossings"] for r in five], [r["s_per_iteration"] for r in five])
    m = slope([r["rays"] for r in five], [max(1, r["growth"]) for r in five])
    lines += ["", f"Growth (5 layers, {len(five)} sizes): time per iteration ∝ (rays × layers)"
              f"^{t:.2f}, peak memory added ∝ rays^{m:.2f}."]
    return lines


def main() -> None:
    """Run every size, print the table, optionally record it."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--record", action="store_true", help="append to bench/RESULTS.md")
    ap.add_argument("--json", help="write the rows here")
    a = ap.parse_args()
    start = os.getloadavg()[0]
    print(machine(), f"load {start:.2f}", flush=True)
    rows = []
    for views, size, layers in SIZES:
        r = run(views, size, layers)
        rows.append(r)
        print(f"{views}×{views} × {size}², {layers} layers: {r['s_per_iteration']:.4f} s per "
              f"iteration ({r['s_per_iteration'] / r['numpy_pass_s']:.1f}× a numpy pass), "
              f"+{r['growth'] / 2**20:.0f} MB (estimate {r['estimate'] / 2**20:.0f} MB), "
              f"load {r['load']:.1f}", flush=True)
    lines = table(rows)
    print("\n".join(lines))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    if a.record:
        head = [f"\n## bench_growth — {dt.datetime.now().isoformat(timespec='minutes')}\n",
                f"Command: `python bench/bench_growth.py {' '.join(sys.argv[1:])}`  ",
                f"Machine: {machine()}; load average {start:.2f} at the start, "
                f"{os.getloadavg()[0]:.2f} at the end (shared machine). SART, bilinear, "
                "matrix-free, RGB, untiled; solver clock per iteration (median); peak added: "
                "VmHWM above the process holding the light field, problem set-up and solve.\n"]
        with open(ROOT / "bench" / "RESULTS.md", "a", encoding="utf-8") as f:
            f.write("\n".join(head + lines) + "\n")


if __name__ == "__main__":
    main()
