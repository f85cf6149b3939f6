"""Threads on small problems and busy machines (issue 17; a benchmark, not a test).

SART-50 solves (solver clock: set-up and compilation excluded) of three scenes the size of the
thesis code's own (5 layers, nearest interpolation, matrix-free projector):

* ``thesis-rgb``: perspective RGB, 7×7 views × 256²;
* ``thesis-grey``: perspective grey, 5×5 × 128²;
* ``thesis-oblique``: oblique grey, 5×5 × 128².

Each runs in a fresh child process under three thread settings:

* ``policy``: the package's defaults — passive OpenMP waiting, threads from the work and the
  free cores (:mod:`optimize.threads`);
* ``spin-all``: what it did before — GNU OpenMP's default spin-then-sleep waiting
  (``GOMP_SPINCOUNT=300000``) and every pool thread on every pass (``LAYERED3D_THREADS=all``);
* ``one``: a single thread (``LAYERED3D_THREADS=1``);

and as a same-run baseline the same SART on the explicit ``scipy.sparse`` projector (the thesis
code's method: a sparse matrix–vector product per pass, one thread), all of it **quiet** (the
machine as it is) and **loaded** (two CPU-bound competing processes started for the run).

``--sweep`` also times one SART pass at growing sizes with one and with two threads (passive
waiting), to find where a second thread starts to pay (:data:`optimize.threads.MIN_WORK_PER_THREAD`).

Run: ``python bench/bench_threads.py [--repeats 3] [--sweep] [--record]``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCENES = {
    "thesis-rgb": ("perspective-rgb", (7, 7), 256),
    "thesis-grey": ("perspective-grey", (5, 5), 128),
    "thesis-oblique": ("oblique-grey", (5, 5), 128),
}
SETTINGS = {
    "policy": {},
    "spin-all": {"GOMP_SPINCOUNT": "300000", "LAYERED3D_THREADS": "all"},
    "one": {"LAYERED3D_THREADS": "1"},
    "explicit": {"LAYERED3D_THREADS": "1"},
}

CHILD = r"""
import json, sys, time
import numpy as np
from optimize.problem import prepare_problem
from optimize.projectors import make_projector
from optimize.scenes import sample_scene
from optimize.solvers.base import StopRules
from optimize.solvers.registry import get_solver
name, views, size = sys.argv[1], tuple(json.loads(sys.argv[2])), int(sys.argv[3])
kind, iterations = sys.argv[4], int(sys.argv[5])
scene = sample_scene(name, views, (size, size))
lf = scene.light_field
proj = make_projector(lf.geometry, scene.display, lf.data.shape[:2], lf.data.shape[2:4],
                      "nearest", kind=kind)
problem = prepare_problem(proj, lf.data)
solver = get_solver("sart").factory(problem)
solver.setup()
solver.objective()  # one pass untimed: compiled code and scratch ready
t0 = time.perf_counter()
result = solver.run(StopRules(iterations=iterations))
wall = time.perf_counter() - t0
import numba
print(json.dumps({"seconds": result.history[-1].seconds, "wall": wall,
                  "psnr": result.history[-1].psnr_db, "threads": numba.get_num_threads()}))
"""

SWEEP_CHILD = r"""
import json, sys, time
import numpy as np
from optimize.problem import prepare_problem
from optimize.projectors import make_projector
from optimize.scenes import sample_scene
name, views, size = sys.argv[1], tuple(json.loads(sys.argv[2])), int(sys.argv[3])
scene = sample_scene(name, views, (size, size))
lf = scene.light_field
proj = make_projector(lf.geometry, scene.display, lf.data.shape[:2], lf.data.shape[2:4], "nearest")
problem = prepare_problem(proj, lf.data)
alpha = np.full(problem.layer_array_shape, 0.2, dtype=np.float32)
problem.residual_backprojection(alpha)
times = []
for _ in range(30):
    t = time.perf_counter(); problem.residual_backprojection(alpha); times.append(time.perf_counter() - t)
crossings = proj.layout.n_rays * proj.layout.display.layers * lf.data.shape[4]
print(json.dumps({"pass": float(np.median(times)), "crossings": crossings}))
"""


def machine() -> str:
    """CPU model, cores and Python of this machine."""
    cpu = "unknown CPU"
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            cpu = line.split(":", 1)[1].strip()
            break
    return f"{os.cpu_count()} cores ({cpu}), Python {sys.version.split()[0]}"


def child(code: str, args: list[str], env_extra: dict[str, str]) -> dict:
    """Run ``code`` in a fresh interpreter with ``env_extra``; its JSON line."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "LAYERED3D_THREADS")}
    env.update(env_extra)
    env["PYTHONPATH"] = str(ROOT)
    out = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True,
                         text=True, timeout=900, check=False)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def competitors(count: int) -> list[subprocess.Popen]:
    """``count`` CPU-bound processes (busy loops)."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]


def run_table(repeats: int, iterations: int, scenes: list[str], conditions: list[str]
              ) -> list[dict]:
    """Every scene × setting × condition, ``repeats`` times."""
    rows = []
    for condition in conditions:
        procs = competitors(2) if condition == "loaded" else []
        try:
            time.sleep(2.0 if procs else 0.0)
            for scene in scenes:
                name, views, size = SCENES[scene]
                for setting, env in SETTINGS.items():
                    kind = "explicit" if setting == "explicit" else "matrix-free"
                    runs = [child(CHILD, [name, json.dumps(views), str(size), kind,
                                          str(iterations)], env) for _ in range(repeats)]
                    secs = [r["seconds"] for r in runs]
                    row = {"condition": condition, "scene": scene, "setting": setting,
                           "min": min(secs), "median": statistics.median(secs),
                           "psnr": runs[0]["psnr"], "load": os.getloadavg()[0]}
                    rows.append(row)
                    print(f"{condition:6s} {scene:15s} {setting:9s} SART-{iterations}: min "
                          f"{row['min']:.3f} s, median {row['median']:.3f} s, "
                          f"{row['psnr']:.2f} dB (load {row['load']:.2f})", flush=True)
        finally:
            for p in procs:
                p.kill()
                p.wait()
    return rows


def run_sweep() -> list[dict]:
    """One pass at growing sizes, one thread against two (passive waiting)."""
    rows = []
    for name, views, size in (("perspective-grey", (3, 3), 32), ("perspective-grey", (3, 3), 64),
                              ("perspective-grey", (5, 5), 64), ("perspective-rgb", (3, 3), 64),
                              ("perspective-grey", (5, 5), 128), ("perspective-rgb", (3, 3), 96),
                              ("perspective-rgb", (5, 5), 128), ("perspective-rgb", (7, 7), 256)):
        one = child(SWEEP_CHILD, [name, json.dumps(views), str(size)], {"LAYERED3D_THREADS": "1"})
        two = child(SWEEP_CHILD, [name, json.dumps(views), str(size)], {"LAYERED3D_THREADS": "2"})
        row = {"scene": f"{name} {views[0]}×{views[1]} × {size}²", "crossings": one["crossings"],
               "one": one["pass"], "two": two["pass"]}
        rows.append(row)
        print(f"sweep {row['scene']:32s} {row['crossings']:>11,} crossings: 1 thread "
              f"{row['one'] * 1e3:8.2f} ms, 2 threads {row['two'] * 1e3:8.2f} ms "
              f"({row['one'] / row['two']:.2f}×)", flush=True)
    return rows


def record(rows: list[dict], sweep: list[dict], command: str, iterations: int) -> None:
    """Append a section to bench/RESULTS.md."""
    lines = [f"\n## bench_threads — {dt.date.today().isoformat()}\n",
             f"Command: `{command}`  ", f"Machine: {machine()}  ",
             f"SART-{iterations} solve seconds (solver clock, set-up excluded), min and median "
             "over fresh child processes; `loaded`: two CPU-bound busy loops beside it; "
             "`explicit`: the same SART on the scipy.sparse projector (the thesis code's "
             "method), one thread, in the same run.\n",
             "| condition | scene | policy | spin-all (before) | one thread | explicit (thesis-like) "
             "| policy vs explicit |", "|---|---|---|---|---|---|---|"]
    by = {(r["condition"], r["scene"], r["setting"]): r for r in rows}
    for condition in ("quiet", "loaded"):
        for scene in SCENES:
            if (condition, scene, "policy") not in by:
                continue
            cells = [by[(condition, scene, s)] for s in SETTINGS]
            txt = [f"{c['min']:.3f} / {c['median']:.3f}" for c in cells]
            ratio = cells[3]["median"] / cells[0]["median"]
            lines.append(f"| {condition} | {scene} | {' | '.join(txt)} | {ratio:.1f}× faster |")
    if sweep:
        lines += ["", "One SART pass, 1 thread against 2 (passive waiting), median of 30:", "",
                  "| problem | ray–layer crossings | 1 thread (ms) | 2 threads (ms) | speed-up |",
                  "|---|---|---|---|---|"]
        for r in sweep:
            lines.append(f"| {r['scene']} | {r['crossings']:,} | {r['one'] * 1e3:.2f} | "
                         f"{r['two'] * 1e3:.2f} | {r['one'] / r['two']:.2f}× |")
    with open(ROOT / "bench" / "RESULTS.md", "a", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")


def main() -> None:
    """Parse the options, run, print and optionally record."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--sweep", action="store_true", help="also time one pass against size")
    ap.add_argument("--no-table", action="store_true", help="the sweep alone")
    ap.add_argument("--scenes", nargs="+", choices=list(SCENES), default=list(SCENES))
    ap.add_argument("--conditions", nargs="+", choices=["quiet", "loaded"],
                    default=["quiet", "loaded"])
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--record", action="store_true", help="append to bench/RESULTS.md")
    args = ap.parse_args()
    print(machine(), f"load {os.getloadavg()[0]:.2f}", flush=True)
    sweep = run_sweep() if args.sweep else []
    rows = [] if args.no_table else run_table(args.repeats, args.iterations, args.scenes,
                                              args.conditions)
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "sweep": sweep}, indent=1))
    if args.record and rows:
        record(rows, sweep, "python bench/bench_threads.py " + " ".join(sys.argv[1:]),
               args.iterations)


if __name__ == "__main__":
    main()
