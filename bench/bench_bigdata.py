"""Light fields larger than memory (issue 17; a benchmark, not a test).

* ``budget``: ``layered3d optimize`` on a ``.npy`` three times larger than ``--memory-budget``
  (default 9×9 × 2048² RGB, 3.9 GiB, budget 1296 MiB), in a fresh process: the light field is
  streamed (read a window at a time), tiled by the planner to fit the budget, and the output
  stage renders and compares a view at a time. Peak RSS (the child's ``ru_maxrss``) against
  the budget, the plan's estimate, the per-tile timing table.
* ``cluster``: the same job with ``--scheduler local:2`` (a dask.distributed LocalCluster of 2
  worker processes started by the command; workers read their own windows): the layers against
  the ``budget`` run's (max difference), the per-tile table with the worker that ran each tile,
  the peak RSS summed over the process tree (sampled).
* ``tiles``: solve time against tile count (1, 4 and 16 tiles, 50 % overlap) on the same scene
  at ``--tiles-size`` (default 1024², so that one tile — the untiled solve — fits), streamed from
  its ``.npy``, each in a fresh process (library call: the solve alone, no output stage).

Same-run baselines: reading the whole ``.npy`` once through the streamed reader, and one numpy
pass (``-log`` of every value, a view row at a time) over it, so times can be read as multiples
of "touching the light field once". The light fields are written by ``bench/bigdata_scene.py``
(view by view) under ``--dir`` (default ``/tmp/layered3d-bigdata``) if missing.

Run: ``python bench/bench_bigdata.py [budget cluster tiles] [--iterations 10] [--record]``.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.bench_threads import machine  # noqa: E402
from bench.bigdata_scene import LAYER_SIZE_MM, THICKNESS_MM, write_scene  # noqa: E402

TILES_CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
from optimize.display import Display
from optimize.formats import open_light_field
from optimize.rays import ray_layout
from optimize.solvers.base import StopRules
from optimize.solvers.sart import sart
from optimize.streamed import StreamedLightField, window_reader
from optimize.tiling import TileGrid, solve_tiled
path, count, iterations, out = sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
lazy = open_light_field(path)
lf = StreamedLightField(lazy, lazy.geometry())
s = lf.resolution[0]
display = Display(layers=5, rows=s, cols=s, height_mm=60.0, width_mm=60.0, thickness_mm=12.0,
                  min_transmission=0.01)
layout = ray_layout(lf.geometry, display, lf.views, lf.resolution, "bilinear")
if count == 1:
    grid = TileGrid((s, s), (s, s), (0, 0))
else:
    tile = -(-2 * s // (count + 1))
    grid = TileGrid((s, s), (tile, tile), (tile // 2, tile // 2))
assert grid.counts == (count, count), grid.counts
t0 = time.perf_counter()
res = solve_tiled(layout, window_reader(lf), lf.channels, grid, sart, rules=StopRules(iterations))
seconds = time.perf_counter() - t0
np.save(out, res.absorbance)
hwm = [int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith("VmHWM")][0]
print(json.dumps({"tiles": count * count, "tile_px": grid.tile[0], "seconds": seconds,
                  "rays": sum(t["rays"] for t in res.tiles), "untiled_rays": layout.n_rays,
                  "tile_seconds": [t["seconds"] for t in res.tiles], "peak": hwm}))
"""


def load() -> float:
    """1-minute load average."""
    return os.getloadavg()[0]


def ensure(path: Path, views: int, size: int) -> Path:
    """The scene's ``.npy`` at ``path``, written view by view if missing."""
    if not path.is_file():
        print(f"writing {path} ({views}×{views} × {size}² RGB) …", flush=True)
        write_scene(path, views, size)
    return path


def baselines(path: Path) -> dict:
    """Seconds to read the whole file once through the streamed reader (a view row at a time)
    and to take ``-log`` of every value (one numpy pass, as the solve's set-up does)."""
    from optimize.formats import open_light_field

    lazy = open_light_field(path)
    u, v = lazy.views
    read = numpy_pass = 0.0
    for i in range(u):
        for j0 in range(0, v, 3):  # 3 views at a time: a few hundred MB at most
            cols = np.arange(j0, min(v, j0 + 3))
            t = time.perf_counter()
            block = lazy.read_window(views=(np.array([i]), cols))
            read += time.perf_counter() - t
            t = time.perf_counter()
            np.clip(block, 1e-3, 1.0, out=block)
            np.log(block, out=block)
            np.negative(block, out=block)
            numpy_pass += time.perf_counter() - t
            del block
    return {"read_s": read, "numpy_pass_s": numpy_pass, "bytes": lazy.nbytes}


class TreeSampler:
    """Samples the RSS summed over a process and its descendants (psutil), every 0.2 s."""

    def __init__(self, pid: int) -> None:
        import psutil

        self.proc = psutil.Process(pid)
        self.peak = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import psutil

        while not self._stop.is_set():
            try:
                procs = [self.proc, *self.proc.children(recursive=True)]
                total = 0
                for p in procs:
                    with contextlib.suppress(psutil.Error):
                        total += p.memory_info().rss
                self.peak = max(self.peak, total)
            except psutil.Error:
                return
            self._stop.wait(0.2)

    def stop(self) -> int:
        self._stop.set()
        self._thread.join()
        return self.peak


def run_cli(args: list[str], log: Path) -> dict:
    """Run ``python -m layered3d ARGS`` in a fresh process: wall seconds, its own peak RSS
    (``ru_maxrss``) and the tree's sampled peak (workers included)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        p = subprocess.Popen([sys.executable, "-m", "layered3d", *args], stdout=fh,
                             stderr=subprocess.STDOUT, env=env)
        sampler = TreeSampler(p.pid)
        _pid, status, usage = os.wait4(p.pid, 0)
    tree = sampler.stop()
    wall = time.perf_counter() - t0
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        raise RuntimeError(f"layered3d {' '.join(args)} exited {code}: see {log}")
    return {"wall_s": wall, "peak_rss": usage.ru_maxrss * 1024, "tree_peak_rss": tree}


def optimize_args(lf: Path, out: Path, budget_mb: float, iterations: int,
                  view_samples: int, extra: list[str]) -> list[str]:
    """The command line of the ``budget`` and ``cluster`` runs."""
    return ["optimize", str(lf), "--layer-size", f"{LAYER_SIZE_MM:g}", "--thickness",
            f"{THICKNESS_MM:g}", "--memory-budget", f"{budget_mb:g}", "--iterations",
            str(iterations), "--view-samples", str(view_samples), "--out", str(out), *extra]


def run_job(name: str, lf: Path, work: Path, budget_mb: float, iterations: int,
            view_samples: int, extra: list[str]) -> dict:
    """One ``layered3d optimize`` run; its measurements, plan, metrics and tile table."""
    out = work / name
    shutil.rmtree(out, ignore_errors=True)
    args = optimize_args(lf, out, budget_mb, iterations, view_samples, extra)
    before = load()
    r = run_cli(args, work / f"{name}.log")
    plan = json.loads((out / "plan.json").read_text())
    metrics = json.loads((out / "metrics.json").read_text())
    r.update(name=name, command="layered3d " + " ".join(args), load_before=before,
             load_after=load(), budget=budget_mb * 2**20, lf_bytes=lf.stat().st_size,
             estimated_peak=plan["estimated_peak_mb"] * 2**20, tiling=plan["tiling"],
             output_views=plan.get("output_views"), solve_s=metrics["seconds"],
             total_s=metrics["total_seconds"], psnr=metrics["psnr_as_printed_db"],
             psnr_model=metrics["psnr_model_db"], tiles=metrics["tiles"])
    print(f"{name}: wall {r['wall_s']:.0f} s (solve {r['solve_s']:.0f} s), peak RSS "
          f"{r['peak_rss'] / 2**20:.0f} MB (tree {r['tree_peak_rss'] / 2**20:.0f} MB) of a "
          f"{budget_mb:.0f} MB budget, {len(r['tiles'])} tiles, {r['psnr']:.2f} dB "
          f"(load {before:.1f} → {r['load_after']:.1f})", flush=True)
    return r


def layer_difference(a: Path, b: Path) -> float:
    """Largest difference of two results' masks (``layers.npz``)."""
    with np.load(a / "layers.npz") as x, np.load(b / "layers.npz") as y:
        return float(np.max(np.abs(x["transmittance"].astype(np.float64) - y["transmittance"])))


def run_tiles(lf: Path, work: Path, iterations: int, counts: tuple[int, ...]) -> list[dict]:
    """Solve time against tile count, each in a fresh process."""
    rows = []
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for n in counts:
        before = load()
        out = subprocess.run([sys.executable, "-c", TILES_CHILD, str(ROOT), str(lf), str(n),
                              str(iterations), str(work / f"tiles_{n}.npy")], env=env,
                             capture_output=True, text=True, timeout=3600, check=False)
        if out.returncode != 0:
            raise RuntimeError(out.stderr[-3000:])
        r = json.loads(out.stdout.strip().splitlines()[-1])
        r.update(load_before=before, load_after=load(), iterations=iterations)
        rows.append(r)
        print(f"{r['tiles']} tile(s) of {r['tile_px']} px: {r['seconds']:.1f} s "
              f"({r['seconds'] / iterations:.2f} s per iteration), rays ×"
              f"{r['rays'] / r['untiled_rays']:.2f}, peak {r['peak'] / 2**20:.0f} MB "
              f"(load {before:.1f})", flush=True)
    return rows


def tile_table(tiles: list[dict]) -> list[str]:
    """The per-tile timing table (markdown)."""
    lines = ["| tile | rows | cols | rays | iterations | seconds | worker |",
             "|---|---|---|---|---|---|---|"]
    for t in tiles:
        lines.append(f"| {tuple(t['index'])} | {t['rows'][0]}:{t['rows'][1]} | "
                     f"{t['cols'][0]}:{t['cols'][1]} | {t['rays']:,} | {t['iterations']} | "
                     f"{t['seconds']:.2f} | {t.get('worker', '')} |")
    return lines


def summary(tiles: list[dict]) -> str:
    """Tile seconds: count, total, min / median / max."""
    s = sorted(t["seconds"] for t in tiles)
    return (f"{len(s)} tiles, {sum(s):.1f} s in all; per tile min {s[0]:.2f} / median "
            f"{s[len(s) // 2]:.2f} / max {s[-1]:.2f} s")


def record(results: dict, command: str) -> None:
    """Append a section to bench/RESULTS.md."""
    lines = [f"\n## bench_bigdata — {dt.datetime.now().isoformat(timespec='minutes')}\n",
             f"Command: `{command}`  ", f"Machine: {machine()}, "
             f"{os.sysconf('SC_PHYS_PAGES') * os.sysconf('SC_PAGE_SIZE') / 2**30:.0f} GiB; "
             f"load average {results['load_start']:.2f} at the start, "
             f"{load():.2f} at the end (shared machine).\n"]
    base = results.get("baseline") or {"read_s": float("nan")}
    if "bytes" in base:
        lines.append(f"Same-run baselines on the {base['bytes'] / 2**30:.2f} GiB light field: "
                     f"reading it once through the streamed reader {base['read_s']:.1f} s, one "
                     f"numpy pass (`-log`) over it {base['numpy_pass_s']:.1f} s.\n")
    for name in ("budget", "cluster"):
        r = results.get(name)
        if not r:
            continue
        t = r["tiling"] or {"count": [1, 1], "tile_px": ["untiled"]}
        count, px = t["count"], t["tile_px"][0]
        lines += [f"**{name}**: `{r['command']}`  ",
                  f"light field {r['lf_bytes'] / 2**20:,.0f} MB = {r['lf_bytes'] / r['budget']:.2f}× "
                  f"the {r['budget'] / 2**20:.0f} MB budget; plan: {count[0]}×{count[1]} tiles "
                  f"of {px} px, output stage {r['output_views']} view(s) at a time, "
                  f"estimated peak {r['estimated_peak'] / 2**20:.0f} MB.  ",
                  f"Peak RSS {r['peak_rss'] / 2**20:.0f} MB = {r['peak_rss'] / r['budget']:.2f}× "
                  f"the budget (process tree, sampled: {r['tree_peak_rss'] / 2**20:.0f} MB); wall "
                  f"{r['wall_s']:.0f} s, solve {r['solve_s']:.0f} s "
                  f"({r['solve_s'] / base['read_s']:.1f}× one read of the file), "
                  f"PSNR as printed {r['psnr']:.2f} dB (model {r['psnr_model']:.2f} dB); load "
                  f"{r['load_before']:.1f} → {r['load_after']:.1f}.  ",
                  f"Tiles: {summary(r['tiles'])}.", ""]
    if "cluster" in results and "budget" in results:
        c = results["cluster"]
        workers = sorted({t["worker"] for t in c["tiles"]})
        lines += [f"Cluster against in-process: max |Δ transmittance| = "
                  f"{results['difference']:.3g}; tiles ran on {len(workers)} worker processes "
                  f"({', '.join(workers)}).", ""]
    for name in ("budget", "cluster"):
        if name in results:
            lines += [f"<details><summary>per-tile timing, {name}</summary>", "",
                      *tile_table(results[name]["tiles"]), "", "</details>", ""]
    rows = results.get("tiles")
    if rows:
        lines += [f"Time against tile count ({rows[0]['iterations']} SART iterations, 50 % "
                  f"overlap, the solve alone, streamed from `{results['tiles_lf']}`):", "",
                  "| tiles | tile px | rays solved (× untiled) | solve s | s / iteration | "
                  "peak RSS MB | load |", "|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['tiles']} | {r['tile_px']} | {r['rays']:,} "
                         f"(×{r['rays'] / r['untiled_rays']:.2f}) | {r['seconds']:.1f} | "
                         f"{r['seconds'] / r['iterations']:.2f} | {r['peak'] / 2**20:.0f} | "
                         f"{r['load_before']:.1f} |")
    with open(ROOT / "bench" / "RESULTS.md", "a", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")


def main() -> None:
    """Parse the options, run the parts, print and optionally record."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("parts", nargs="*", help="budget, cluster, tiles (default: all)")
    ap.add_argument("--dir", default="/tmp/layered3d-bigdata", help="light fields and results")
    ap.add_argument("--views", type=int, default=9)
    ap.add_argument("--size", type=int, default=2048, help="image side of the big light field")
    ap.add_argument("--budget", type=float, default=None,
                    help="memory budget in MB (default: a third of the light field)")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--view-samples", type=int, default=2,
                    help="as-printed rays per view pixel and axis of the output stage")
    ap.add_argument("--tiles-size", type=int, default=1024)
    ap.add_argument("--record", action="store_true", help="append to bench/RESULTS.md")
    a = ap.parse_args()
    a.parts = a.parts or ["budget", "cluster", "tiles"]
    if set(a.parts) - {"budget", "cluster", "tiles"}:
        ap.error(f"parts must be budget, cluster or tiles, got {a.parts}")
    work = Path(a.dir)
    work.mkdir(parents=True, exist_ok=True)
    results: dict = {"load_start": load()}
    print(machine(), f"load {results['load_start']:.2f}", flush=True)
    big = ensure(work / f"lf{a.size}.npy", a.views, a.size)
    budget = a.budget or big.stat().st_size / 3 / 2**20
    if {"budget", "cluster"} & set(a.parts):
        results["baseline"] = baselines(big)
        print(f"baseline: read {results['baseline']['read_s']:.1f} s, numpy pass "
              f"{results['baseline']['numpy_pass_s']:.1f} s", flush=True)
    if "budget" in a.parts:
        results["budget"] = run_job("budget", big, work, budget, a.iterations, a.view_samples, [])
    if "cluster" in a.parts:
        results["cluster"] = run_job("cluster", big, work, budget, a.iterations, a.view_samples,
                                     ["--scheduler", "local:2"])
        if "budget" in results:
            results["difference"] = layer_difference(work / "budget", work / "cluster")
            print(f"cluster vs in-process: max |Δ transmittance| {results['difference']:.3g}")
    if "tiles" in a.parts:
        small = ensure(work / f"lf{a.tiles_size}.npy", a.views, a.tiles_size)
        results["tiles_lf"] = small.name
        results["tiles"] = run_tiles(small, work, a.iterations, (1, 2, 4))
    (work / "results.json").write_text(json.dumps(results, indent=1))
    if a.record:
        record(results, "python bench/bench_bigdata.py " + " ".join(sys.argv[1:]))


if __name__ == "__main__":
    main()
