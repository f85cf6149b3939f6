"""End-to-end benchmark of ``layered3d optimize``: wall time per stage, warm (not a test).

Three scenes, each saved as a float32 ``.npy`` light field and run as a user runs it (a fresh
``python`` process per run, numba's kernel cache and the byte-code caches warm: one
discarded run first):

* ``small``: the thesis code's small grey scene, 5×5 views × 128² grey, 5 layers, 16 mm,
  nearest, 50 SART iterations (issue 17: ≤ 0.8 s);
* ``thesis``: the thesis code's RGB scene, 7×7 × 256² RGB, same display and solver
  (issue 17: ≤ ~3.3 s, 100× the thesis code's 327 s);
* ``reference``: bench_core's reference size, 9×9 × 512² RGB, bilinear, 12 mm
  (issue 17: ≤ 10 s).

Each run's child process times its own stages: ``start-up`` (the interpreter, until Python
runs this file), ``import`` (the CLI and the command's modules, argument parsing), ``load``
(reading the input), ``plan``, ``setup`` (the projector), ``solve``, ``views`` (simulated
views as printed, error maps), ``report`` (plots, previews, animations, ``report.html``),
``other`` (layers, JSON files, the staged folder's swap), ``exit`` (after the command
returned: interpreter shut-down).

Same-run baselines, so that ratios mean something on a shared machine: ``python -c pass``
(interpreter start-up; ``layered3d --help`` and ``layered3d optimize --help`` beside it)
and one numpy pass over an array the size of each light field (``np.multiply(lf, 0.5,
out=...)``). Repeats give min and median; the load average before and after is printed,
and each run's peak resident memory (``VmHWM``, the largest of the repeats).

Run: ``python bench/bench_endtoend.py [--repeats 5] [--scenes small oblique thesis reference]
[--compare OTHER_CHECKOUT] [--threads N] [--busy N] [--record LABEL]``; ``oblique`` is the
thesis code's oblique grey scene (5×5 × 128², 10° field of view, same display; run on
request), ``--busy N`` runs N CPU-bound busy loops beside every run (issue 17's loaded
machine); ``--compare`` runs another
checkout's code too (before/after in one run, repeats alternating; e.g. ``git worktree add
--detach ../before COMMIT``), ``--threads`` sets ``NUMBA_NUM_THREADS`` of the runs,
``--record LABEL`` appends a section to ``bench/RESULTS.md``.
"""

from __future__ import annotations

import json
import os
import sys
import time

#: Stage name → (module, function) timed in the child; every call adds to the stage.
TIMED = {
    "load": [("layered3d.commands.optimize_cmd", "open_input")],
    "plan": [("layered3d.commands.optimize_cmd", "build_plan")],
    "setup": [("layered3d.pipeline", "build_projector")],
    "solve": [("layered3d.pipeline", "_solve_planned")],
    "views": [("layered3d.pipeline", "write_views")],
    "report": [("layered3d.pipeline", "write_report")],
}
STAGES = ("start-up", "import", "load", "plan", "setup", "solve", "views", "report", "other",
          "exit")


def child(argv: list[str]) -> int:
    """Run ``layered3d`` with ``argv`` in this process, timing the stages of :data:`TIMED`;
    prints one ``STAGES {json}`` line on stderr (seconds since this function began)."""
    t0 = time.perf_counter()
    epoch0 = time.time()
    import functools
    import importlib

    spent: dict[str, float] = {}
    first: dict[str, float] = {}

    def timed(stage: str, fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            first.setdefault(stage, start - t0)
            try:
                return fn(*args, **kwargs)
            finally:
                spent[stage] = spent.get(stage, 0.0) + time.perf_counter() - start
        return wrapper

    from layered3d.cli import main
    for stage, targets in TIMED.items():
        for module, name in targets:
            mod = importlib.import_module(module)
            setattr(mod, name, timed(stage, getattr(mod, name)))
    sys.argv = ["layered3d", *argv]
    rc = main()  # as the ``layered3d`` script calls it
    total = time.perf_counter() - t0
    with open("/proc/self/status", encoding="ascii") as f:  # peak resident memory (kB)
        peak = int(next(x for x in f if x.startswith("VmHWM:")).split()[1])
    print("STAGES " + json.dumps({"total": total, "spent": spent, "first": first,
                                  "epoch0": epoch0, "peak_kb": peak}), file=sys.stderr)
    return rc


def scene_command(name: str, npy: str, out: str, iterations: int) -> list[str]:
    """The ``layered3d optimize`` arguments of scene ``name`` read from ``npy``."""
    rays = (["--projection", "oblique", "--fov", "10"] if name == "oblique" else
            ["--projection", "perspective", "--baseline", "50", "--camera-distance", "300"])
    common = [*rays, "--layer-size", "60", "60", "--layers", "5", "--iterations",
              str(iterations), "-q"]
    if name == "reference":
        return ["optimize", npy, "--out", out, *common, "--thickness", "12", "--interp", "bilinear"]
    return ["optimize", npy, "--out", out, *common, "--thickness", "16", "--interp", "nearest"]


SCENES = {"small": ("perspective-grey", 5, 128), "oblique": ("oblique-grey", 5, 128),
          "thesis": ("perspective-rgb", 7, 256), "reference": ("perspective-rgb", 9, 512)}
#: Scenes run unless ``--scenes`` says otherwise (the oblique one on request).
DEFAULT_SCENES = ["small", "thesis", "reference"]


def run_once(npy: str, out: str, name: str, iterations: int, env: dict, tree: str) -> dict:
    """One warm run of the code in checkout ``tree`` in a fresh process: wall seconds and the
    stages."""
    import subprocess

    cmd = [sys.executable, os.path.abspath(__file__), "--child",
           *scene_command(name, npy, out, iterations)]
    env = {**env, "PYTHONPATH": tree}
    spawned = time.time()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{name}: optimize failed:\n{proc.stdout}\n{proc.stderr}")
    line = [x for x in proc.stderr.splitlines() if x.startswith("STAGES ")][-1]
    info = json.loads(line[len("STAGES "):])
    spent = info["spent"]
    stages = {"start-up": info["epoch0"] - spawned,
              "import": info["first"].get("load", info["total"])}
    for s in ("load", "plan", "setup", "solve", "views", "report"):
        stages[s] = spent.get(s, 0.0)
    stages["other"] = info["total"] - sum(stages.values()) + stages["start-up"]
    stages["exit"] = wall - info["total"] - stages["start-up"]
    with open(os.path.join(out, "metrics.json"), encoding="utf-8") as f:
        metrics = json.load(f)
    return {"wall": wall, "stages": stages, "psnr_printed": metrics["psnr_as_printed_db"],
            "psnr_model": metrics["psnr_model_db"], "peak_mb": info["peak_kb"] / 1024}


def busy_loops(count: int) -> None:
    """Start ``count`` CPU-bound busy loops beside the benchmark (killed when it exits) and
    give the load average two seconds to see them."""
    import atexit
    import subprocess

    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
             for _ in range(max(0, count))]

    def stop() -> None:
        for proc in procs:
            proc.kill()
            proc.wait()

    atexit.register(stop)
    if procs:
        time.sleep(2.0)


def main() -> int:
    import argparse
    import datetime as dt
    import statistics
    import subprocess
    import tempfile
    from pathlib import Path

    import numpy as np

    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root))
    from bench.bench_core import machine
    from optimize.scenes import sample_scene

    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--scenes", nargs="*", choices=tuple(SCENES), default=DEFAULT_SCENES,
                    help="scenes to run (none: only the start-up lines; default: small thesis "
                         "reference)")
    ap.add_argument("--busy", type=int, default=0, metavar="N",
                    help="run N CPU-bound busy loops beside the benchmark (a loaded machine)")
    ap.add_argument("--record", metavar="LABEL", help="append a section to bench/RESULTS.md")
    ap.add_argument("--compare", metavar="CHECKOUT",
                    help="also run the code of this checkout (e.g. a worktree of the commit "
                         "before), its repeats alternating with this one's")
    ap.add_argument("--threads", type=int,
                    help="NUMBA_NUM_THREADS of the runs (default: numba's, one per core): one "
                         "thread measures the work where other processes load the cores")
    args = ap.parse_args()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = str(root)
    if args.threads:
        env["NUMBA_NUM_THREADS"] = str(args.threads)
    trees = {"this": str(root)}
    if args.compare:
        trees = {"before": str(Path(args.compare).resolve()), "after": str(root)}
    busy_loops(args.busy)
    load_before = os.getloadavg()

    def pass_seconds() -> float:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True, env=env)
        return time.perf_counter() - t0

    starts = [pass_seconds() for _ in range(max(3, args.repeats))]
    lines = [f"machine: {machine()}; numba threads: {args.threads or 'default (one per core)'}"
             + (f"; {args.busy} CPU-bound busy loops beside it" if args.busy else ""),
             f"load average before: {' '.join(f'{x:.2f}' for x in load_before)}",
             f"`python -c pass`: min {min(starts):.3f} s, median {statistics.median(starts):.3f} s"]
    for label, tree in trees.items():  # start-up of commands that solve nothing
        for argv in (["--help"], ["optimize", "--help"]):
            secs = []
            for _ in range(max(3, args.repeats)):
                t0 = time.perf_counter()
                # in the checkout: ``-m`` puts the working folder first on the path
                subprocess.run([sys.executable, "-m", "layered3d", *argv], check=True, cwd=tree,
                               env={**env, "PYTHONPATH": tree}, stdout=subprocess.DEVNULL)
                secs.append(time.perf_counter() - t0)
            tag = "" if len(trees) == 1 else f" ({label})"
            lines.append(f"`layered3d {' '.join(argv)}`{tag}: min {min(secs):.3f} s, "
                         f"median {statistics.median(secs):.3f} s")
    print("\n".join(lines), flush=True)
    table = ["| scene | wall min / median (s) | " + " | ".join(STAGES) +
             " | numpy pass (ms) | wall / pass | peak RSS (MB) | PSNR as printed / model (dB) |",
             "|---|---|" + "---|" * len(STAGES) + "---|---|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.scenes:
            scene_name, views, size = SCENES[name]
            lf = sample_scene(scene_name, (views, views), (size, size)).light_field.data
            npy = str(Path(tmp) / f"{name}.npy")
            np.save(npy, lf)
            buf = np.empty_like(lf)
            passes = []
            for _ in range(5):
                t0 = time.perf_counter()
                np.multiply(lf, 0.5, out=buf)
                passes.append(time.perf_counter() - t0)
            numpy_pass = min(passes)
            del buf
            out = str(Path(tmp) / f"out_{name}")
            runs: dict[str, list[dict]] = {label: [] for label in trees}
            for tree in trees.values():  # warm: kernels, byte code, disk
                run_once(npy, out, name, args.iterations, env, tree)
            for _ in range(args.repeats):
                for label, tree in trees.items():
                    runs[label].append(run_once(npy, out, name, args.iterations, env, tree))
            for label, done in runs.items():
                walls = [r["wall"] for r in done]
                med = {s: statistics.median(r["stages"][s] for r in done) for s in STAGES}
                tag = "" if len(trees) == 1 else f" {label}"
                row = (f"| {name}{tag} ({views}×{views} × {size}², C={lf.shape[4]}) | "
                       f"{min(walls):.2f} / {statistics.median(walls):.2f} | "
                       + " | ".join(f"{med[s]:.3f}" for s in STAGES)
                       + f" | {numpy_pass * 1e3:.3g} | {statistics.median(walls) / numpy_pass:.0f}× | "
                       f"{max(r['peak_mb'] for r in done):.0f} | "
                       f"{done[0]['psnr_printed']:.3f} / {done[0]['psnr_model']:.3f} |")
                table.append(row)
                print(row, flush=True)
    load_after = os.getloadavg()
    lines.append(f"load average after: {' '.join(f'{x:.2f}' for x in load_after)}")
    print(lines[-1])
    print("\n".join(table))
    if args.record:
        cmdline = "python bench/bench_endtoend.py " + " ".join(sys.argv[1:])
        text = (f"\n## bench_endtoend — {dt.datetime.now().isoformat(timespec='minutes')} "
                f"({args.record})\n\nCommand: `{cmdline.strip()}`  \n"
                + "  \n".join(lines) + f"  \nRepeats: {args.repeats} warm runs per scene "
                "(after one discarded); stage columns are medians (s).\n\n"
                + "\n".join(table) + "\n")
        with (root / "bench" / "RESULTS.md").open("a", encoding="utf-8") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        sys.exit(child(sys.argv[2:]))
    sys.exit(main())
